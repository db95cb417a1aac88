"""The config's building blocks, shared by railc_hil/app/config.py and the sections it derives
from the installed arms (railc_hil/app/arms.py) and laws (railc_hil/app/laws.py)."""

from __future__ import annotations

import types
import typing
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

from railc_hil.control.law_spec import PerJoint

NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FrictionSection(Strict):
    """Viscous plus Coulomb joint friction, eq. (29)."""

    enabled: bool = True
    viscous: list[NonNegative] = [20.0, 4.0, 4.0]
    coulomb: list[NonNegative] = [0.8, 2.0, 2.0]


def per_joint_paths(model: type[BaseModel], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """The dotted paths of the fields marked PER_JOINT in ``model`` and its nested sections
    (the first member of a union or an Optional stands for all of them)."""
    found = []
    for name, info in model.model_fields.items():
        path = (*prefix, name)
        if any(isinstance(m, PerJoint) for m in info.metadata):
            found.append(path)
        nested = _section(info.annotation)
        if nested is not None:
            found += per_joint_paths(nested, path)
    return found


def _section(annotation: Any) -> type[BaseModel] | None:
    if typing.get_origin(annotation) in (typing.Union, types.UnionType, typing.Annotated):
        members = [t for t in typing.get_args(annotation) if t is not type(None)]
        return _section(members[0]) if members else None
    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None

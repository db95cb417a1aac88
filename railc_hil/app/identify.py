"""`railc-hil identify RUN`: the arm's masses and friction fitted from a stored run's passes
(railc_hil/model/identification.py), with standard errors and a [model] snippet to paste; and
the config a fit makes (``fitted_config``), which `[learning] model = "identified"` runs with.

Only torque-mode passes can be fitted: in velocity mode (the DMC2610) the drives' torque is not
measured. The store keeps each pass's full-rate q, qdot and the torque the axes were given (tau),
which is what the fit reads."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from railc_hil.app.assemble import make_arm, make_friction
from railc_hil.app.config import Config
from railc_hil.data.states import PassStatus
from railc_hil.data.store import Store, StoreError
from railc_hil.model.identification import (
    WINDOW,
    Fit,
    IdentificationError,
    MeasuredPass,
    fitted,
    identify,
    nominal_values,
)

FRICTION = ("viscous", "coulomb")


def stored_passes(store: Store, run_id: int, passes: Sequence[int] | None, sample_time: float
                  ) -> list[tuple[int, MeasuredPass]]:
    """The chosen passes' measured signals (default: every completed pass whose signals are kept)."""
    if passes is None:
        kept = set(store.signal_iterations(run_id))
        passes = [s.iteration for s in store.summaries(run_id) if s.status == PassStatus.COMPLETED and
                  s.iteration in kept]
        if not passes:
            raise IdentificationError(f"identification: run {run_id} has no completed pass with its signals kept "
                                      "(store.signal_retention)")
    found = []
    for i in passes:
        signals = store.signals(run_id, i)  # "run N has no iteration I"
        if "tau" not in signals:
            raise StoreError(f"{store.path}: run {run_id} pass {i} has no stored signals (store.signal_retention, "
                             "`store prune`)")
        found.append((i, MeasuredPass(signals["q"], signals["tau"], sample_time)))
    return found


def fit_model(config: Config, measured: Sequence[MeasuredPass], window: float = WINDOW) -> Fit:
    """The fit of the config's [model] (its arm's identifiable parameters and its friction)."""
    if config.learning.command_mode != "torque":
        raise IdentificationError(velocity_mode(config))
    return identify(make_arm(config), make_friction(config), measured, window)


def velocity_mode(config: Config) -> str:
    return (f"identification: backend {config.backend.name!r} commands velocity (learning.command_mode = "
            "'velocity'): the drives' torque is not measured, so there is nothing to fit it to")


def fitted_config(config: Config, fit: Fit) -> Config:
    """The config with the fitted masses and friction in [model] (the model's own value where a
    parameter was not identified), and as its mass_uncertainty the masses' three standard errors
    (what the gain check then covers)."""
    arm, friction = fitted(make_arm(config), make_friction(config), fit)
    masses = {name: getattr(arm.params, name) for name in arm.identifiable}
    known = [3 * fit.std_error(name) / fit.value(name) for name in arm.identifiable if math.isfinite(fit.value(name))]
    spread = min(max(known, default=0.0), 0.5)
    section = config.model.friction.model_copy(update={"enabled": True, "viscous": list(friction.viscous),
                                                       "coulomb": list(friction.coulomb)})
    model = config.model.model_copy(update={**masses, "friction": section,
                                            "mass_uncertainty": (1.0 - spread, 1.0 + spread)})
    return config.model_copy(update={"model": model})


def _number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def as_json(fit: Fit, config: Config, run_id: int, passes: Sequence[int]) -> dict:
    """One object: the model's parameter names with the fitted values (null: not identified),
    ``viscous`` and ``coulomb`` lists, and the same shape under ``std_errors`` and ``nominal``."""
    arm = make_arm(config)
    n = arm.n

    def shaped(values: np.ndarray) -> dict:
        out: dict = {name: _number(values[k]) for k, name in enumerate(arm.identifiable)}
        m = len(arm.identifiable)
        for f, what in enumerate(FRICTION):
            out[what] = [_number(x) for x in values[m + f * n : m + (f + 1) * n]]
        return out

    return {"run_id": run_id, "passes": list(passes), "equations": fit.equations,
            "equations_per_joint": dict(zip((j.name for j in config.joints), fit.per_joint)),
            **shaped(fit.values), "std_errors": shaped(fit.std_errors),
            "nominal": shaped(nominal_values(arm, make_friction(config))),
            "not_identified": [name for name, ok in zip(fit.names, fit.identified) if not ok]}


def report(fit: Fit, config: Config, run_id: int, passes: Sequence[int], window: float) -> str:
    """The table of fitted against nominal values, then the [model] snippet."""
    arm = make_arm(config)
    nominal = nominal_values(arm, make_friction(config))
    joints = [j.name for j in config.joints]
    per_joint = ", ".join(f"{name} {k}" for name, k in zip(joints, fit.per_joint))
    lines = [f"run {run_id}, passes {' '.join(map(str, passes))}: {fit.equations} equations ({per_joint}), "
             f"windows of {window:g} s",
             f"{'parameter':<14} {'model':>10} {'fitted':>12} {'std error':>10} {'fitted/model':>13}"]
    for name, x, e, x0 in zip(fit.names, fit.values, fit.std_errors, nominal):
        label = _label(name, joints)
        if math.isfinite(x):
            ratio = f"{x / x0:13.4f}" if x0 else f"{'':>13}"
            lines.append(f"{label:<14} {x0:>10.6g} {x:>12.6g} {e:>10.2g} {ratio}")
        else:
            lines.append(f"{label:<14} {x0:>10.6g}   not identified: {_why(fit, name, joints)} (kept the model's)")
    return "\n".join([*lines, "", snippet(fit, config)])


def _why(fit: Fit, name: str, joints: Sequence[str]) -> str:
    """Why a parameter was left out: its joint never moved one way for a window, or the
    equations do not tell it from the others."""
    if "[" in name:
        j = int(name[:-1].split("[")[1])
        if fit.per_joint[j] == 0:
            return f"{joints[j]} moved one way through no window"
    return "the equations do not tell it from the others"


def _label(name: str, joints: Sequence[str]) -> str:
    """viscous[1] -> viscous q2 (the joint's name)."""
    if "[" not in name:
        return name
    what, j = name[:-1].split("[")
    return f"{what} {joints[int(j)]}"


def snippet(fit: Fit, config: Config) -> str:
    """The [model] keys of the fit, to put in the robot's config in place of its own."""
    model = fitted_config(config, fit).model
    arm = make_arm(config)
    lines = ["# identified: put these into [model] and [model.friction] of the robot's config",
             "[model]"]
    for name in arm.identifiable:
        note = "" if math.isfinite(fit.value(name)) else "  # not identified: the model's value"
        lines.append(f"{name} = {getattr(model, name):.6g}{note}")
    lines.append("[model.friction]")
    for what in FRICTION:
        values = ", ".join(f"{x:.6g}" for x in getattr(model.friction, what))
        missing = [joint.name for j, joint in enumerate(config.joints) if not math.isfinite(fit.value(f"{what}[{j}]"))]
        note = f"  # not identified on {', '.join(missing)}: the model's value" if missing else ""
        lines.append(f"{what} = [{values}]{note}")
    return "\n".join(lines)


def identify_run(config: Config, config_file, run_id: int, passes: Sequence[int] | None, window: float
                 ) -> tuple[Fit, Config, list[int]]:
    """`railc-hil identify`: the fit of run ``run_id`` of the config's store, the run's own config
    (its stored one) and the passes fitted. Refused in velocity mode."""
    from railc_hil.app.plotting import stored_config

    with Store(config.store.path, read_only=True) as store:
        info = store.run_info(run_id)  # "no run N" first
        run_config = stored_config(store, run_id, config_file, config)
        # the backend's mode as the run's descriptor recorded it (None before schema 6: the config's)
        if run_config.learning.command_mode == "velocity" or info.descriptor.command_mode == "velocity":
            raise IdentificationError(f"run {run_id}: " + velocity_mode(run_config).removeprefix("identification: "))
        found = stored_passes(store, run_id, passes, info.sample_time)
    return fit_model(run_config, [m for _, m in found], window), run_config, [i for i, _ in found]

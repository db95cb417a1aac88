"""The config `railc-hil run --resume RUN` continues under: the run's own, stored with it, unless
a ``--config`` is given; then the given one, with a warning naming what differs from the run's.
The store is found through the given config (else the built-in default's), since a store copied
from a robot keeps the robot's paths in its runs' configs."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from railc_hil.app.config import Config, load_config, parse_config
from railc_hil.data.store import Store

# what may differ without changing the run: the plan's length, and where its files are
PLACES = frozenset({"run.iterations", "store.path", "output.plots_dir"})
SHOWN = 4  # differing keys named in the warning; the rest are counted


def config_to_resume(run_id: int, config_file: Path | None, adjust: Callable[[Config], Config]) -> Config:
    """Run ``run_id``'s config (its store and plots where ``config_file``'s are), or the config
    of ``config_file`` when given, after a warning on stderr if it differs from the run's; either
    with the command line's overrides (``adjust``), which the comparison sees on both."""
    located = load_config(config_file)
    with Store(located.store.path, read_only=True) as store:
        store.run_info(run_id)  # "no run N" before anything else
        stored = adjust(parse_config(store.config_toml(run_id), f"run {run_id}'s stored config"))
    if config_file is None:
        return stored.model_copy(update={"store": located.store, "output": located.output})
    located = adjust(located)
    differing = [d for d in differences(stored.model_dump(mode="json"), located.model_dump(mode="json"))
                 if d[0] not in PLACES]
    if differing:
        named = ", ".join(f"{key} ({shown(was)} -> {shown(now)})" for key, was, now in differing[:SHOWN])
        more = f" and {len(differing) - SHOWN} more" if len(differing) > SHOWN else ""
        print(f"warning: run {run_id} was started with another config than {config_file}: {named}{more}; resuming "
              f"under {config_file} as given (without --config, under the run's own)", file=sys.stderr)
    return located


def shown(value: Any) -> str:
    return "unset" if value is None else json.dumps(value)


def differences(was: Any, now: Any, key: str = "") -> Iterator[tuple[str, Any, Any]]:
    """(dotted key, old value, new value) of every leaf that differs between two config dumps."""
    if isinstance(was, dict) and isinstance(now, dict):
        for name in sorted(set(was) | set(now)):
            yield from differences(was.get(name), now.get(name), f"{key}.{name}" if key else name)
    elif was != now:
        yield key, was, now

"""Which build of the tick path runs: compiled by mypyc into the wheel, or the same sources interpreted.

The modules of ``COMPILED`` (the loop, the supervisor, the laws' tick, the axis group, the
in-process emulator) are plain Python; ``setup.py`` compiles exactly this list with mypyc when
the package is built (a platform wheel, or an editable install's build in place) and records
each source's SHA-256 beside it (``compiled-sources.json``). There is one source: the compiled
build and the interpreted one run the same passes bit for bit (tests/test_compiled_build.py).

A compiled module's extension would shadow its ``.py`` for Python's own import system, so
``install()`` puts a finder in front of it that decides once per process for the whole list:
compiled when every extension is there and was built from the sources beside it; otherwise
all interpreted, never a mix (compiled code expects the compiled classes of its neighbours).
The interpreted build serves where the wheel was built without a C compiler, where a source
was edited after its build (rerun ``scripts/bootstrap``), and where ``RAILC_HIL_INTERPRETED=1``
asks for it (benchmarks side by side, the equality test). ``warn_if_interpreted`` says so once.

Standard library only, and nothing is hashed before the first compiled module is looked up:
``railc-hil --help`` pays nothing. ``python railc_hil/compiled.py --sources`` lists the
sources (scripts/bootstrap rebuilds when they change).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path

# The tick path, compiled together as one mypyc group (compiled code calls its neighbours
# natively). A module named here is compiled; nothing else is, and nothing else needs to know.
COMPILED = (
    "railc_hil.hal.axes",
    "railc_hil.control.laws",
    "railc_hil.runtime.safety",
    "railc_hil.runtime.loop",
    "sim_backend.plant",
    "sim_backend.native_plant",
)
GROUP = "railc_hil_tick"  # mypyc's shared library: railc_hil_tick__mypyc.<suffix> at the top level
MANIFEST = "compiled-sources.json"  # written by setup.py's build beside this file
INTERPRETED_ENV = "RAILC_HIL_INTERPRETED"
ROOT = Path(__file__).resolve().parents[1]  # the folder holding railc_hil/ and sim_backend/

log = logging.getLogger(__name__)


def source_path(module: str) -> str:
    """``railc_hil/runtime/loop.py`` for ``railc_hil.runtime.loop``, relative to ROOT."""
    return module.replace(".", "/") + ".py"


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def manifest(root: Path = ROOT) -> dict:
    """What the build records: the group library's file name and each source's digest."""
    return {"group": GROUP + "__mypyc" + importlib.machinery.EXTENSION_SUFFIXES[0],
            "modules": {m: digest(root / source_path(m)) for m in COMPILED}}


@dataclass(frozen=True)
class Build:
    compiled: bool
    reason: str  # why the interpreted build runs; "" when compiled


def decide(root: Path = ROOT) -> Build:
    """Compiled when every module of COMPILED has its extension under ``root`` and was built from
    the source beside it, and the environment does not ask for the interpreted build."""
    if os.environ.get(INTERPRETED_ENV, "") not in ("", "0"):
        return Build(False, f"{INTERPRETED_ENV} asks for it")
    try:
        recorded = json.loads((root / "railc_hil" / MANIFEST).read_text())
    except FileNotFoundError:
        return Build(False, "this install was built without the compiler (no mypyc or no C compiler at build time)")
    except (OSError, ValueError) as exc:
        return Build(False, f"unreadable {MANIFEST}: {exc}")
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    if not (root / recorded.get("group", "")).is_file():
        return Build(False, f"no compiled modules for this interpreter ({suffix})")
    for module in COMPILED:
        source = root / source_path(module)
        if not source.with_suffix(suffix).is_file():
            return Build(False, f"{module} has no compiled module")
        if recorded.get("modules", {}).get(module) != digest(source):
            return Build(False, f"{source_path(module)} changed since it was compiled (rerun scripts/bootstrap)")
    return Build(True, "")


class _Selector(importlib.abc.MetaPathFinder):
    """Finds the modules of COMPILED as the decision says; every other module is not its business."""

    def __init__(self) -> None:
        self._build: Build | None = None

    @property
    def build(self) -> Build:
        if self._build is None:
            self._build = decide()
        return self._build

    def find_spec(self, name, path, target=None):  # noqa: ANN001 (importlib's signature)
        if name not in COMPILED or path is None:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or self.build.compiled or not isinstance(spec.loader, importlib.machinery.ExtensionFileLoader):
            return spec
        source = Path(spec.origin).with_name(name.rpartition(".")[2] + ".py")
        return importlib.util.spec_from_file_location(name, source)


_SELECTOR = _Selector()


def install() -> None:
    """Put the selector first on sys.meta_path (once; railc_hil's and sim_backend's __init__ call it)."""
    if _SELECTOR not in sys.meta_path:
        sys.meta_path.insert(0, _SELECTOR)


def build() -> Build:
    """The build this process runs (decided on first use, then fixed)."""
    return _SELECTOR.build


def loaded() -> dict[str, str]:
    """Each compiled-list module imported so far and the file it came from."""
    return {m: sys.modules[m].__file__ or "" for m in COMPILED if m in sys.modules}


_warned = False


def warn_if_interpreted() -> None:
    """One warning per process when the interpreted build runs unasked (as the compiled plant's)."""
    global _warned
    found = build()
    if not found.compiled and not _warned and not found.reason.startswith(INTERPRETED_ENV):
        _warned = True
        log.warning("compiled tick path unavailable (%s); running it interpreted, about 2x slower", found.reason)


if __name__ == "__main__":
    if sys.argv[1:] == ["--sources"]:
        print("\n".join(source_path(m) for m in COMPILED))
    else:
        print(f"usage: {sys.argv[0]} --sources", file=sys.stderr)
        sys.exit(2)

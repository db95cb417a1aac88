"""The build's one step beyond pyproject.toml: the tick path compiled by mypyc into the wheel.

The modules are railc_hil/compiled.py's COMPILED (one list, read here without importing the
package). A build without mypyc, or with ``RAILC_HIL_PURE_BUILD=1``, or where the C compiler
fails, is the same package interpreted (a warning here; railc_hil.compiled warns at run time).
A type error in a compiled module fails the build: mypyc compiles what the types say, so a
wrong annotation would be a wrong program. After a successful build the sources' digests go
beside railc_hil/compiled.py, so a source edited later is run interpreted, never stale.
"""

from __future__ import annotations

import json
import os
import runpy
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).resolve().parent
TICK = runpy.run_path(str(HERE / "railc_hil" / "compiled.py"), run_name="railc_hil_compiled_list")
NATIVE = runpy.run_path(str(HERE / "sim_backend" / "native_build.py"), run_name="railc_hil_native_flags")
PURE_ENV = "RAILC_HIL_PURE_BUILD"


def warn(text: str) -> None:
    print(f"railc-hil build: {text}; the tick path stays interpreted", file=sys.stderr)


def tick_path_extensions() -> list:
    if os.environ.get(PURE_ENV, "") not in ("", "0"):
        warn(f"{PURE_ENV} is set")
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        warn("mypyc is not installed")
        return []
    sources = [TICK["source_path"](m) for m in TICK["COMPILED"]]
    # the compiled plant's step without ctypes, with the flags of the library built on first use
    # (no fused multiply-add, no builtin maths: the same numbers as the Python plant)
    flags = [f for f in NATIVE["DEFAULT_FLAGS"] if f not in ("-Werror", "-fvisibility=hidden")]
    step = Extension("sim_backend._arm_plant_step", ["sim_backend/native/arm_plant_step.c"], extra_compile_args=flags,
                     libraries=["m"])
    return [*mypycify(sources, opt_level="3", group_name=TICK["GROUP"]), step]


class BuildTickPath(build_ext):
    """build_ext that falls back to the interpreted package when compiling fails, and records
    what it compiled when it succeeds."""

    def run(self) -> None:
        if not self.extensions:
            return
        try:
            super().run()
        except Exception as exc:  # noqa: BLE001 (a missing compiler shows up as several distutils errors)
            warn(f"compiling failed ({exc})")
            return
        root = HERE if self.inplace else Path(self.build_lib)
        target = root / "railc_hil" / TICK["MANIFEST"]
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(TICK["manifest"](HERE), indent=1) + "\n")


setup(ext_modules=tick_path_extensions(), cmdclass={"build_ext": BuildTickPath})

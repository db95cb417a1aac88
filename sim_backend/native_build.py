"""Compile a C source shipped with the package into a shared library, once per source and flags.

The package carries its C sources as package data, so an install from a wheel, run from any
folder, can still build them: the machine's gcc (or $CC) compiles into a per-user cache folder,
and the library's file name holds a hash of what went into it (source bytes, compiler, flags).
A changed source or flag set therefore builds a new file instead of loading a stale one, and
an unchanged one is loaded at the cost of one stat. Several processes may build at once (a
sweep's workers): each compiles to a temporary file of its own and renames it into place,
which is atomic, so none ever loads a half-written library.

Nothing here is specific to one library: the compiled plant uses it, and so can the emulated
DMC2610 library (sim_backend/dmc2610_emu.c) once its Makefile goes.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

# No fused multiply-add (-ffp-contract=off) and no builtin maths (-fno-builtin: gcc would merge
# sin and cos of one angle into sincos, or fold calls): a C translation of Python arithmetic then
# rounds exactly as Python does. -O2 is still most of the speed.
DEFAULT_FLAGS = ("-O2", "-std=c11", "-Wall", "-Wextra", "-Werror", "-fPIC", "-fvisibility=hidden",
                 "-ffp-contract=off", "-fno-builtin")
CACHE_ENV = "RAILC_HIL_NATIVE_CACHE"


class NativeBuildError(RuntimeError):
    """The library cannot be built here (no compiler, a compile error, no writable cache)."""


def cache_dir() -> Path:
    """$RAILC_HIL_NATIVE_CACHE, else $XDG_CACHE_HOME/railc-hil/native, else ~/.cache/railc-hil/native."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "railc-hil" / "native"


def compiler() -> str:
    """Absolute path of $CC (default gcc) on PATH; NativeBuildError when there is none."""
    name = os.environ.get("CC") or "gcc"
    found = shutil.which(name)
    if found is None:
        raise NativeBuildError(f"no C compiler: {name!r} is not on PATH")
    return found


def package_source(package: str, relative: str) -> bytes:
    """The bytes of a C source shipped as package data (works from a wheel or a checkout)."""
    try:
        return resources.files(package).joinpath(relative).read_bytes()
    except (FileNotFoundError, ModuleNotFoundError) as exc:
        raise NativeBuildError(f"{package}/{relative} is not installed with the package") from exc


def build(name: str, source: bytes, flags: Sequence[str] = DEFAULT_FLAGS, libraries: Sequence[str] = ("m",),
          timeout: float = 120.0) -> Path:
    """The shared library ``lib<name>-<hash>.so`` built from ``source``, from the cache if there.

    The hash covers the source, the compiler's path and every flag, so the file name says
    exactly what it was built from."""
    cc = compiler()
    link = [f"-l{lib}" for lib in libraries]
    key = hashlib.sha256(b"\0".join([source, cc.encode(), *(f.encode() for f in (*flags, *link))])).hexdigest()
    folder = cache_dir()
    target = folder / f"lib{name}-{key[:16]}.so"
    if target.exists():
        return target
    try:
        folder.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=folder))
    except OSError as exc:
        raise NativeBuildError(f"cannot write the build cache {folder}: {exc.strerror}") from exc
    try:
        src = work / f"{name}.c"
        src.write_bytes(source)
        out = work / target.name
        try:
            done = subprocess.run([cc, *flags, "-shared", "-o", str(out), str(src), *link],
                                  capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise NativeBuildError(f"running {cc} failed: {exc}") from exc
        if done.returncode != 0:
            raise NativeBuildError(f"{cc} could not build {name}:\n{done.stderr.strip()}")
        os.replace(out, target)  # atomic: a concurrent builder's identical file may be replaced, never torn
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return target

"""The profile file: a learned feed-forward profile and its gains, outside the store.

``telemetry fetch-profile`` writes one, ``run --profile FILE`` reads one, and other tools may
produce them, so the format is plain NumPy NPZ (``numpy.savez``, never pickle) with:

    format       0-d str    "railc-hil-profile/1"
    feedforward  (N, n)     float64, H for the next pass, row k at k*Ts
    kp, kd       (n,)       gains of the next pass
    sample_time  0-d float  Ts in s
    iteration    0-d int    the pass the profile was learned from
    sha256       0-d str    railc_hil.data.store.array_checksum(feedforward)
    run_id       0-d int    optional: the run it came from (0 or absent: none)
    learning_gain 0-d float optional: the law's alpha / gamma for the next pass (absent: the config's)

Reading checks everything it can (tag, keys, shapes, finiteness, checksum) because a wrong
profile drives real actuators; ``check_profile_fits`` then checks it against the experiment,
and the same check guards profiles taken from the store on ``--resume``.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np

from railc_hil.data.npz_members import Member, NpzError, read_members
from railc_hil.data.store import StoredProfile, array_checksum

FORMAT = "railc-hil-profile/1"
REQUIRED_KEYS = ("format", "feedforward", "kp", "kd", "sample_time", "iteration", "sha256")
OPTIONAL_KEYS = ("run_id", "learning_gain")


class ProfileError(ValueError):
    """A profile that cannot be used; the message names the file (or source) and the problem."""


def _validate(where: str, profile: StoredProfile) -> None:
    """The consistency every profile needs, whatever experiment it is for."""
    ff = np.asarray(profile.feedforward)
    if ff.ndim != 2:
        raise ProfileError(f"{where}: feedforward has shape {ff.shape}, expected (samples, axes)")
    if ff.dtype.kind != "f":
        raise ProfileError(f"{where}: feedforward has dtype {ff.dtype}, expected float64")
    n = ff.shape[1]
    for name, gains in (("kp", profile.kp), ("kd", profile.kd)):
        if len(gains) != n:
            raise ProfileError(f"{where}: {name} has {len(gains)} gains, feedforward {n} axes")
    bad = int(np.count_nonzero(~np.isfinite(ff)))
    if bad:
        raise ProfileError(f"{where}: feedforward has {bad} non-finite values (NaN or inf)")
    if not (np.isfinite(profile.kp).all() and np.isfinite(profile.kd).all()):
        raise ProfileError(f"{where}: kp or kd has non-finite values")
    if not (math.isfinite(profile.sample_time) and profile.sample_time > 0):
        raise ProfileError(f"{where}: sample_time must be a finite value > 0, got {profile.sample_time}")
    if profile.iteration < 0:
        raise ProfileError(f"{where}: iteration must be >= 0, got {profile.iteration}")
    gain = profile.learning_gain
    if gain is not None and not (math.isfinite(gain) and gain > 0):
        raise ProfileError(f"{where}: learning_gain must be a finite value > 0, got {gain}")


def write_profile(path: Path, profile: StoredProfile) -> None:
    """Write ``profile`` to ``path`` atomically: a temporary file in the same folder, fsynced,
    then ``os.replace``, so a crash leaves either the old file or the whole new one."""
    path = Path(path)
    _validate(str(path), profile)
    ff = np.ascontiguousarray(profile.feedforward, dtype=np.float64)
    arrays = {
        "format": np.array(FORMAT),
        "feedforward": ff,
        "kp": np.asarray(profile.kp, dtype=np.float64),
        "kd": np.asarray(profile.kd, dtype=np.float64),
        "sample_time": np.array(float(profile.sample_time)),
        "iteration": np.array(int(profile.iteration), dtype=np.int64),
        "sha256": np.array(array_checksum(ff)),
        "run_id": np.array(int(profile.run_id), dtype=np.int64),
    }
    if profile.learning_gain is not None:
        arrays["learning_gain"] = np.array(float(profile.learning_gain))
    atomic_write(path, lambda f: np.savez(f, **arrays))


def atomic_write(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """Run ``write(file)`` on a temporary sibling of ``path`` and move it into place. The file
    gets the mode any program's new file gets (0666 less the umask: 0644 usually), not the
    0600 of the temporary file: exports and profiles are for other people's tools."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w+b") as f:  # readable too: HDF5 reads back what it writes
            write(f)  # a file object, so numpy does not append ".npz" to the name
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable (POSIX)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def _umask() -> int:
    mask = os.umask(0)  # the only way to read it is to set it
    os.umask(mask)
    return mask


def _scalar(where: str, arrays: dict[str, np.ndarray], key: str, kinds: str) -> np.ndarray:
    value = arrays[key]
    if value.shape != () or value.dtype.kind not in kinds:
        raise ProfileError(f"{where}: {key} must be a scalar, found dtype {value.dtype} shape {value.shape}")
    return value


def _starts_like_zip(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(4) == b"PK\x03\x04"
    except OSError:
        return False


MAX_AXES = 64
MAX_ELEMENTS = 1 << 24  # feedforward values read when no shape is expected (128 MiB of float64)
MAX_SCALAR_BYTES = 1024  # a 0-d member: the tag, a checksum, a number


def _check_declared(where: str, members: dict[str, Member], expected: tuple[int, int] | None) -> None:
    """Every member read is checked from its header first: present, not cut short, the shape
    and size expected; so nothing is allocated for a file that would not be accepted."""
    missing = [k for k in REQUIRED_KEYS if k not in members]
    if missing:
        raise ProfileError(f"{where}: missing {', '.join(missing)} (found {', '.join(sorted(members)) or 'nothing'})")
    read = [members[key] for key in (*REQUIRED_KEYS, *OPTIONAL_KEYS) if key in members]
    for m in read:
        if m.dtype.hasobject:
            raise ProfileError(f"{where}: {m.name} holds pickled (object) data, which profile files never do")
    ff = members["feedforward"]
    if len(ff.shape) != 2 or ff.dtype != np.float64:
        raise ProfileError(f"{where}: feedforward must be (samples, axes) float64, found {ff.describe()}")
    if expected is not None and ff.shape[1] != expected[1]:
        raise ProfileError(f"{where}: axis count does not match: expected {expected[1]} axes, found {ff.shape[1]} "
                           f"(feedforward {ff.shape}, from its header)")
    if expected is not None and ff.shape[0] != expected[0]:
        raise ProfileError(f"{where}: shape does not match: expected {expected[0]} samples {expected}, found "
                           f"{ff.shape} (from its header)")
    if math.prod(ff.shape) > MAX_ELEMENTS or ff.shape[1] > MAX_AXES:
        raise ProfileError(f"{where}: feedforward declares {ff.shape}, larger than any profile ({MAX_ELEMENTS} values)")
    for key in ("kp", "kd"):
        g = members[key]
        if len(g.shape) != 1 or g.dtype.kind not in "iuf" or g.shape[0] > MAX_AXES:
            raise ProfileError(f"{where}: {key} must be a 1-d numeric array of one gain per axis, found {g.describe()}")
    for key in ("format", "sample_time", "iteration", "sha256", *OPTIONAL_KEYS):
        m = members.get(key)
        if m is not None and (m.shape != () or m.dtype.itemsize > MAX_SCALAR_BYTES):
            raise ProfileError(f"{where}: {key} must be a scalar, found {m.describe()}")
    for m in read:
        if m.cut_short:
            raise ProfileError(f"{where}: {m.name} is cut short: its header declares {m.describe()}, "
                               f"{m.header_bytes + m.data_bytes} bytes, the file holds {m.stored_bytes}")


def read_profile(path: Path, expected_shape: tuple[int, int] | None = None) -> StoredProfile:
    """Load and verify a profile file; any problem is a ProfileError naming the file.

    ``expected_shape`` (samples, axes) is compared with the declared shape before any array
    is loaded; without it only a generous size bound applies."""
    path = Path(path)
    where = str(path)
    if not path.exists():
        raise ProfileError(f"{where}: no such file")
    if not path.is_file():
        raise ProfileError(f"{where}: not a file")
    if not _starts_like_zip(path):
        raise ProfileError(f"{where}: not an npz file")
    try:
        members = read_members(path)
    except NpzError as exc:
        raise ProfileError(f"{where}: {exc}") from exc
    except OSError as exc:
        raise ProfileError(f"{where}: unreadable ({exc.strerror or exc})") from exc
    _check_declared(where, members, expected_shape)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in (*REQUIRED_KEYS, *OPTIONAL_KEYS) if key in members}
    except PermissionError as exc:
        raise ProfileError(f"{where}: unreadable ({exc.strerror})") from exc
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ProfileError(f"{where}: damaged npz file ({exc})") from exc

    tag = arrays["format"]
    if tag.shape != () or tag.dtype.kind != "U" or str(tag) != FORMAT:
        raise ProfileError(f"{where}: format is {tag!s}, expected {FORMAT}")

    ff = arrays["feedforward"]
    digest = _scalar(where, arrays, "sha256", "U")
    if array_checksum(ff) != str(digest):
        raise ProfileError(f"{where}: feedforward fails its checksum (sha256 mismatch); the file was altered")
    gains = {key: tuple(float(x) for x in arrays[key]) for key in ("kp", "kd")}
    sample_time = float(_scalar(where, arrays, "sample_time", "iuf"))
    iteration = int(_scalar(where, arrays, "iteration", "iu"))
    run_id = int(_scalar(where, arrays, "run_id", "iu")) if "run_id" in arrays else 0
    gain = float(_scalar(where, arrays, "learning_gain", "f")) if "learning_gain" in arrays else None
    profile = StoredProfile(run_id, iteration, gains["kp"], gains["kd"], sample_time, ff.astype(np.float64), gain)
    _validate(where, profile)
    return profile


def describe(profile: StoredProfile) -> str:
    if profile.run_id:
        return f"profile of run {profile.run_id} iteration {profile.iteration}"
    return f"profile of iteration {profile.iteration}"


def check_profile_fits(
    profile: StoredProfile, n_axes: int, n_samples: int, sample_time: float, *, source: str | None = None
) -> None:
    """Refuse a profile made for another experiment: a wrong shape would index past the
    reference, and a wrong sample time would replay the feed-forward at the wrong speed.
    Every mismatch is named with expected and found values; ``source`` (a file name, say)
    prefixes the message."""
    where = source or describe(profile)
    ff = np.asarray(profile.feedforward)
    if ff.ndim != 2:
        raise ProfileError(f"{where}: shape does not match: expected ({n_samples}, {n_axes}), found {ff.shape}")
    problems = []
    found_axes = {ff.shape[1], len(profile.kp), len(profile.kd)}
    if found_axes != {n_axes}:
        problems.append(
            f"axis count does not match: expected {n_axes} axes, found {ff.shape[1]}"
            f" (feedforward {ff.shape}, {len(profile.kp)} kp, {len(profile.kd)} kd)"
        )
    if ff.shape[0] != n_samples:
        problems.append(
            f"shape does not match: expected {n_samples} samples ({n_samples}, {n_axes}), found {ff.shape}"
        )
    if not math.isclose(profile.sample_time, sample_time, rel_tol=1e-9, abs_tol=0.0):
        problems.append(f"sample time does not match: expected {sample_time:g} s, found {profile.sample_time:g} s")
    if problems:
        raise ProfileError(f"{where}: " + "; ".join(problems))
    _validate(where, profile)

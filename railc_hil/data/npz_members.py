"""What the members of an NPZ file declare, read from their .npy headers without loading them.

np.load allocates each array from the shape its header declares, so a small file that declares
a (10**9, 3) array makes the process ask for 24 GB before anything can be checked; and a member
that holds fewer bytes than it declares fails deep inside numpy with a reshape error. Reading
the headers first (a few hundred bytes each; numpy's own parser, which refuses headers over
10 kB) lets a reader compare every shape with what it expects, and see a cut-short member,
before a byte of data is read.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib import format as npy


class NpzError(ValueError):
    """Not an NPZ file, or one whose headers cannot be read; the message says which."""


@dataclass(frozen=True)
class Member:
    name: str
    shape: tuple[int, ...]
    dtype: np.dtype
    header_bytes: int  # where the data starts in the member
    stored_bytes: int  # the member's uncompressed size, from the zip directory

    @property
    def data_bytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize

    @property
    def cut_short(self) -> bool:
        return self.stored_bytes < self.header_bytes + self.data_bytes

    def describe(self) -> str:
        return f"{self.dtype} {self.shape}"


def read_members(path: Path) -> dict[str, Member]:
    """Every ``name.npy`` member's declared shape and dtype; other zip entries are left out."""
    try:
        with zipfile.ZipFile(path) as archive:
            found = {}
            for info in archive.infolist():
                if info.filename.endswith(".npy"):
                    found[info.filename[:-4]] = _member(archive, info)
            return found
    except zipfile.BadZipFile as exc:
        raise NpzError(f"damaged npz file (truncated or corrupt zip: {exc})") from exc
    except (OSError, EOFError, RuntimeError, NotImplementedError) as exc:  # cut zip, encrypted, odd compression
        raise NpzError(f"damaged npz file ({exc})") from exc


def _member(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> Member:
    name = info.filename[:-4]
    with archive.open(info) as f:
        try:
            version = npy.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = npy.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, _, dtype = npy.read_array_header_2_0(f)
            else:
                raise NpzError(f"member {name}: .npy format version {version} is not supported")
        except (ValueError, EOFError, zipfile.BadZipFile) as exc:  # numpy's ValueError: not .npy, bad header
            raise NpzError(f"member {name}: not a readable .npy array ({exc})") from exc
        return Member(name, tuple(int(n) for n in shape), np.dtype(dtype), f.tell(), info.file_size)

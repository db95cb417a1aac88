"""The checksum every stored array carries (the store, profile files, telemetry's profile
message, the run descriptor's reference digest): SHA-256 over the array's dtype string, its
shape as a JSON list and its bytes in C order."""

from __future__ import annotations

import hashlib
import json

import numpy as np


def array_checksum(array: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update(array.dtype.str.encode())
    h.update(json.dumps(list(array.shape)).encode())
    h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()

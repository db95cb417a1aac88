"""A pass summary as a watcher keeps it: what the views show of it, in about 300 bytes.

A watcher keeps up to MAX_ARMS x PASS_WINDOW passes (railc_hil/telemetry/monitor.py); as the
decoded JSON dict a pass took about 1 kB, and one a forger fills with 64-element lists ten times
that. A PassRow keeps the iteration, status and reason and the per-joint values (at most
MAX_JOINTS each) in one array of float64, and reads like the dict it came from (a Mapping of
SUMMARY_FIELDS), so the views need not know.
"""

from __future__ import annotations

import math
import sys
from array import array
from collections.abc import Iterator, Mapping
from typing import Any

PER_JOINT = ("max_abs_error", "rms_error", "peak_torque", "saturated_samples")
SUMMARY_FIELDS = ("iteration", "status", "reason", *PER_JOINT)
MAX_JOINTS = 16  # values kept per per-joint field (a robot description has a handful)
MAX_REASON = 160  # characters of a reason kept ("drive fault (q2: DRIVE)", "following error on q2 ...")


def _number(x: Any) -> float:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else math.nan


class PassRow(Mapping[str, Any]):
    """A sanitised summary's SUMMARY_FIELDS, compact; per-joint lists read back with None where a
    value was missing or not finite, ``saturated_samples`` as ints."""

    __slots__ = ("_head", "_values", "_counts")

    def __init__(self, summary: Mapping[str, Any]) -> None:
        status, reason = summary.get("status"), summary.get("reason")
        self._head = (summary.get("iteration"), sys.intern(status) if isinstance(status, str) else status,
                      reason[:MAX_REASON] if isinstance(reason, str) else reason)
        values, counts = array("d"), bytearray()
        for key in PER_JOINT:
            given = summary.get(key)
            kept = given[:MAX_JOINTS] if isinstance(given, list | tuple) else []
            values.extend(_number(x) for x in kept)
            counts.append(len(kept))
        self._values, self._counts = values, bytes(counts)

    def __getitem__(self, key: str) -> Any:
        if key in ("iteration", "status", "reason"):
            return self._head[("iteration", "status", "reason").index(key)]
        if key not in PER_JOINT:
            raise KeyError(key)
        j = PER_JOINT.index(key)
        start = sum(self._counts[:j])
        cast = int if key == "saturated_samples" else float
        return [None if math.isnan(x) else cast(x) for x in self._values[start:start + self._counts[j]]]

    def __iter__(self) -> Iterator[str]:
        return iter(SUMMARY_FIELDS)

    def __len__(self) -> int:
        return len(SUMMARY_FIELDS)

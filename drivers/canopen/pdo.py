"""The per-cycle PDO path, outside canopen's PDO machinery.

canopen's PdoMap decodes every mapped variable through its object-dictionary wrappers and
notifies a Condition per frame, which alone took 250-370 us per 3-axis cycle here. The mapping
is still canopen's (read from the EDS, written to the drive by SDO at open); this module turns
it into one ``struct`` per PDO once, and decodes received TPDOs on the bus's receive thread into
plain integer lists that the loop reads.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from canopen.objectdictionary import datatypes
from canopen.pdo.base import PdoMap

from drivers.canopen.profile import (
    CONTROLWORD,
    POSITION_ACTUAL,
    STATUSWORD,
    TARGET_TORQUE,
    TORQUE_ACTUAL,
    VELOCITY_ACTUAL,
)

SYNC_TYPES = range(1, 241)  # transmission types sent on every n-th SYNC


def is_sync(pdo: PdoMap) -> bool:
    return pdo.trans_type in SYNC_TYPES


def layout(pdo: PdoMap) -> tuple[struct.Struct, list[int]]:
    """The little-endian struct of a mapping and the object index of each field."""
    codes, indices = ["<"], []
    for var in pdo.map:
        signed = var.od.data_type in datatypes.SIGNED_TYPES
        try:
            codes.append({8: "b", 16: "h", 32: "i", 64: "q"}[var.length])
        except KeyError:
            raise ValueError(f"{pdo.name}: 0x{var.index:04X} is mapped with {var.length} bits; only whole "
                             "bytes of 8, 16, 32 or 64 bits are supported") from None
        if not signed:
            codes[-1] = codes[-1].upper()
        indices.append(var.index)
    return struct.Struct("".join(codes)), indices


@dataclass
class Counters:
    """Traffic that the driver survived rather than used; logged at close."""

    unknown_cob_id: int = 0  # frames no part of the driver expects (a babbling node, another network)
    wrong_dlc: int = 0  # a PDO whose length does not match its mapping
    pdo_before_configuration: int = 0  # TPDOs before the mapping was written and the nodes started
    stale_cycles: int = 0  # cycles whose TPDOs were not all in by the deadline
    emergencies: int = 0
    duplicate_pdos: int = 0  # a second SYNC TPDO of one COB-ID in one cycle, not used (integrity.py)
    syncs_sent: int = 0
    syncs_seen: int = 0  # SYNC frames received: foreign ones, and ours on a bus that echoes them

    def summary(self) -> str:
        return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in vars(self).items())


@dataclass
class CyclicFeedback:
    """Latest raw feedback of every axis and the completeness of the current cycle's TPDO set."""

    n_axes: int
    counters: Counters = field(default_factory=Counters)
    on_statusword: Callable[[int, int], None] = lambda axis, word: None

    def __post_init__(self) -> None:
        self.position = [0] * self.n_axes  # increments
        self.velocity = [0] * self.n_axes  # increments / s
        self.torque = [0] * self.n_axes  # 0.1 % of rated torque, when mapped
        self.armed = False  # set once the drives run the mapping we wrote
        self._expected = 0
        self._pending = 0
        self._cycle = 0
        self._complete = threading.Event()
        self.completed_at = 0.0  # time.monotonic() when the last SYNC TPDO of the cycle came in

    def handler(self, axis: int, pdo: PdoMap) -> Callable[[int, bytearray, float], None]:
        """The receive callback of one TPDO (canopen's network.subscribe signature)."""
        unpack, indices = layout(pdo)
        size = unpack.size
        into = {POSITION_ACTUAL: self.position, VELOCITY_ACTUAL: self.velocity, TORQUE_ACTUAL: self.torque}
        targets = [(i, into.get(index)) for i, index in enumerate(indices)]
        words = [i for i, index in enumerate(indices) if index == STATUSWORD]
        counts = is_sync(pdo)
        if counts:
            self._expected += 1
        # the cycle this PDO was last counted in, and whether it came in the cycle before that:
        # after a cycle it missed, its late answer arrives in the next one, followed by that
        # cycle's own, which is then no duplicate (and wins: it is the newer)
        seen = [-1, False]

        def on_tpdo(can_id: int, data: bytearray, timestamp: float) -> None:
            if not self.armed or len(data) != size:  # counted by the driver's TrafficAccount
                return
            if counts and seen[0] == self._cycle:
                if seen[1]:  # forged, replayed, or an answer to a foreign SYNC
                    self.counters.duplicate_pdos += 1
                    return
                seen[1] = True  # a second one after a late one is a duplicate again
            elif counts:
                seen[1] = seen[0] == self._cycle - 1
            values = unpack.unpack(data)
            for i, dest in targets:
                if dest is not None:
                    dest[axis] = values[i]
            for i in words:
                self.on_statusword(axis, values[i])
            if counts and seen[0] != self._cycle:
                seen[0] = self._cycle
                self._pending -= 1
                if self._pending == 0:
                    self.completed_at = time.monotonic()
                    self._complete.set()

        return on_tpdo

    def start_cycle(self) -> None:
        """Called just before the SYNC goes out."""
        self._cycle += 1
        self._pending = self._expected
        self._complete.clear()

    def wait_until(self, deadline: float) -> bool:
        """True when every SYNC TPDO of this cycle came in by ``deadline`` (time.monotonic):
        waits for them if it is still ahead, judges by their arrival time if it has passed
        (the loop may come to read only at its next tick)."""
        remaining = deadline - time.monotonic()
        if remaining > 0:
            return self._complete.wait(remaining)
        return self._complete.is_set() and self.completed_at <= deadline


class CommandPdo:
    """One axis's RPDO: controlword and target torque packed into a reusable frame."""

    def __init__(self, pdo: PdoMap) -> None:
        self.pack, indices = layout(pdo)
        missing = {CONTROLWORD, TARGET_TORQUE} - set(indices)
        if missing:
            raise ValueError(f"{pdo.name}: mapping lacks " + ", ".join(f"0x{i:04X}" for i in sorted(missing)))
        self.order = indices
        self.cob_id = pdo.cob_id
        if indices == [CONTROLWORD, TARGET_TORQUE]:  # the EDS's mapping: no reordering per cycle
            self.encode = self.pack.pack  # type: ignore[method-assign]

    def encode(self, controlword: int, permille: int) -> bytes:
        return self.pack.pack(*(controlword if i == CONTROLWORD else permille if i == TARGET_TORQUE else 0
                                for i in self.order))

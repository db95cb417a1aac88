"""CAN integrity: what a third node on the bus can do to a run, detected.

CAN has no sender address; any node can send any COB-ID. A node that answers each SYNC with the
drives' TPDO COB-IDs forges feedback; one that sends SYNCs of its own steps the drives (or the
emulated plant) behind the loop's back; one that writes 0x6072 or 0x1016 / 0x6007 by SDO between
passes changes the torque limit or the loss-of-master watch; stray SDO responses desynchronise
the SDO client, whose next request then takes the stray frame for its answer. So:

- every SYNC TPDO is expected once per SYNC cycle: a second one of the same COB-ID in a cycle
  (a forged answer, a replay, an answer to a foreign SYNC, a frame outside the cycle's window)
  is a duplicate, counted, and its values are not used;
- SYNCs received that are not our own (``foreign_syncs``) are counted;
- past ``backend.options.suspect_frames`` of the two in one pass the pass is aborted: its
  feedback can no longer be trusted, so nothing is learned from it;
- the objects in ``WATCHED`` are read after the drives are configured, before every enable and
  after every pass; a change is refused (at enable) or aborts the pass;
- ``CheckedSdoClient`` takes only the response that answers its request (command specifier,
  index and subindex, or the segment's toggle bit) and counts the others as stray.
"""

from __future__ import annotations

import queue
import struct
import time
from typing import Any

from canopen.sdo import SdoClient
from canopen.sdo.constants import RESPONSE_ABORTED
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

# (index, subindex, what): the settings a run relies on, written or checked at open
WATCHED: tuple[tuple[int, int | None, str], ...] = (
    (0x6072, None, "max torque"),
    (0x1016, 1, "consumer heartbeat time (loss-of-master watch)"),
    (0x6007, None, "abort connection option code (loss-of-master reaction)"),
    (0x6060, None, "modes of operation"),
    (0x60C2, 1, "interpolation period"),
    (0x60C2, 2, "interpolation period index"),
    (0x1017, None, "producer heartbeat time"),
)
Snapshot = dict[tuple[int, int | None], int]


def snapshot(drive: Any) -> Snapshot:
    """The watched objects of one drive, read by SDO (drive: drivers.canopen.drive.Drive)."""
    return {(index, sub): drive.read(index, sub) for index, sub, _ in WATCHED}


def changes(drive: Any, before: Snapshot) -> list[str]:
    """What changed on ``drive`` since ``before``, one phrase per object."""
    now = snapshot(drive)
    return [f"{drive.label} 0x{index:04X}{'' if sub is None else f'.{sub}'} ({what}) is 0x{now[index, sub]:X}, "
            f"was 0x{before[index, sub]:X}" for index, sub, what in WATCHED if now[index, sub] != before[index, sub]]


def echoes_own_frames(settings: dict[str, Any]) -> bool:
    """Whether the bus hands us back what we send (so our own SYNCs arrive too)."""
    return settings.get("interface") == "udp_multicast" or bool(settings.get("receive_own_messages"))


def answers(request: bytes, transfer: bytes, response: bytes) -> bool:
    """Whether an SDO ``response`` answers ``request`` (CiA 301 7.2.4.3); ``transfer`` is the
    index and subindex (bytes 1..3) of the transfer's initiate request."""
    if len(response) != 8:
        return False
    ccs, scs = request[0] >> 5, response[0] >> 5
    if response[0] == RESPONSE_ABORTED:
        return response[1:4] == transfer
    if ccs == 2:  # initiate upload -> initiate upload response for the same object
        return scs == 2 and response[1:4] == request[1:4]
    if ccs == 1:  # initiate download -> initiate download response for the same object
        return scs == 3 and response[1:4] == request[1:4]
    if ccs == 3:  # upload segment -> upload segment with the same toggle bit
        return scs == 0 and (response[0] ^ request[0]) & 0x10 == 0
    if ccs == 0:  # download segment -> download segment response with the same toggle bit
        return scs == 1 and (response[0] ^ request[0]) & 0x10 == 0
    return True  # block transfers: not used by this driver, left to canopen


class CheckedSdoClient(SdoClient):
    """canopen's SDO client, taking only responses that answer the request in flight."""

    stray = 0  # responses dropped because they answered no request of ours
    _request = b""
    _transfer = b""

    def request_response(self, sdo_request: bytes | bytearray) -> bytes:
        self._request = bytes(sdo_request)
        if self._request[0] >> 5 in (1, 2):
            self._transfer = self._request[1:4]
        return super().request_response(sdo_request)

    def read_response(self) -> bytes:
        deadline = time.monotonic() + self.RESPONSE_TIMEOUT
        while True:
            try:
                response = self.responses.get(block=True, timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise SdoCommunicationError("No SDO response received") from None
            if not self._request or answers(self._request, self._transfer, response):
                break
            self.stray += 1
        if response[0] == RESPONSE_ABORTED:
            abort_code, = struct.unpack_from("<L", response, 4)
            raise SdoAbortedError(abort_code)
        return response


def check_responses(client: SdoClient) -> CheckedSdoClient:
    """A node's SDO client made a CheckedSdoClient in place: its PDO maps and variables hold
    references to that very object, so it cannot be replaced by a new one."""
    client.__class__ = CheckedSdoClient
    return client  # type: ignore[return-value]

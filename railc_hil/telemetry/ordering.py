"""Which of an arm's statuses is the newest: by the robot's session and sequence number, never
by its clock.

Every live message a robot puts carries (session, seq) in its attachment
(publisher.order_attachment): a session id made when its telemetry starts and a number counting
its messages from 0. Zenoh delivers one publisher's messages in order, so for live statuses of
one session the higher seq is the later; a session not seen before is the robot restarted (its
predecessor is retired: what still comes of it is dropped); a history reply (a robot's
queryable, its history server, a router's storage) never replaces what live data showed. Only
where no sequence exists (a publisher from before them, two history replies of different
sessions) does the robot's ``time`` decide, as before. The clock is otherwise only compared with
this machine's, to warn of a skew (``skew``), which never holds a status back.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

SKEW_WARNING = 30.0  # s between a live status's stamp and its arrival beyond which the robot's clock is off
RETIRED_SESSIONS = 8  # sessions per arm remembered as replaced


@dataclass(frozen=True, slots=True)
class Origin:
    """Where an event came from: live (a subscriber) or a reply to a query; the publishing
    session and the message's number in it (None: it carried none); when it arrived (Unix s)."""

    live: bool
    session: str | None = None
    seq: int | None = None
    received: float | None = None


class Event(tuple):
    """(kind, robot, arm, data), unpacking as that 4-tuple, with its ``origin`` beside it (None
    for an event made by hand: then only the robot's clock orders its statuses)."""

    origin: Origin | None

    def __new__(cls, kind: str, robot: str, arm: str, data: object, origin: Origin | None = None) -> Event:
        event = super().__new__(cls, (kind, robot, arm, data))
        event.origin = origin
        return event


def origin_of(event: tuple) -> Origin | None:
    return getattr(event, "origin", None)


def _stamp(status: dict | None) -> float:
    value = (status or {}).get("time")
    return float(value) if isinstance(value, int | float) else 0.0


@dataclass
class ArmOrder:
    """One arm's ordering state: the current session, the seq of its newest status accepted,
    the sessions it replaced, and whether a live status was accepted yet."""

    session: str | None = None
    seq: int = -1
    retired: deque[str] = field(default_factory=lambda: deque(maxlen=RETIRED_SESSIONS))
    live_seen: bool = False

    def stale(self, origin: Origin | None) -> bool:
        """Whether a message is of a session this arm replaced (a late one of a restarted robot)."""
        return origin is not None and origin.session is not None and origin.session in self.retired

    def admit_status(self, origin: Origin | None, status: dict, shown: dict | None) -> bool:
        """Whether ``status`` replaces ``shown``; records its session and seq if so."""
        if origin is None:  # made by hand: the robot's clock as the only order
            return _stamp(status) >= _stamp(shown) or shown is None
        if origin.session is None or origin.seq is None:
            if origin.live:  # an old publisher: Zenoh's delivery order is its order
                self.live_seen = True
                return True
            return not self.live_seen and (shown is None or _stamp(status) >= _stamp(shown))
        if origin.session in self.retired:
            return False
        if origin.session == self.session:
            if origin.seq <= self.seq:
                return False  # a duplicate (history and live), or overtaken
        elif not origin.live and (self.live_seen or (shown is not None and _stamp(status) < _stamp(shown))):
            return False  # another session's history: never over live data, else the newer by its stamp
        elif self.session is not None:
            self.retired.append(self.session)  # a new session: the robot restarted
        self.session, self.seq = origin.session, origin.seq
        self.live_seen |= origin.live
        return True


def clock_skew(origin: Origin | None, status: dict) -> float | None:
    """The robot's clock minus this machine's (s) at a live status, if beyond SKEW_WARNING."""
    if origin is None or not origin.live or origin.received is None:
        return None
    stamp = status.get("time")
    if not isinstance(stamp, int | float):
        return None
    offset = float(stamp) - origin.received
    return offset if abs(offset) > SKEW_WARNING else None

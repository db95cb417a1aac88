"""Log lines for a terminal or for systemd's journal.

Under systemd, stderr is a stream into the journal and ``JOURNAL_STREAM`` holds its
``DEVICE:INODE``. Then every line starts with a syslog priority, ``<3>`` for an error up to ``<7>``
for debug (sd-daemon(3)), so `journalctl -p err -u railc-hil` finds the aborts, and the level
name is left out (the journal shows the priority itself). The variable is inherited by children
whose stderr may go elsewhere, so it counts only while stderr is still that stream.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

# logging level -> syslog priority (sd-daemon.h: SD_ERR "<3>", SD_WARNING "<4>", SD_INFO "<6>", SD_DEBUG "<7>")
PRIORITIES = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6))
DEBUG_PRIORITY = 7
PLAIN_FORMAT = "%(levelname)s %(name)s: %(message)s"


def priority(level: int) -> int:
    for threshold, prio in PRIORITIES:
        if level >= threshold:
            return prio
    return DEBUG_PRIORITY


def to_journal(stream: TextIO | None = None) -> bool:
    """Whether ``stream`` (default stderr) is the journal stream JOURNAL_STREAM names."""
    value = os.environ.get("JOURNAL_STREAM", "")
    device, _, inode = value.partition(":")
    if not (device.isdigit() and inode.isdigit()):
        return False
    try:
        st = os.fstat((stream or sys.stderr).fileno())
    except (OSError, ValueError):
        return False
    return (st.st_dev, st.st_ino) == (int(device), int(inode))


class JournalFormatter(logging.Formatter):
    """``<N>logger: message``, the prefix on every line (a traceback's too: each line of a stream
    is an entry of its own in the journal)."""

    def __init__(self) -> None:
        super().__init__("%(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{priority(record.levelno)}>"
        return "\n".join(prefix + line for line in super().format(record).split("\n"))


def prefix(level: int, stream: TextIO | None = None) -> str:
    """What a line printed to ``stream`` (default stderr) outside logging starts with: ``<N>`` in
    the journal, nothing elsewhere."""
    return f"<{priority(level)}>" if to_journal(stream) else ""


def configure_logging(level: int, force: bool = False) -> None:
    """The root logger at ``level`` on stderr, formatted for the journal when stderr is one;
    like logging.basicConfig, a no-op when the root logger has handlers already, unless ``force``."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JournalFormatter() if to_journal() else logging.Formatter(PLAIN_FORMAT))
    logging.basicConfig(level=level, handlers=[handler], force=force)

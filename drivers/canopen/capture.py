"""A run's CAN traffic in a file (``backend.options.capture = "var/can/run-{run}.blf"``), written by
python-can's own ``can.Logger``, so the format follows the extension: BLF and ASC for CANalyzer /
CANoe, candump's ``.log``, ``.csv``, ``.trc``, ...

Both directions are captured: the bus is opened with ``receive_own_messages`` so the frames this
master sends (SYNC, RPDOs, SDO requests, its heartbeat, also when the kernel sends it) come back
in bus order beside the drives' frames, and the logger listens on the network's notifier.
Pass boundaries are markers: BLF global markers and ASC events (the writers' ``log_event``);
a format without markers gets them in ``<file>.markers.txt`` (time stamp, text). The writer is
called from the notifier thread and from the session's, so it is behind a lock. (BLF stores a
channel number, which python-can takes from the channel name's trailing digits: can0 is 1.)
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can


class BusCapture(can.Listener):
    """The capture file of one run: ``start(run_id)``, then frames and ``mark``s, ``stop()``."""

    def __init__(self, template: Path) -> None:
        self.template = template
        self.run = "unrecorded"  # a session not started by a recorded run
        self.path: Path | None = None
        self._writer: can.Listener | None = None
        self._markers: Path | None = None
        self._lock = threading.Lock()

    def name_after(self, run_id: int) -> None:
        self.run = str(run_id)

    def start(self) -> Path:
        path = Path(str(self.template).replace("{run}", self.run))
        path.parent.mkdir(parents=True, exist_ok=True)
        with self._lock:
            self._writer = can.Logger(str(path))
            self._markers = None if hasattr(self._writer, "log_event") else path.with_name(path.name + ".markers.txt")
            if self._markers is not None:
                self._markers.write_text("")
        self.path = path
        return path

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.on_message_received(msg)

    def mark(self, text: str) -> None:
        now = time.time()  # the interfaces stamp frames with the wall clock too
        with self._lock:
            if self._writer is None:
                return
            if self._markers is None:
                self._writer.log_event(text, now)
            else:
                with open(self._markers, "a") as f:
                    f.write(f"{now:.6f} {text}\n")

    def stop(self) -> None:
        with self._lock:
            writer, self._writer = self._writer, None
        if writer is not None:
            writer.stop()

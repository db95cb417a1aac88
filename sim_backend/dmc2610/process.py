"""`railc-hil sim-plant dmc2610` as a child process, for the tests and benches that put the
controller in another process than the card (as on the robot, where the card is hardware).

    path = config_variant(Path("configs/dmc2610.toml"), folder, {"clock.kind": "realtime"})
    with PlantProcess(path, card_path) as plant:
        done = run_controller(path, card_path)  # `railc-hil run` with DMC2610_EMU_SHM=card_path
    plant.summary  # the emulator's last log line: relay drop-outs, feed pauses, free-running lag
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
from pathlib import Path

from sim_backend.dmc2610.control import ENV_PATH, EmulatorError

READY = "sim-plant: emulated DMC2610 at"


def config_variant(source: Path, folder: Path, changes: dict[str, object]) -> Path:
    """A config in ``folder`` that extends ``source`` by ``changes`` ({"section.key": value},
    values written as JSON, which TOML reads alike for numbers, strings, booleans and lists)."""
    tables: dict[str, list[str]] = {}
    for dotted, value in changes.items():
        section, key = dotted.rsplit(".", 1)
        tables.setdefault(section, []).append(f"{key} = {json.dumps(value)}")
    text = f"extends = {json.dumps(str(Path(source).resolve()))}\n" + "".join(
        f"\n[{section}]\n" + "\n".join(lines) + "\n" for section, lines in tables.items())
    path = Path(folder) / Path(source).name
    path.write_text(text)
    return path


class PlantProcess:
    def __init__(self, config: Path, card: Path, cwd: Path | None = None, priority: int = 0,
                 start_timeout: float = 60.0) -> None:
        """``priority`` > 0 runs it under SCHED_FIFO (chrt), as a real-time controller would need
        the card to keep up."""
        self.config, self.card, self.cwd, self.priority = Path(config), Path(card), cwd, priority
        self.start_timeout = start_timeout
        self.proc: subprocess.Popen | None = None
        self.summary = ""
        self.stderr = ""

    def environment(self) -> dict[str, str]:
        """The environment a controller needs to find this card."""
        return {**os.environ, ENV_PATH: str(self.card)}

    def __enter__(self) -> PlantProcess:
        command = [sys.executable, "-m", "railc_hil.app.cli", "sim-plant", "dmc2610", "--wire", str(self.card),
                   "--config", str(self.config)]
        if self.priority > 0:
            command = ["chrt", "-f", str(self.priority), *command]
        self.proc = subprocess.Popen(command, cwd=self.cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=self.environment())
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            line = self.proc.stdout.readline() if sel.select(self.start_timeout) else ""
        if not line.startswith(READY):
            self.stop()
            raise EmulatorError(f"sim-plant dmc2610 did not start: {line!r} {self.stderr}")
        return self

    def stop(self) -> int:
        """SIGTERM, then the exit status; ``summary`` holds its final report."""
        proc = self.proc
        if proc is None:
            return 0
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            _, self.stderr = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, self.stderr = proc.communicate(timeout=5)
        lines = [x for x in self.stderr.splitlines() if "sim-plant stopped" in x]
        self.summary = lines[-1] if lines else ""
        self.proc = None
        return proc.returncode

    def __exit__(self, *exc: object) -> None:
        self.stop()


def run_controller(config: Path, card: Path, *args: str, cwd: Path | None = None,
                   timeout: float = 600.0) -> subprocess.CompletedProcess:
    """`railc-hil run --config CONFIG --json ARGS` finding the card at ``card``; the summaries are
    the JSON lines of its stdout."""
    command = [sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(config), "--json", *args]
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, ENV_PATH: str(card)})

"""``railc-hil sim-plant modbus`` as a child process: start it, learn its tty paths, stop it and
read its final report; and variants of a config file to start it with. For tests, benchmarks and
scripts that need the serial plant running beside them; the process is the real command, so what
they exercise is what a user runs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import tomllib
from pathlib import Path

import tomli_w


class SerialPlantProcess:
    """Context manager around one emulator process; ``paths`` are the ttys to open, in line order."""

    def __init__(self, config: Path, lines: int, endpoint: str = "", timeout: float = 20.0) -> None:
        self.config, self.lines, self.endpoint, self.timeout = config, lines, endpoint, timeout
        self.paths: list[str] = []
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> SerialPlantProcess:
        cmd = [sys.executable, "-m", "railc_hil.app.cli", "sim-plant", "modbus", "--config", str(self.config),
               *(["--wire", self.endpoint] if self.endpoint else [])]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        watchdog = threading.Timer(self.timeout, self.proc.kill)  # a readline that never ends ends here
        watchdog.start()
        try:
            while len(self.paths) < self.lines:
                line = self.proc.stdout.readline()
                if not line:
                    raise RuntimeError(f"sim-plant modbus printed {len(self.paths)} of {self.lines} tty paths, "
                                       f"then exited or timed out: {self._stderr()}")
                self.paths.append(line.strip())
        except BaseException:
            self._kill()
            raise
        finally:
            watchdog.cancel()
        return self

    def stop(self) -> dict:
        """SIGTERM, wait, and the JSON report the emulator prints last."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        try:
            out, err = self.proc.communicate(timeout=self.timeout)
        except subprocess.TimeoutExpired:
            self._kill()
            raise RuntimeError("sim-plant modbus did not stop on SIGTERM") from None
        if self.proc.returncode != 0:
            raise RuntimeError(f"sim-plant modbus exited with {self.proc.returncode}: {err}")
        return json.loads(out.strip().splitlines()[-1])

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self._kill()

    def _kill(self) -> None:
        assert self.proc is not None
        self.proc.kill()
        self.proc.communicate(timeout=self.timeout)

    def _stderr(self) -> str:
        assert self.proc is not None
        self.proc.wait(timeout=self.timeout)
        return self.proc.stderr.read().strip()


def config_variant(text: str, options: dict, emulator: dict | None = None, **timing: float) -> str:
    """``text`` (a self-contained config, e.g. `railc-hil config show` output) with its
    [backend.options] replaced by ``options``, its [emulator] by ``emulator`` when given, and the
    given [timing] keys set."""
    data = tomllib.loads(text)
    data.setdefault("backend", {})["options"] = json.loads(json.dumps(options, default=str))  # Paths as str
    if emulator is not None:
        data["emulator"] = json.loads(json.dumps(emulator, default=str))
    data.setdefault("timing", {}).update(timing)
    return tomli_w.dumps(data)

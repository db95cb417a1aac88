"""``railc-hil sim-plant --serial`` as a child process: start it, learn its tty paths, stop it and
read its final report; and variants of a config file to start it with. For tests, benchmarks and
scripts that need the serial plant running beside them; the process is the real command, so what
they exercise is what a user runs."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path


class SerialPlantProcess:
    """Context manager around one emulator process; ``paths`` are the ttys to open, in line order."""

    def __init__(self, config: Path, lines: int, endpoint: str = "", timeout: float = 20.0) -> None:
        self.config, self.lines, self.endpoint, self.timeout = config, lines, endpoint, timeout
        self.paths: list[str] = []
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> SerialPlantProcess:
        cmd = [sys.executable, "-m", "railc_hil.app.cli", "sim-plant", "--serial", self.endpoint, "--config",
               str(self.config)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        watchdog = threading.Timer(self.timeout, self.proc.kill)  # a readline that never ends ends here
        watchdog.start()
        try:
            while len(self.paths) < self.lines:
                line = self.proc.stdout.readline()
                if not line:
                    raise RuntimeError(f"sim-plant --serial printed {len(self.paths)} of {self.lines} tty paths, "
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
            raise RuntimeError("sim-plant --serial did not stop on SIGTERM") from None
        if self.proc.returncode != 0:
            raise RuntimeError(f"sim-plant --serial exited with {self.proc.returncode}: {err}")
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


def toml_value(value: object) -> str:
    """A TOML value (inline tables for dicts) of the plain types configs hold."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (str, Path)):
        return json.dumps(str(value))
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML for {value!r}")


def config_variant(text: str, options: dict, **timing: float) -> str:
    """``text`` (a config with a [backend.options] table) with that table and its sub-tables
    replaced by ``options`` and the given [timing] keys (sample_time, duration) set."""
    body = "".join(f"{k} = {toml_value(v)}\n" for k, v in options.items())
    table = r"(?:(?!\[).*\n)*"  # a table's lines, up to the next header
    text, n = re.subn(rf"^\[backend\.options\]\n{table}(?:\[backend\.options\.[^\]\n]*\].*\n{table})*",
                      lambda _: f"[backend.options]\n{body}\n", text, flags=re.M)
    if n != 1:
        raise ValueError("config_variant: the config needs exactly one [backend.options] table")
    for key, value in timing.items():
        text, n = re.subn(rf"^{key} = .*$", f"{key} = {value!r}", text, count=1, flags=re.M)
        if n != 1:
            raise ValueError(f"config_variant: no timing key {key!r} in the config")
    return text

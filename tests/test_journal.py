"""Log lines under systemd carry syslog priorities, so `journalctl -p err` finds the aborts."""

from __future__ import annotations

import logging
import os
import subprocess
import sys

from railc_hil.app.journal import JournalFormatter, to_journal
from railc_hil.runtime.session import EXIT_ABORTED
from tests.test_session import experiment_text, fault


def record(level: int, message: str) -> logging.LogRecord:
    return logging.LogRecord("railc_hil.x", level, __file__, 1, message, None, None)


def test_every_line_starts_with_its_priority() -> None:
    formatter = JournalFormatter()
    expected = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}
    for level, prio in expected.items():
        assert formatter.format(record(level, "a\nb")) == f"<{prio}>railc_hil.x: a\n<{prio}>b"


def test_only_the_stream_journal_stream_names_counts(tmp_path, monkeypatch) -> None:
    with open(tmp_path / "journal", "w") as journal, open(tmp_path / "other", "w") as other:
        st = os.fstat(journal.fileno())
        monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
        assert to_journal(journal) and not to_journal(other)
        monkeypatch.setenv("JOURNAL_STREAM", "garbage")
        assert not to_journal(journal)
        monkeypatch.delenv("JOURNAL_STREAM")
        assert not to_journal(journal)


def daemon(tmp_path, journal: bool) -> tuple[int, list[str]]:
    cfg = tmp_path / "daemon.toml"
    cfg.write_text(experiment_text(0.3, '[service]\npasses = 4\n' + fault("drive-fault", 1, 40, axis=1)))
    log = tmp_path / "daemon.log"
    with open(log, "w") as err:
        env = {k: v for k, v in os.environ.items() if k not in ("JOURNAL_STREAM", "NOTIFY_SOCKET")}
        if journal:  # what systemd does: stderr is the journal's stream, named by device and inode
            st = os.fstat(err.fileno())
            env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
        status = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "daemon", "--config", str(cfg)],
                                cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=err, timeout=120).returncode
    return status, log.read_text().splitlines()


def test_the_daemon_in_the_journal(tmp_path) -> None:
    status, lines = daemon(tmp_path, journal=True)
    assert status == EXIT_ABORTED and lines
    assert all(line[:3] in ("<2>", "<3>", "<4>", "<6>", "<7>") for line in lines), lines
    errors = [line for line in lines if int(line[1]) <= 3]  # journalctl -p err
    assert errors == ["<3>railc_hil.alerts: fault alert, run 1 pass 1: drive fault (q2: DRIVE)",  # the robot's alert
                      "<3>railc_hil.runtime.session: pass 1 aborted: drive fault (q2: DRIVE)",
                      "<3>railc_hil.app.daemon: run 1 aborted: drive fault (q2: DRIVE)"]
    assert "<6>railc_hil.runtime.session: pass 0 completed: max|e| " in "\n".join(lines)


def test_the_daemon_on_a_terminal_has_no_prefixes(tmp_path) -> None:
    status, lines = daemon(tmp_path, journal=False)
    assert status == EXIT_ABORTED
    assert "ERROR railc_hil.app.daemon: run 1 aborted: drive fault (q2: DRIVE)" in lines
    assert not any(line.startswith("<") for line in lines)

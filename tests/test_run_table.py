"""The run table as an operator reads it on an 80-column terminal: before, its rows were 106
columns (max|e|, rms e, |tau| and sat for three joints) and wrapped, every row over two lines."""

from __future__ import annotations

import re

from tests.test_cli import railc

FAULT = '[emulator]\nfaults = [{kind = "drive-fault", iteration = 2, sample = 120, axis = 1}]\n'


def test_the_table_fits_80_columns_and_an_abort_reads_on_its_own_line(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace("\n[output]\n", "\n[output]\nplots = false\n") + FAULT)
    done = railc("run", "--config", str(cfg), "--iterations", "3", cwd=tmp_path)
    assert done.returncode == 3, done.stderr
    lines = done.stdout.splitlines()
    start = next(k for k, line in enumerate(lines) if line.split()[:2] == ["it", "max|e_q1|"])
    assert len(lines[start - 1]) <= 80 and lines[start - 1].startswith("errors in q1 rad")  # the units above
    table = lines[start:start + 5]  # the header, passes 0 and 1, the aborted pass 2 and its reason
    assert table[0].split() == ["it", "max|e_q1|", "max|e_q2|", "max|e_d3|", "|u_q1|", "|u_q2|", "|u_d3|", "sat"]
    assert [line.split()[0] for line in table[1:4]] == ["0", "1", "2"]
    assert all(len(line.split()) == 10 for line in table[1:4])  # the row of the aborted pass too
    assert re.fullmatch(r" {5}ABORTED: .*drive fault.*", table[4]), table[4]
    assert all(len(line) <= 80 and line == line.rstrip() for line in table[:4]), table

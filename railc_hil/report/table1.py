"""The paper's Table I (max |e_j| at iterations 0, 5, 10, 15), printed beside our numbers.

The printed figures are kept only to be compared with; docs/table1.md explains why a
consistent model does not reproduce them from the stated gains.
"""

from __future__ import annotations

from railc_hil.data.descriptor import RunDescriptor
from railc_hil.data.metrics import IterationSummary

ITERATIONS = (0, 5, 10, 15)
PAPERS_ARM = "deicing-arm"  # the model the printed figures are of
PAPER = {
    "asl-pd": {
        0: (0.0316, 0.0437, 0.1661),
        5: (0.0007, 0.0008, 0.0040),
        10: (0.0008, 0.0005, 0.0028),
        15: (0.0007, 0.0006, 0.0023),
    },
    "railc": {
        0: (0.0316, 0.0437, 0.1661),
        5: (0.0001, 0.0002, 0.0003),
        10: (5.4e-5, 2.5e-5, 0.0001),
        15: (3.4e-5, 1.3e-5, 5.6e-5),
    },
}


def printed(law: str, run: RunDescriptor, passes: int) -> dict[int, tuple[float, ...]]:
    """The paper's max |e_j| for ``law`` by Table I iteration, those of the ``passes`` a run
    has; empty for a law the paper did not print or beside another arm than its own (``run``'s
    model), which has nothing to compare with."""
    paper = PAPER.get(law) if run.model.name == PAPERS_ARM else None
    return {i: paper[i] for i in ITERATIONS if i < passes} if paper else {}


def format_table(results: dict[str, list[IterationSummary]], run: RunDescriptor) -> str:
    """Rows: law, joint (by name, in its unit), source (paper / ours); columns: the Table I
    iterations. The paper's rows only beside its own arm (``run``'s model): another arm has
    nothing to compare with."""
    its = [i for i in ITERATIONS if all(i < len(r) for r in results.values())]
    w = max(7, *map(len, results))
    joints = [f"{n} [{u}]" for n, u in zip(run.joint_names, run.position_units)]
    jw = max(9, *map(len, joints))
    head = f"{'law':<{w}} {'max|e_j|':<{jw}} {'source':<6} " + " ".join(f"{'it ' + str(i):>10}" for i in its)
    lines = [head, "-" * len(head)]
    for law, summaries in results.items():
        paper = printed(law, run, len(summaries))
        for j, joint in enumerate(joints):
            if paper:
                cells = " ".join(f"{paper[i][j]:>10.2e}" for i in its)
                lines.append(f"{law:<{w}} {joint:<{jw}} {'paper':<6} {cells}")
            cells = " ".join(f"{summaries[i].max_abs_error[j]:>10.2e}" for i in its)
            lines.append(f"{law:<{w}} {joint:<{jw}} {'ours':<6} {cells}")
    return "\n".join(lines)

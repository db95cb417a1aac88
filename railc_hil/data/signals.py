"""Full-rate signals of one pass as the loop recorded them: what the law learns from, the store
keeps, the metrics summarise and telemetry publishes. Here, in data, so persistence does not
depend on the loop that fills it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from railc_hil.control.laws import PassRecord


@dataclass(frozen=True)
class PassSignals:
    """Full-rate signals of one pass, (N, n) arrays in SI units, row k sampled at k*Ts.

    For an aborted pass the arrays hold the samples before the abort."""

    q: np.ndarray
    qdot: np.ndarray
    q_d: np.ndarray
    e: np.ndarray
    edot: np.ndarray
    command: np.ndarray  # command before limits
    applied: np.ndarray  # what was written to the axes
    feedforward: np.ndarray  # H of this pass
    saturated: tuple[int, ...]  # saturated samples per axis
    reference_feedforward: np.ndarray | None = None  # qdot_d in velocity mode, added outside the law

    def record(self) -> PassRecord:
        """What the law learns from, in the law's own terms: in velocity mode the loop adds
        qdot_d to the law's output, so it is taken off again (ASL-PD must not learn it twice)."""
        if self.reference_feedforward is None:
            return PassRecord(self.e, self.edot, self.command, self.applied, self.q, self.qdot)
        ff = self.reference_feedforward
        return PassRecord(self.e, self.edot, self.command - ff, self.applied - ff, self.q, self.qdot)

    def stored(self) -> dict[str, np.ndarray]:
        """The signals the store keeps: q, qdot, q_d, e, tau, H."""
        return {"q": self.q, "qdot": self.qdot, "q_d": self.q_d, "e": self.e, "tau": self.applied,
                "H": self.feedforward}

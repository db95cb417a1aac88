"""Several of the loop's sample hooks (telemetry's live samples, the terminal's progress bar)
behind the one the loop calls."""

from __future__ import annotations

import math
from collections.abc import Sequence

from railc_hil.runtime.loop import SampleHook


class FanOut:
    """Called every gcd of the hooks' periods; each hook still sees only its own ticks."""

    def __init__(self, hooks: Sequence[SampleHook]) -> None:
        self.hooks = tuple(hooks)
        self.every = math.gcd(*(h.every for h in self.hooks))

    def __call__(self, k: int, t: float, q: Sequence[float], qdot: Sequence[float], e: Sequence[float],
                 u: Sequence[float]) -> None:
        for hook in self.hooks:
            if k % hook.every == 0:
                hook(k, t, q, qdot, e, u)


def combine(*hooks: SampleHook | None) -> SampleHook | None:
    """One hook for the loop: None when there is none (the loop then skips the call), the hook
    itself when there is one."""
    present = [h for h in hooks if h is not None]
    if len(present) <= 1:
        return present[0] if present else None
    return FanOut(present)

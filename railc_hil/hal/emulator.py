"""What a plant emulator offers beyond the axis interface: the test rig's hands on the plant.

A real drive has no pass index, no disturbance to switch, no fault to inject and cannot be
put anywhere, so none of this is on AxisGroup. A backend that *is* the emulator (the in-process
``sim``) offers it as ``AxisGroup.emulator``; an emulator behind a wire (CAN, Modbus) offers it
over a side channel of its own, never as objects or registers of the drive's protocol
(sim_backend/control.py; found through its ``Emulator`` entry in ``railc_hil.emulators``,
railc_hil.hal.registry.emulator_control). The session is the only caller.
"""

from __future__ import annotations

from typing import Protocol


class EmulatorControl(Protocol):
    def start_pass(self, iteration: int) -> None:
        """Pass ``iteration`` starts now (after the reset, before tick 0): pass time restarts at
        zero, the disturbance and the injected faults are switched by pass index."""

    def end_pass(self) -> None:
        """The pass has ended (after the abort path's disable if it was aborted): its injected
        faults that have not fired do not fire later, in the next reset."""

    def place(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> bool:
        """Put the plant at (q, qdot), the ideal reset of Assumption 2; False when this emulator
        cannot (the session then moves the axes there). The placed state is reported at the
        axes' next ``cycle()``, which does not advance the plant: the session cycles once after
        placing, so that tick 0 reads it whatever the wire (a CAN drive answers only SYNCs)."""

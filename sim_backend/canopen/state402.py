"""The drive side of the CiA 402 state machine, which canopen's LocalNode does not have.

Commands are decoded from the controlword as CiA 402 defines them (bit patterns, fault reset
on the rising edge of bit 7); the statusword is the state's pattern plus "voltage enabled" in
the powered states and "remote" always. Torque is produced in Operation enabled only.
"""

from __future__ import annotations

from enum import IntEnum

from sim_backend.canopen.profile import (
    CMD_DISABLE_VOLTAGE,
    CMD_QUICK_STOP,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    CW_FAULT_RESET,
    SW_REMOTE,
    SW_VOLTAGE_ENABLED,
)


class State(IntEnum):
    """The statusword pattern of each state (bits 0-3, 5, 6)."""

    NOT_READY_TO_SWITCH_ON = 0x00
    SWITCH_ON_DISABLED = 0x40
    READY_TO_SWITCH_ON = 0x21
    SWITCHED_ON = 0x23
    OPERATION_ENABLED = 0x27
    QUICK_STOP_ACTIVE = 0x07
    FAULT_REACTION_ACTIVE = 0x0F
    FAULT = 0x08


POWERED = {State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE}
S = State


def _is(word: int, command: tuple[int, int]) -> bool:
    mask, value = command
    return word & mask == value


class StateMachine402:
    def __init__(self) -> None:
        self.state = State.SWITCH_ON_DISABLED  # transitions 0 and 1 happen at power-up
        self.refuse_enable = False  # fault injection: the drive never leaves Switch on disabled
        self._last_controlword = 0

    @property
    def statusword(self) -> int:
        return self.state | (SW_VOLTAGE_ENABLED if self.state in POWERED else 0) | SW_REMOTE

    @property
    def producing_torque(self) -> bool:
        return self.state is State.OPERATION_ENABLED

    def fault(self) -> None:
        """A drive fault: through Fault reaction active (power removed) to Fault."""
        self.state = State.FAULT

    def controlword(self, word: int) -> State:
        rising = word & ~self._last_controlword
        self._last_controlword = word
        st = self.state
        if st in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            if st is S.FAULT and rising & CW_FAULT_RESET:
                self.state = S.SWITCH_ON_DISABLED  # transition 15
            return self.state
        if word & CW_FAULT_RESET:  # fault reset outside Fault: no command
            return st
        if _is(word, CMD_DISABLE_VOLTAGE):  # transitions 7, 9, 10, 12
            nxt = S.SWITCH_ON_DISABLED
        elif _is(word, CMD_QUICK_STOP):  # 7, 10 (not enabled), 11 (enabled)
            nxt = S.QUICK_STOP_ACTIVE if st in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE) else S.SWITCH_ON_DISABLED
        elif _is(word, CMD_SHUTDOWN):  # 2, 6, 8
            nxt = S.READY_TO_SWITCH_ON if st is not S.QUICK_STOP_ACTIVE else st
        elif _is(word, CMD_SWITCH_ON):  # switch on / disable operation: 3, 5
            nxt = S.SWITCHED_ON if st in (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED) else st
        else:  # 0x0F, enable operation: 4, 16, and 3 + 4 from Ready to switch on
            nxt = S.OPERATION_ENABLED if st in (S.SWITCHED_ON, S.QUICK_STOP_ACTIVE, S.READY_TO_SWITCH_ON) else st
        if st is S.SWITCH_ON_DISABLED and nxt is not S.SWITCH_ON_DISABLED and (
            self.refuse_enable or nxt is not S.READY_TO_SWITCH_ON
        ):
            nxt = st  # only shutdown leaves Switch on disabled (and not when refusing)
        self.state = nxt
        return nxt

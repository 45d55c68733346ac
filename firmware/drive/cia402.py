"""The CiA 402 power state machine (CiA 402-2 section 7.3.2, figure 8), torque modes only.

    NOT READY TO SWITCH ON -1-> SWITCH ON DISABLED -2-> READY TO SWITCH ON -3-> SWITCHED ON
        -4-> OPERATION ENABLED;  back: 5 (disable operation), 6/8 (shutdown), 7/9/10/12
        (disable voltage, quick stop outside OE), 11 (quick stop) -> QUICK STOP ACTIVE -16-> OE
    any powered state --fault--> FAULT REACTION ACTIVE -14-> FAULT -15 (fault reset)-> SOD

Controlword bits: 0 switch on, 1 enable voltage, 2 quick stop (active low), 3 enable
operation, 7 fault reset (rising edge). Statusword bits: 0 ready to switch on, 1 switched on,
2 operation enabled, 3 fault, 4 voltage enabled, 5 quick stop, 6 switch on disabled, 7 warning,
9 remote, 10 target reached, 11 internal limit active, 12 (cst) drive follows the command.

Quick stop option code 2: in QUICK STOP ACTIVE the torque ramps to zero, then the machine goes
to SWITCH ON DISABLED by itself (transition 12). Fault reaction: the torque ramps to zero (or is
cut at once when the current measurement itself failed), then FAULT with the bridge off.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import Final


class State(enum.Enum):
    NOT_READY_TO_SWITCH_ON = 0x0000
    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0021
    SWITCHED_ON = 0x0023
    OPERATION_ENABLED = 0x0027
    QUICK_STOP_ACTIVE = 0x0007
    FAULT_REACTION_ACTIVE = 0x000F
    FAULT = 0x0008


CW_SWITCH_ON: Final = 0x0001
CW_ENABLE_VOLTAGE: Final = 0x0002
CW_QUICK_STOP: Final = 0x0004
CW_ENABLE_OPERATION: Final = 0x0008
CW_FAULT_RESET: Final = 0x0080
CW_COMMAND_MASK: Final = 0x000F

SW_VOLTAGE_ENABLED: Final = 0x0010
SW_WARNING: Final = 0x0080
SW_REMOTE: Final = 0x0200
SW_TARGET_REACHED: Final = 0x0400
SW_INTERNAL_LIMIT: Final = 0x0800
SW_CST_FOLLOWS: Final = 0x1000

#: states in which the bridge drives the motor (current loop active)
POWERED: Final = frozenset(
    {State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE}
)


def _statusword_base(state: State) -> int:
    bits = state.value | SW_REMOTE
    if state is not State.NOT_READY_TO_SWITCH_ON:
        bits |= SW_VOLTAGE_ENABLED
    return bits


class Cia402:
    _state: State
    #: the state bits plus voltage enabled (the bridge supply is present) and remote, kept with
    #: the state: an Enum's `.value` is interpreted Python, and the TPDOs read it at every SYNC
    statusword_base: int

    def __init__(
        self,
        *,
        on_state: Callable[[State, State], None],
        fault_resettable: Callable[[], bool],
    ) -> None:
        """`on_state(previous, new)` after every transition; `fault_resettable()` decides a
        fault reset (False: the cause is still there, stay in FAULT)."""
        self.state = State.NOT_READY_TO_SWITCH_ON
        self._on_state = on_state
        self._fault_resettable = fault_resettable
        self._last_controlword = 0
        self.transitions = 0

    @property
    def state(self) -> State:
        return self._state

    @state.setter
    def state(self, state: State) -> None:
        self._state = state
        self.statusword_base = _statusword_base(state)

    @property
    def powered(self) -> bool:
        return self.state in POWERED

    def initialised(self) -> None:
        """Transition 1: self-test and initialisation done."""
        if self.state is State.NOT_READY_TO_SWITCH_ON:
            self._go(State.SWITCH_ON_DISABLED)

    def on_controlword(self, controlword: int) -> None:
        rising_reset = controlword & CW_FAULT_RESET and not self._last_controlword & CW_FAULT_RESET
        self._last_controlword = controlword
        state = self.state
        if state is State.FAULT:
            if rising_reset and self._fault_resettable():
                self._go(State.SWITCH_ON_DISABLED)  # 15
            return
        if state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
            return
        if controlword & CW_FAULT_RESET:
            return  # fault reset outside FAULT: no command (CiA 402 table 48)
        command = controlword & CW_COMMAND_MASK
        if not command & CW_ENABLE_VOLTAGE:
            if state is not State.SWITCH_ON_DISABLED:
                self._go(State.SWITCH_ON_DISABLED)  # 7, 9, 10, 12: disable voltage
            return
        if not command & CW_QUICK_STOP:
            if state is State.OPERATION_ENABLED:
                self._go(State.QUICK_STOP_ACTIVE)  # 11
            elif state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
                self._go(State.SWITCH_ON_DISABLED)  # 7, 10
            return
        if not command & CW_SWITCH_ON:  # shutdown: x110
            if state in (State.SWITCH_ON_DISABLED, State.SWITCHED_ON, State.OPERATION_ENABLED):
                self._go(State.READY_TO_SWITCH_ON)  # 2, 6, 8
            return
        if not command & CW_ENABLE_OPERATION:  # switch on / disable operation: 0111
            if state is State.READY_TO_SWITCH_ON:
                self._go(State.SWITCHED_ON)  # 3
            elif state is State.OPERATION_ENABLED:
                self._go(State.SWITCHED_ON)  # 5
            return
        # switch on + enable operation: 1111
        if state is State.READY_TO_SWITCH_ON:
            self._go(State.SWITCHED_ON)  # 3, then 4 at once
            self._go(State.OPERATION_ENABLED)
        elif state in (State.SWITCHED_ON, State.QUICK_STOP_ACTIVE):
            self._go(State.OPERATION_ENABLED)  # 4, 16

    def quick_stop(self) -> None:
        """Transition 11 without a controlword (e.g. the NMT master left OPERATIONAL)."""
        if self.state is State.OPERATION_ENABLED:
            self._go(State.QUICK_STOP_ACTIVE)

    def quick_stop_done(self) -> None:
        if self.state is State.QUICK_STOP_ACTIVE:
            self._go(State.SWITCH_ON_DISABLED)  # 12 (quick stop option code 2)

    def fault(self) -> None:
        """A fault was detected: 13 (powered states) or straight to FAULT (not powered)."""
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        powered = self.powered
        self._go(State.FAULT_REACTION_ACTIVE)  # 13
        if not powered:
            self.fault_reaction_done()  # nothing to ramp down: 14 at once

    def fault_reaction_done(self) -> None:
        if self.state is State.FAULT_REACTION_ACTIVE:
            self._go(State.FAULT)  # 14

    def _go(self, state: State) -> None:
        previous, self.state = self.state, state
        self.transitions += 1
        self._on_state(previous, state)

"""The CiA 402 power state machine (CiA 402-2 section 7.3.2, figure 8), torque modes only.

    NOT READY TO SWITCH ON -1-> SWITCH ON DISABLED -2-> READY TO SWITCH ON -3-> SWITCHED ON
        -4-> OPERATION ENABLED;  back: 5 (disable operation), 6/8 (shutdown), 7/9/10/12
        (disable voltage, quick stop outside OE), 11 (quick stop) -> QUICK STOP ACTIVE -16-> OE
    any powered state --fault--> FAULT REACTION ACTIVE -14-> FAULT -15 (fault reset)-> SOD

Controlword bits: 0 switch on, 1 enable voltage, 2 quick stop (active low), 3 enable
operation, 7 fault reset (rising edge). Statusword bits: 0 ready to switch on, 1 switched on,
2 operation enabled, 3 fault, 4 voltage enabled, 5 quick stop, 6 switch on disabled, 7 warning,
9 remote, 10 target reached, 11 internal limit active, 12 (cst) drive follows the command.

The reactions follow their option codes (CiA 402-2 section 6.3, objects of the drive's EDS,
defaults in brackets); "ramp" is a torque ramp to zero, then the bridge goes off:

    0x605B shutdown (6, 8 from OE)      0 bridge off at once [0], 1 slow-down ramp (0x6087)
    0x605C disable operation (5)        0 bridge off at once, 1 slow-down ramp [1]
    0x605A quick stop (11)              0 bridge off at once, 1 slow-down ramp, 2 quick-stop
                                        ramp [2] (then SWITCH ON DISABLED by itself, 12);
                                        5, 6 the same ramps, then stay in QUICK STOP ACTIVE
    0x605E fault reaction (13)          0 bridge off at once, 1 slow-down ramp, 2 quick-stop
                                        ramp [2] (at once anyway when the current measurement
                                        itself failed)
    0x6007 abort connection             0 nothing, 1 fault [1], 2 disable voltage, 3 quick stop
    disable voltage (7, 9, 10, 12)      bridge off at once (no option: the motor coasts)

A ramped 5, 6 or 8 stays in OPERATION ENABLED while the torque ramps (`stopping_to` says where
it goes), then takes the transition (`stop_done`). With the bridge off the motor's terminals
float: no current flows unless its back-EMF exceeds the supply (freewheeling diodes).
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


class Ramp(enum.Enum):
    """How a reaction takes the torque away."""

    NONE = 0  # bridge off at once
    SLOW_DOWN = 1  # the slow-down ramp: torque slope 0x6087
    QUICK_STOP = 2  # the quick-stop ramp (config quick_stop_time_s)


#: supported option codes -> (ramp, stays in QUICK STOP ACTIVE)
QUICK_STOP_CODES: Final = {
    0: (Ramp.NONE, False),
    1: (Ramp.SLOW_DOWN, False),
    2: (Ramp.QUICK_STOP, False),
    5: (Ramp.SLOW_DOWN, True),
    6: (Ramp.QUICK_STOP, True),
}
SHUTDOWN_CODES: Final = {0: Ramp.NONE, 1: Ramp.SLOW_DOWN}
DISABLE_OPERATION_CODES: Final = {0: Ramp.NONE, 1: Ramp.SLOW_DOWN}
FAULT_REACTION_CODES: Final = {0: Ramp.NONE, 1: Ramp.SLOW_DOWN, 2: Ramp.QUICK_STOP}
ABORT_NOTHING: Final = 0
ABORT_FAULT: Final = 1
ABORT_DISABLE_VOLTAGE: Final = 2
ABORT_QUICK_STOP: Final = 3
ABORT_CONNECTION_CODES: Final = (
    ABORT_NOTHING,
    ABORT_FAULT,
    ABORT_DISABLE_VOLTAGE,
    ABORT_QUICK_STOP,
)


class StopOptions:
    """The option codes in force (EDS defaults); the drive's SDO hooks change them."""

    def __init__(self) -> None:
        self.quick_stop = 2
        self.shutdown = 0
        self.disable_operation = 1
        self.fault_reaction = 2
        self.abort_connection = ABORT_FAULT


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
        self.options = StopOptions()
        #: where a ramped 5, 6 or 8 goes once the torque is zero (None: no such stop)
        self.stopping_to: State | None = None
        #: the ramp of the reaction under way (in OE for `stopping_to`, QSA, FRA)
        self.ramp = Ramp.NONE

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
            self.disable_voltage()  # 7, 9, 10, 12
            return
        if not command & CW_QUICK_STOP:
            if state is State.OPERATION_ENABLED:
                self.quick_stop()  # 11
            elif state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
                self._go(State.SWITCH_ON_DISABLED)  # 7, 10
            return
        if not command & CW_SWITCH_ON:  # shutdown: x110
            if state is State.OPERATION_ENABLED:
                self._stop_to(State.READY_TO_SWITCH_ON, SHUTDOWN_CODES[self.options.shutdown])
            elif state in (State.SWITCH_ON_DISABLED, State.SWITCHED_ON):
                self._go(State.READY_TO_SWITCH_ON)  # 2, 6
            return
        if not command & CW_ENABLE_OPERATION:  # switch on / disable operation: 0111
            if state is State.READY_TO_SWITCH_ON:
                self._go(State.SWITCHED_ON)  # 3
            elif state is State.OPERATION_ENABLED:
                ramp = DISABLE_OPERATION_CODES[self.options.disable_operation]
                self._stop_to(State.SWITCHED_ON, ramp)  # 5
            return
        # switch on + enable operation: 1111
        if state is State.READY_TO_SWITCH_ON:
            self._go(State.SWITCHED_ON)  # 3, then 4 at once
            self._go(State.OPERATION_ENABLED)
        elif state in (State.SWITCHED_ON, State.QUICK_STOP_ACTIVE):
            self._go(State.OPERATION_ENABLED)  # 4, 16
        elif state is State.OPERATION_ENABLED and self.stopping_to is not None:
            self._stop_cancelled()  # enabled again while ramping down: stay

    def disable_voltage(self) -> None:
        """Transitions 7, 9, 10, 12: the bridge off at once, the motor coasts."""
        if self.state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE, State.FAULT):
            return
        if self.state is not State.SWITCH_ON_DISABLED:
            self.stopping_to = None
            self._go(State.SWITCH_ON_DISABLED)

    def quick_stop(self) -> None:
        """Transition 11 (also without a controlword: the NMT master left OPERATIONAL, or the
        abort-connection option says so), by the quick stop option code 0x605A."""
        if self.state is not State.OPERATION_ENABLED:
            return
        self.stopping_to = None
        self.ramp = QUICK_STOP_CODES[self.options.quick_stop][0]
        self._go(State.QUICK_STOP_ACTIVE)
        if self.ramp is Ramp.NONE:
            self.quick_stop_done()

    def quick_stop_done(self) -> None:
        """The quick-stop ramp reached zero: 12 to SWITCH ON DISABLED, or stay (codes 5, 6)."""
        if self.state is State.QUICK_STOP_ACTIVE and not self.stays_in_quick_stop:
            self._go(State.SWITCH_ON_DISABLED)  # 12

    @property
    def stays_in_quick_stop(self) -> bool:
        return QUICK_STOP_CODES[self.options.quick_stop][1]

    def connection_lost(self) -> bool:
        """The abort connection option 0x6007 on a lost master heartbeat; True: signal a fault."""
        code = self.options.abort_connection
        if code == ABORT_DISABLE_VOLTAGE:
            self.disable_voltage()
        elif code == ABORT_QUICK_STOP:
            self.quick_stop()
        return code == ABORT_FAULT

    def fault(self) -> None:
        """A fault was detected: 13 (powered states) or straight to FAULT (not powered)."""
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        powered = self.powered
        self.stopping_to = None
        self.ramp = FAULT_REACTION_CODES[self.options.fault_reaction]
        self._go(State.FAULT_REACTION_ACTIVE)  # 13
        if not powered or self.ramp is Ramp.NONE:
            self.fault_reaction_done()  # nothing to ramp down, or no ramp asked: 14 at once

    def stop_done(self) -> None:
        """The ramp of a 5, 6 or 8 reached zero torque: take the transition."""
        target = self.stopping_to
        if target is not None and self.state is State.OPERATION_ENABLED:
            self.stopping_to = None
            self._go(target)

    def _stop_to(self, target: State, ramp: Ramp) -> None:
        """5, 6 or 8 out of OPERATION ENABLED: at once, or once the torque ramped to zero."""
        if ramp is Ramp.NONE:
            self.stopping_to = None
            self._go(target)
            return
        self.stopping_to = target
        self.ramp = ramp
        self._on_state(self.state, self.state)  # same state, new demand: the ramp starts

    def _stop_cancelled(self) -> None:
        self.stopping_to = None
        self._on_state(self.state, self.state)

    def fault_reaction_done(self) -> None:
        if self.state is State.FAULT_REACTION_ACTIVE:
            self._go(State.FAULT)  # 14

    def _go(self, state: State) -> None:
        previous, self.state = self.state, state
        self.transitions += 1
        self._on_state(previous, state)

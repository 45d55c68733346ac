"""The NMT slave state machine (CiA 301 section 7.3.2): what a master's NMT command does.

    INITIALISING --(boot-up message)--> PRE-OPERATIONAL <--> OPERATIONAL
                                               ^  \\            /
                                               |   `-> STOPPED <'

An NMT frame is two bytes: command specifier, node id (0 = every node). Reset node and reset
communication go through INITIALISING again and end with a fresh boot-up message; what a reset
does to the application is the device's business, so they are handed to callbacks.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import Final


class NmtState(enum.IntEnum):
    """The state byte a heartbeat carries."""

    INITIALISING = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class NmtCommand(enum.IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


NMT_FRAME_LENGTH: Final = 2
NMT_ALL_NODES: Final = 0

_NEXT_STATE: Final = {
    NmtCommand.START: NmtState.OPERATIONAL,
    NmtCommand.STOP: NmtState.STOPPED,
    NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL,
}


class NmtSlave:
    def __init__(
        self,
        node_id: int,
        *,
        on_state_change: Callable[[NmtState, NmtState], None],
        on_reset_node: Callable[[], None],
        on_reset_communication: Callable[[], None],
    ) -> None:
        self.node_id = node_id
        self.state = NmtState.INITIALISING
        self._on_state_change = on_state_change
        self._on_reset_node = on_reset_node
        self._on_reset_communication = on_reset_communication

    def boot_complete(self) -> None:
        """Initialisation done (boot-up message sent): enter PRE-OPERATIONAL by itself."""
        self._enter(NmtState.PRE_OPERATIONAL)

    def enter(self, state: NmtState) -> None:
        """A state the device chooses itself (self start 0x1F80, error behaviour 0x1029)."""
        self._enter(state)

    def on_command(self, data: bytes) -> bool:
        """Handle one NMT frame; False if it is malformed (the caller counts it as rejected)."""
        if len(data) != NMT_FRAME_LENGTH:
            return False
        specifier, target = data[0], data[1]
        if target not in (NMT_ALL_NODES, self.node_id):
            return True  # for another node: not ours, not an error
        try:
            command = NmtCommand(specifier)
        except ValueError:
            return False
        if command is NmtCommand.RESET_NODE:
            self._enter(NmtState.INITIALISING)
            self._on_reset_node()
        elif command is NmtCommand.RESET_COMMUNICATION:
            self._enter(NmtState.INITIALISING)
            self._on_reset_communication()
        else:
            self._enter(_NEXT_STATE[command])
        return True

    def _enter(self, state: NmtState) -> None:
        previous, self.state = self.state, state
        if previous is not state:
            self._on_state_change(previous, state)

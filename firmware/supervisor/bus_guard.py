"""The supervisor's watch for interference: a second producer on its own COB-IDs, and drives
that leave OPERATIONAL.

CANopen has no authentication: any node may send on any identifier. What the supervisor can
know is which identifiers it alone produces on this bus (NMT, SYNC, each drive's RPDO1 and SDO
request, its own heartbeat, the host status frames). A CAN controller does not receive its own
frames, so every frame the supervisor *receives* on one of them was sent by another node: a
second producer (a spoofer, or a misconfigured node). An NMT command is singled out, since it
changes the drives' state at once. From the drives' heartbeats it consumes the guard also sees
a drive leave OPERATIONAL (to STOPPED or PRE-OPERATIONAL) without the supervisor asking, however
that happened. A boot-up (0x00) is the master's "reset" event, not the guard's.

The guard only detects and says why; the application releases the grasp. Containing a spoofer
is the drives' job: their torque limit 0x6072, set at boot to the supervisor's cap, holds
whatever torque a spoofed RPDO asks for.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import Final

from canbench.firmware.canopen.cob_id import (
    HEARTBEAT_BASE,
    NMT,
    NODE_ID_MAX,
    RPDO1_BASE,
    SDO_RX_BASE,
    SYNC,
)
from canbench.firmware.runtime.hal.can import CanFrame

#: what the guard reports (the application maps them to its Reason codes)
ALARM_NONE: Final = 0
ALARM_FOREIGN_FRAME: Final = 1
ALARM_FOREIGN_NMT: Final = 2
ALARM_DRIVE_NOT_OPERATIONAL: Final = 3
HEARTBEAT_LENGTH: Final = 1
#: heartbeat states (NmtState's values, as C literals once compiled)
STATE_STOPPED: Final = 0x04
STATE_OPERATIONAL: Final = 0x05
STATE_PRE_OPERATIONAL: Final = 0x7F


def produced_ids(
    own_node: int, drive_nodes: tuple[int, ...], host_ids: tuple[int, ...]
) -> dict[int, int]:
    """Every 11-bit identifier the supervisor alone produces on the gripper's bus, with the drive
    it addresses (0: a broadcast, or the host's)."""
    ids = {NMT: 0, SYNC: 0, HEARTBEAT_BASE + own_node: 0}
    ids.update((cob, 0) for cob in host_ids)
    for node in drive_nodes:
        ids[RPDO1_BASE + node] = node
        ids[SDO_RX_BASE + node] = node
    return ids


class BusGuard:
    """Checks each received frame; `check` returns an ALARM_* code and sets `node`."""

    def __init__(self, own_ids: dict[int, int], drive_nodes: tuple[int, ...]) -> None:
        self.own_ids = own_ids
        self.heartbeat_ids = {HEARTBEAT_BASE + node: node for node in drive_nodes}
        self.states: dict[int, int] = {}
        self.foreign_frames = 0
        self.node = 0  # the node the last alarm concerns (0: none, or a broadcast)
        self.cob_id = 0  # the identifier that raised it

    def check(self, frame: CanFrame) -> int:
        """ALARM_NONE for a frame that is fine; a frame that raises an alarm is counted."""
        if frame.is_extended_id:
            return ALARM_NONE
        cob = frame.arbitration_id
        if cob in self.own_ids:
            return self._foreign(frame, cob)
        node = self.heartbeat_ids.get(cob)
        if node is None or frame.is_remote_frame or len(frame.data) != HEARTBEAT_LENGTH:
            return ALARM_NONE
        state = frame.data[0]
        before = self.states.get(node)
        self.states[node] = state
        left = state in (STATE_STOPPED, STATE_PRE_OPERATIONAL)
        if before == STATE_OPERATIONAL and left:
            self.node, self.cob_id = node, cob
            return ALARM_DRIVE_NOT_OPERATIONAL
        return ALARM_NONE

    def _foreign(self, frame: CanFrame, cob: int) -> int:
        self.foreign_frames += 1
        self.cob_id = cob
        data = frame.data
        if cob == NMT:
            # the addressed node (0: all; a byte beyond the node ids addresses none)
            addressed = data[1] if len(data) > 1 else 0
            self.node = addressed if addressed <= NODE_ID_MAX else 0
            return ALARM_FOREIGN_NMT
        self.node = self.own_ids[cob]
        return ALARM_FOREIGN_FRAME

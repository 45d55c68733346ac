"""The gripper bench's host: a tool on the wire that commands the supervisor and listens to it.

It waits for the supervisor to report IDLE, sends GripperCommand GRASP, and (with
`cycle_period_s` > 0) cycles grasp -> hold -> release -> grasp for soak runs. What it hears is
untrusted: a malformed status or torque frame is counted, never raised.
"""

from __future__ import annotations

from collections import deque

import can

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.supervisor.grasp import Phase
from canbench.firmware.supervisor.host_interface import (
    GRIPPER_COMMAND_ID,
    GRIPPER_STATUS_ID,
    GRIPPER_TORQUES_ID,
    Command,
    HostInterface,
)
from canbench.tools.host_send import queued

CHANNEL = "can0"
BITRATE_BPS = 1_000_000  # bus contract
HOST_FILTER_MASK = 0x7FC  # the host hears 0x6F0..0x6F3 only
MALFORMED_KEYS = (GRIPPER_STATUS_ID, GRIPPER_TORQUES_ID)
RECORD_PERIOD_S = 0.01  # bench recording of the plant's truth (plots, result)
#: traces keep the last minute only, so a long soak run holds a bounded amount of memory
TRACE_WINDOW_S = 60.0
TRACE_SAMPLES = round(TRACE_WINDOW_S / RECORD_PERIOD_S)


class HostNode:
    """The host tool on the wire: commands the supervisor, listens to its status."""

    def __init__(self, world, host: HostInterface, cycle_period_s: float, hold_s: float) -> None:
        self.world = world
        self.kernel = world.kernel
        self.host = host
        self.cycle_period_s = cycle_period_s
        self.hold_s = hold_s
        self.bus = CanbenchBus(
            CHANNEL, world=world, bitrate=BITRATE_BPS, node_name="host", rx_queue_size=1
        )
        self.bus.set_filters([{"can_id": GRIPPER_COMMAND_ID, "can_mask": HOST_FILTER_MASK}])
        self.bus.controller.add_rx_handler(self._on_frame)
        self.sequence = 0
        self.status: dict[str, int] | None = None
        self.status_s: float | None = None
        #: frames on the supervisor's ids that did not decode (wrong length, undefined values)
        self.malformed = {"GripperStatus": 0, "GripperTorques": 0}
        self.torques: dict[str, float] | None = None
        self.status_log: deque[tuple[float, dict[str, int]]] = deque(maxlen=TRACE_SAMPLES)
        self.torque_log: deque[tuple[float, float, float, float, float]] = deque(
            maxlen=TRACE_SAMPLES
        )
        self.first_firm_grasp_type: int | None = None
        self.grasp_sent_s: list[float] = []
        self.firm_s: list[float] = []
        self.failed_s: float | None = None  # when the phase last became FAILED or LOST
        self.released = 0
        self.tx_failures = 0
        self._pending = None

    def send(self, command: int, max_squeeze_mnm: int = 0) -> None:
        self.sequence = (self.sequence + 1) & 0xFF
        data = self.host.encode_command(command, self.sequence, max_squeeze_mnm)
        if self.send_raw(data) and command == Command.GRASP:
            self.grasp_sent_s.append(self.kernel.now_s)

    def send_raw(self, data: bytes) -> bool:
        """Queue a GripperCommand; a full TX queue is counted (python-can's CanError)."""
        if queued(self.bus, GRIPPER_COMMAND_ID, data):
            return True
        self.tx_failures += 1
        return False

    def _on_frame(self, msg: can.Message) -> None:
        """Frames from the wire are untrusted: a malformed one is counted, never raised."""
        if msg.is_extended_id or msg.arbitration_id not in MALFORMED_KEYS:
            return
        now = self.kernel.now_s
        if msg.arbitration_id == GRIPPER_TORQUES_ID:
            t = self.host.checked_torques(msg)
            if t is None:
                self.malformed["GripperTorques"] += 1
                return
            self.torques = t
            self.torque_log.append(
                (now, t["SqueezeTorque"], t["LeftTorque"], t["RightTorque"], t["OpeningWidth"])
            )
            return
        status = self.host.checked_status(msg)
        if status is None:
            self.malformed["GripperStatus"] += 1
            return
        previous = self.status
        self.status = status
        self.status_s = now
        if previous is None or previous != status:
            self.status_log.append((now, status))
        phase = Phase(status["Phase"])
        was = None if previous is None else Phase(previous["Phase"])
        if phase in (Phase.FAILED, Phase.LOST):
            if was is not phase:
                self.failed_s = now
        else:
            self.failed_s = None
        if phase is Phase.IDLE and was is not Phase.IDLE:
            if not self.grasp_sent_s or self.cycle_period_s > 0:
                self._later(0.0 if not self.grasp_sent_s else 0.2, Command.GRASP)
        elif phase is Phase.FIRM and was is not Phase.FIRM:
            self.firm_s.append(now)
            if self.first_firm_grasp_type is None:
                self.first_firm_grasp_type = status["GraspType"]
            if self.cycle_period_s > 0:
                self._later(self.cycle_period_s, Command.RELEASE)
        elif phase in (Phase.FAILED, Phase.LOST) and was is not phase and self.cycle_period_s > 0:
            self._later(0.5, Command.GRASP)

    def _later(self, delay_s: float, command: Command) -> None:
        if self._pending is not None:
            self._pending.cancel()
        self._pending = self.kernel.call_later(delay_s, lambda: self._fire(command))

    def _fire(self, command: Command) -> None:
        self._pending = None
        if command is Command.RELEASE:
            self.released += 1
        self.send(command)

    def close(self) -> None:
        self.bus.shutdown()


def grasp_type(host: HostNode) -> int:
    """The grasp type at the first firm grasp, else the latest one reported."""
    if host.first_firm_grasp_type is not None:
        return host.first_firm_grasp_type
    return host.status_log[-1][1]["GraspType"] if host.status_log else 0

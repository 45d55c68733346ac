"""The grasp supervisor application on the MCU runtime: CANopen master, grasp, host link.

Tasks (declared here, with their periods):

    sync     every SYNC period (200 Hz)       SYNC frame: the drives sample, answer with TPDOs
    control  same period, half a period later  read the FIFO (TPDOs, heartbeats, EMCY, SDO,
                                               host commands), safety, CANopen boot steps, one
                                               grasp step, RPDO1 to each drive (applied by the
                                               drives at the next SYNC)
    heartbeat  every 50 ms                     own heartbeat 0x710 (the drives consume it)
    status     every 50 ms (20 Hz)             GripperStatus and GripperTorques to the host

Safety: a drive whose heartbeat is lost (or that resets, or that sends an EMCY with an error)
makes the supervisor release the grasp at once: all torques to zero and every drive to
"disable voltage" (torque off, the backdrivable motors let go), phase FAULT with the reason and
the node on GripperStatus. RESET_FAULT from the host clears it once every drive is back. So do
the bus guard's alarms (`bus_guard.py`): a frame on an identifier only the supervisor produces
(FOREIGN_FRAME; an NMT command: FOREIGN_NMT) and a drive whose heartbeat says it left
OPERATIONAL (DRIVE_NOT_OPERATIONAL). At boot each drive's 0x6072 is set to the supervisor's cap
for that joint, so a spoofed target torque is clamped by the drive itself.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import Final

from canbench.firmware.canopen.cob_id import HEARTBEAT_BASE
from canbench.firmware.canopen.nmt_slave import NmtState
from canbench.firmware.runtime.hal.can import data_frame
from canbench.firmware.runtime.mcu import Mcu
from canbench.firmware.supervisor.bus_guard import (
    ALARM_DRIVE_NOT_OPERATIONAL,
    ALARM_FOREIGN_FRAME,
    ALARM_FOREIGN_NMT,
    BusGuard,
    produced_ids,
)
from canbench.firmware.supervisor.canopen_master import CanopenMaster, MasterEvent
from canbench.firmware.supervisor.config import SupervisorConfig, load_supervisor_config
from canbench.firmware.supervisor.grasp import GraspAlgorithm, Phase, Reason, Torques
from canbench.firmware.supervisor.host_interface import (
    GRIPPER_COMMAND_ID,
    GRIPPER_STATUS_ID,
    GRIPPER_TORQUES_ID,
    Command,
    CommandResult,
    HostCommand,
    HostInterface,
    Rejected,
)

EMCY_NO_ERROR: Final = 0x0000
_FAULT_REASONS: Final = {"lost": Reason.HEARTBEAT_LOST, "reset": Reason.HEARTBEAT_LOST}
_ALARM_REASONS: Final = {
    ALARM_FOREIGN_FRAME: Reason.FOREIGN_FRAME,
    ALARM_FOREIGN_NMT: Reason.FOREIGN_NMT,
    ALARM_DRIVE_NOT_OPERATIONAL: Reason.DRIVE_NOT_OPERATIONAL,
}


class SupervisorApp:
    """Built by the MCU at every boot (`supervisor_factory(config)`)."""

    def __init__(self, mcu: Mcu, config: SupervisorConfig) -> None:
        self.mcu = mcu
        self.config = c = config
        b, d = c.bus, c.drives
        self.nodes = {d.squeeze_node: "squeeze", d.left_node: "left", d.right_node: "right"}
        limits = {
            d.squeeze_node: c.grasp.max_squeeze_nm,
            d.left_node: c.grasp.max_roller_nm,
            d.right_node: c.grasp.max_roller_nm,
        }
        self.master = CanopenMaster(b, self.nodes, self._send, limits)
        drive_nodes = tuple(self.nodes)
        host_ids = (GRIPPER_STATUS_ID, GRIPPER_TORQUES_ID)
        self.guard = BusGuard(produced_ids(b.node_id, drive_nodes, host_ids), drive_nodes)
        self.grasp = GraspAlgorithm(
            c.grasp, c.motion, c.mechanics, c.decision_every_cycles, b.sync_period_s
        )
        self.host = HostInterface()
        self.rejected_frames = 0
        #: exceptions the receive path caught: a firmware bug, never a rule (stays 0 in fuzzing)
        self.internal_errors = 0
        self.tx_failures = 0
        self.fault_node = 0
        self.command_sequence = 0
        self.command_result = CommandResult.NONE
        self.max_squeeze_nm = c.grasp.max_squeeze_nm
        self.commands: list[HostCommand | Rejected] = []
        self._last_phase = self.grasp.phase
        self._used_s: dict[int, float] = {}
        self.master.enable_all()
        period = b.sync_period_s
        mcu.every(period, self.master.sync, name="sync", cost_s=2e-5)
        mcu.every(
            period,
            self._control,
            name="control",
            offset_s=0.5 * period,
            cost_s=b.cycle_cost_s,
            budget_s=b.cycle_budget_s,
        )
        mcu.every(b.heartbeat_period_s, self._heartbeat, name="heartbeat", cost_s=1e-5)
        mcu.every(
            b.status_period_s, self._status, name="status", offset_s=0.25 * period, cost_s=5e-5
        )

    # -- I/O ----------------------------------------------------------------------------------
    def _send(self, msg) -> bool:
        if self.mcu.can.send(msg):
            return True
        self.tx_failures += 1
        return False

    def _heartbeat(self) -> None:
        self._send(
            data_frame(HEARTBEAT_BASE + self.config.bus.node_id, bytes([NmtState.OPERATIONAL]))
        )

    def _receive(self, now_s: float) -> None:
        for msg in self.mcu.can.drain():
            alarm = self.guard.check(msg)
            if alarm:
                self._on_alarm(alarm, now_s)
                if alarm != ALARM_DRIVE_NOT_OPERATIONAL:
                    self.rejected_frames += 1  # another node's frame on one of ours
                    continue
            try:
                if msg.arbitration_id == GRIPPER_COMMAND_ID and not msg.is_extended_id:
                    self._on_command(self.host.decode_command(msg), now_s)
                elif not self.master.on_frame(msg, now_s):
                    self.rejected_frames += 1  # not a frame this node listens to
            except Exception:  # noqa: BLE001 - a node never lets a frame crash it
                self.internal_errors += 1
                self.rejected_frames += 1

    # -- the control cycle --------------------------------------------------------------------
    def _control(self) -> None:
        now_s = self.mcu.now_s
        self._receive(now_s)
        for event in self.master.poll(now_s):
            self._on_event(event, now_s)
        g = self.grasp
        if g.phase is Phase.BOOT:
            if self.master.all_enabled:
                g.ready(now_s)
            elif now_s > self.config.bus.boot_timeout_s:
                failed = [d for d in self.master.drives.values() if d.sdo_error]
                reason = Reason.DRIVE_CONFIG_FAILED if failed else Reason.DRIVE_NOT_ENABLED
                waiting = [n for n, d in self.master.drives.items() if not d.enabled]
                self.fault_node = waiting[0] if waiting else 0
                g.fault(now_s, reason)
                self.master.disable_all()
        torques = g.step(now_s, *self._fresh_positions())
        self.master.send_targets(self._torque_map(torques))
        if g.phase is not self._last_phase:
            self._last_phase = g.phase
            self._status()

    def _fresh_positions(self) -> tuple[float | None, int | None, int | None]:
        """Each joint's position if a new TPDO1 came since the last cycle, else None."""
        d = self.config.drives
        values: list[int | None] = []
        for node in (d.squeeze_node, d.left_node, d.right_node):
            drive = self.master.drives[node]
            stamp = drive.tpdo1_s
            if stamp is None or stamp == self._used_s.get(node) or drive.lost:
                values.append(None)
                continue
            self._used_s[node] = stamp
            values.append(drive.position)
        squeeze, left, right = values
        # squeeze drive position: motor angle in 1e-4 rad, 0 fully open (drive EDS, 0x6064)
        return (None if squeeze is None else squeeze * 1e-4), left, right

    def _torque_map(self, t: Torques) -> dict[int, float]:
        d = self.config.drives
        squeeze = min(t.squeeze_nm, self.max_squeeze_nm)
        return {d.squeeze_node: squeeze, d.left_node: t.left_nm, d.right_node: t.right_nm}

    # -- safety -------------------------------------------------------------------------------
    def _on_event(self, event: MasterEvent, now_s: float) -> None:
        reason = _FAULT_REASONS.get(event.kind)
        if event.kind == "emcy" and event.detail != EMCY_NO_ERROR:
            reason = Reason.DRIVE_EMCY
        elif event.kind == "config_failed":
            reason = Reason.DRIVE_CONFIG_FAILED
        if reason is None or self.grasp.phase is Phase.FAULT:
            return
        self.fault_node = event.node_id
        self.grasp.fault(now_s, reason)
        self.master.disable_all()

    def _on_alarm(self, alarm: int, now_s: float) -> None:
        """Interference the bus guard saw: release and say why, as for a lost drive."""
        if self.grasp.phase is Phase.FAULT:
            return
        self.fault_node = self.guard.node
        self.grasp.fault(now_s, _ALARM_REASONS[alarm])
        self.master.disable_all()

    # -- host commands ------------------------------------------------------------------------
    def _on_command(self, decoded: HostCommand | Rejected, now_s: float) -> None:
        self.commands.append(decoded)
        if isinstance(decoded, Rejected):
            self._answer(decoded.sequence, decoded.result)
            return
        g, ok = self.grasp, False
        match decoded.command:
            case Command.GRASP:
                # the drive holds the configured cap (0x6072): a host limit can only lower it
                cap = self.config.grasp.max_squeeze_nm
                self.max_squeeze_nm = min(decoded.max_squeeze_nm or cap, cap)
                ok = g.start_grasp(now_s)
            case Command.RELEASE:
                ok = g.release(now_s)
            case Command.ABORT:
                g.abort(now_s)
                ok = True
            case Command.RESET_FAULT:
                ok = self.master.all_connected and g.clear_fault(now_s)
                if ok:
                    self.fault_node = 0
                    self.master.enable_all()
        result = CommandResult.ACCEPTED if ok else CommandResult.REJECTED_STATE
        self._answer(decoded.sequence, result)

    def _answer(self, sequence: int, result: CommandResult) -> None:
        self.command_sequence = sequence
        self.command_result = result
        self._status()

    def _status(self) -> None:
        g = self.grasp
        self._send(
            self.host.encode_status(
                phase=int(g.phase),
                grasp_type=int(g.classified_as),
                reason=int(g.reason),
                fault_node=self.fault_node,
                sequence=self.command_sequence,
                result=int(self.command_result),
                iterations=g.iterations,
            )
        )
        t = g.command  # what the drives are sent: figure 3's torques, free rollers trimmed
        self._send(self.host.encode_torques(t.squeeze_nm, t.left_nm, t.right_nm, g.width_m))

    def shutdown(self) -> None:
        """RAM is lost on reset; nothing to release in the simulation."""


def supervisor_factory(config: SupervisorConfig | None = None):
    """An `app_factory` for `Mcu`: a fresh SupervisorApp at every boot."""
    config = config or load_supervisor_config()

    def build(mcu: Mcu) -> SupervisorApp:
        return SupervisorApp(mcu, config)

    return build

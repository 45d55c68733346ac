"""The scrollic gripper bench: plant, three CANopen DD drives, the grasp supervisor, a host.

    canbench run gripper --set object=sphere --set pose=outside

Assembly on one World (one kernel, one wire "can0" at 1 Mbit/s):
- the pymunk gripper plant (plant/gripper), stepped on the kernel at `plant_rate_hz` with
  PRIORITY_PLANT, so that at one instant the firmware's tasks run before the plant moves (its
  motor currents advance at every step, its mechanism at `solver.solver_period_s`,
  plant/config/gripper.toml);
- three drive MCUs (`firmware/drive` builder) whose HAL pins are the plant's pot, encoders,
  current sensors and motor terminals;
- the supervisor MCU (`firmware/supervisor`), the CANopen master;
- a host node that waits for the supervisor to report IDLE, sends GripperCommand GRASP, and
  (with `cycle_period_s` > 0) cycles grasp -> hold -> release -> grasp for soak runs.

Everything the bench measures about the object comes from the plant's ground truth; the
firmware never sees it. Named poses: "inside" puts the object mostly inside the workspace
(squeezing grasp), "outside" mostly above the upper rollers where only their tips reach it
(acquisitive grasp); x_mm / y_mm / angle_deg override a pose.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import can

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.drive.node import DrivePins, build_drive
from canbench.firmware.runtime.mcu import Mcu
from canbench.firmware.supervisor.app import supervisor_factory
from canbench.firmware.supervisor.config import load_supervisor_config
from canbench.firmware.supervisor.grasp import OUTSIDE_THE_TABLE, Phase, Reason
from canbench.firmware.supervisor.host_interface import (
    GRIPPER_COMMAND_ID,
    GRIPPER_STATUS_ID,
    GRIPPER_TORQUES_ID,
    Command,
    HostInterface,
)
from canbench.plant.can.wire import CanWire
from canbench.plant.gripper import GripperPlant, ObjectSpec, load_gripper_config
from canbench.plant.gripper.config import GripperConfig
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.tools.benches.grasp_judge import GraspJudge
from canbench.tools.scenario import Parameter, Scenario

CHANNEL = "can0"
BITRATE_BPS = 1_000_000  # bus contract
HOST_FILTER_MASK = 0x7FC  # the host hears 0x6F0..0x6F3 only
MALFORMED_KEYS = (GRIPPER_STATUS_ID, GRIPPER_TORQUES_ID)
#: a status older than this many of its periods is stale: one may be lost or late (assumed)
STATUS_STALE_PERIODS = 2.0
GRASP_TYPE_NAMES = {0: None, 1: "squeezing", 2: "acquisitive", 3: "undetermined"}
RECORD_PERIOD_S = 0.01  # bench recording of the plant's truth (plots, result)
#: traces keep the last minute only, so a long soak run holds a bounded amount of memory
TRACE_WINDOW_S = 60.0
TRACE_SAMPLES = round(TRACE_WINDOW_S / RECORD_PERIOD_S)
DROP_DISTANCE_M = 0.010  # an object that moves this far while "firm" was dropped
#: a run that failed (FAILED, LOST) ends once the hand had this long to open again
FAILED_SETTLE_S = 0.3


@dataclass(frozen=True)
class ObjectChoice:
    shape: str
    size_m: float
    angle_rad: float
    inside_m: tuple[float, float]  # (x, y) of the centre: mostly inside the workspace
    outside_m: tuple[float, float]  # mostly outside: the object's lowest point is above the
    # upper rollers' centres (55 mm), so only their tips reach it


#: The objects of the paper's experiments (2-D cross-sections, plant/gripper/objects.py).
#: Rollers: lower centres at y = 25 mm, upper at 55 mm, 20 mm diameter (tops at 65 mm).
OBJECTS = {
    "sphere": ObjectChoice("sphere", 0.050, 0.0, (0.008, 0.048), (0.004, 0.072)),
    "poly12": ObjectChoice("polyhedron12", 0.050, 0.0, (0.008, 0.048), (0.004, 0.072)),
    "poly16": ObjectChoice("polyhedron16", 0.050, 0.0, (0.008, 0.048), (0.004, 0.072)),
    "cube": ObjectChoice("cube", 0.040, 0.0, (0.008, 0.048), (0.004, 0.078)),
    "cone": ObjectChoice("cone", 0.050, 0.0, (0.008, 0.048), (0.004, 0.075)),
    # a thin bar (60 x 8 mm) standing across the jaw: grasped across its thickness
    "bar": ObjectChoice("bar", 0.060, math.pi / 2, (0.008, 0.050), (0.004, 0.085)),
}
POSES = ("inside", "outside")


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
        msg = can.Message(arbitration_id=GRIPPER_COMMAND_ID, data=data, is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.tx_failures += 1
            return False
        return True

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


class GripperScenario(Scenario):
    name = "gripper"
    description = "scrollic gripper: three CANopen DD drives, the active-sensing grasp supervisor"
    parameters = (
        Parameter("object", "sphere", "object to grasp", choices=tuple(OBJECTS)),
        Parameter("pose", "inside", "named start pose", choices=POSES),
        Parameter(
            "x_mm", None, "start x of the object centre (overrides the pose; unset: the pose's)",
            minimum=-20.0, maximum=20.0, kind=float,
        ),
        Parameter(
            "y_mm", None, "start y of the object centre, palm at 0 (unset: the pose's)",
            minimum=30.0, maximum=110.0, kind=float,
        ),
        Parameter(
            "angle_deg", None, "start angle of the object (unset: the object's own)",
            minimum=-180.0, maximum=180.0, kind=float,
        ),
        Parameter("mass_kg", 0.03, "object mass", minimum=0.01, maximum=1.0),
        Parameter(
            "friction", 0.8, "object friction against the rollers (0: nothing draws it in)",
            minimum=0.1, maximum=2.0,
        ),
        Parameter("noise", True, "sensor noise (pot, current sensors)"),
        Parameter("plant_rate_hz", 2000.0, "plant stepping rate", minimum=1000.0, maximum=4000.0),
        Parameter("sync_hz", 200.0, "CANopen SYNC rate", minimum=50.0, maximum=500.0),
        Parameter(
            "cycle_period_s", 0.0, "> 0: hold this long, release, grasp again (soak)",
            minimum=0.0, maximum=60.0,
        ),
        Parameter(
            "hold_s", 0.3, "time held firm before the run counts as finished",
            minimum=0.0, maximum=60.0,
        ),
    )  # fmt: skip
    default_duration_s = 5.0

    def __init__(self, world, params) -> None:
        super().__init__(world, params)
        p = self.params
        self.kernel = kernel = world.kernel
        self.wire = world.wire(CHANNEL, BITRATE_BPS)
        self.spec = self._object_spec()
        config = load_gripper_config()
        if not p["noise"]:
            config = _noise_free(config)
        self.plant = GripperPlant(config, self.spec, kernel.rng)
        plant = self.plant
        self.drives: dict[str, Mcu] = {
            "squeeze": build_drive(
                world,
                "squeeze",
                DrivePins(
                    motor_volts=plant.set_squeeze_v,
                    bridge_enable=plant.set_squeeze_bridge,
                    current_sense_v=plant.squeeze_current.output_voltage_v,
                    pot_v=plant.pot.wiper_voltage_v,
                ),
            ),
            "left": build_drive(
                world,
                "left",
                DrivePins(
                    motor_volts=plant.set_left_v,
                    bridge_enable=plant.set_left_bridge,
                    current_sense_v=plant.left_current.output_voltage_v,
                    encoder_edges=plant.left_encoder.edge_index,
                ),
            ),
            "right": build_drive(
                world,
                "right",
                DrivePins(
                    motor_volts=plant.set_right_v,
                    bridge_enable=plant.set_right_bridge,
                    current_sense_v=plant.right_current.output_voltage_v,
                    encoder_edges=plant.right_encoder.edge_index,
                ),
            ),
        }
        sync_period_s = 1.0 / p["sync_hz"]
        self.supervisor_config = load_supervisor_config().with_changes(
            bus={"sync_period_s": sync_period_s}
        )
        self.supervisor = Mcu(world, "supervisor", supervisor_factory(self.supervisor_config))
        self.host = HostNode(world, HostInterface(), p["cycle_period_s"], p["hold_s"])
        self._plant_dt_s = 1.0 / p["plant_rate_hz"]
        self.plant_task = kernel.every(
            self._plant_dt_s,
            partial(plant.step, self._plant_dt_s),
            name="gripper-plant",
            priority=PRIORITY_PLANT,
        )
        self.record_task = kernel.every(
            RECORD_PERIOD_S, self._record, name="gripper-record", priority=PRIORITY_PLANT
        )
        self.judge = GraspJudge(self.plant)
        self.judge_task = kernel.every(
            sync_period_s, self._judge, name="gripper-judge", priority=PRIORITY_PLANT
        )
        self.samples: deque[tuple[float, ...]] = deque(maxlen=TRACE_SAMPLES)
        self.start_pose = self.plant.mechanics.object_pose()
        g = self.plant.config.geometry
        self.centre_m = (0.0, 0.5 * (g.lower_roller_height_m + g.upper_roller_height_m))
        self.peak_squeeze_nm = 0.0
        self.dropped = False
        self._firm_pose: tuple[float, float] | None = None
        self._closed_result: dict[str, Any] | None = None

    # -- assembly helpers ---------------------------------------------------------------------
    def _object_spec(self) -> ObjectSpec:
        p = self.params
        choice = OBJECTS[p["object"]]
        x, y = choice.inside_m if p["pose"] == "inside" else choice.outside_m
        if p["x_mm"] is not None:
            x = p["x_mm"] * 1e-3
        if p["y_mm"] is not None:
            y = p["y_mm"] * 1e-3
        angle = choice.angle_rad if p["angle_deg"] is None else math.radians(p["angle_deg"])
        return ObjectSpec(
            choice.shape,
            size_m=choice.size_m,
            mass_kg=p["mass_kg"],
            friction=p["friction"],
            x_m=x,
            y_m=y,
            angle_rad=angle,
        )

    @property
    def primary_wire(self) -> CanWire:
        return self.wire

    def fault_targets(self) -> dict[str, dict[str, Any]]:
        plant = self.plant
        return {
            "wires": {self.wire.name: self.wire},
            "nodes": {
                "supervisor": self.supervisor,
                **{mcu.name: mcu for mcu in self.drives.values()},
                "host": self.host.bus,
            },
            "sensors": {
                "pot": plant.pot,
                "left_encoder": plant.left_encoder,
                "right_encoder": plant.right_encoder,
                "squeeze_current": plant.squeeze_current,
                "left_current": plant.left_current,
                "right_current": plant.right_current,
            },
        }

    # -- recording ----------------------------------------------------------------------------
    def _record(self) -> None:
        m = self.plant.mechanics
        s, left, right = m.squeeze_motor, m.left_motor, m.right_motor
        x, y, _ = m.object_pose()
        squeeze_nm = s.params.torque_constant_nm_a * s.state.current_a
        self.peak_squeeze_nm = max(self.peak_squeeze_nm, squeeze_nm)
        status = self.host.status
        phase = -1 if status is None else status["Phase"]
        self.samples.append(
            (
                self.kernel.now_s,
                m.opening_width_m(),
                left.state.angle_rad,
                right.state.angle_rad,
                squeeze_nm,
                left.params.torque_constant_nm_a * left.state.current_a,
                right.params.torque_constant_nm_a * right.state.current_a,
                x,
                y,
                phase,
            )
        )
        self._watch_drop(phase, x, y)

    def _judge(self) -> None:
        status = self.host.status
        self.judge.judge(self.kernel.now_s, status is not None and status["Phase"] == Phase.FIRM)

    def _watch_drop(self, phase: int, x: float, y: float) -> None:
        if phase != Phase.FIRM:
            self._firm_pose = None
            return
        if self._firm_pose is None:
            self._firm_pose = (x, y)
        elif math.dist(self._firm_pose, (x, y)) > DROP_DISTANCE_M:
            self.dropped = True

    # -- the runner's view --------------------------------------------------------------------
    def finished(self) -> bool:
        """Held for hold_s after the first FIRM, or failed (FAILED, LOST) and reopened."""
        host = self.host
        if self.params["cycle_period_s"] > 0:
            return False
        now = self.kernel.now_s
        if host.failed_s is not None and now - host.failed_s >= FAILED_SETTLE_S:
            return True
        return bool(host.firm_s) and now - host.firm_s[0] >= self.params["hold_s"]

    def result(self) -> dict[str, Any]:
        if self._closed_result is not None:
            return self._closed_result
        status = self.host.status or {}
        age_s = None if self.host.status_s is None else self.kernel.now_s - self.host.status_s
        stale_after_s = STATUS_STALE_PERIODS * self.supervisor_config.bus.status_period_s
        stale = age_s is not None and age_s > stale_after_s
        pose = self.plant.mechanics.object_pose()
        contacts = self.plant.mechanics.contact_flags()
        touching = contacts.left_upper or contacts.left_lower
        touching = touching and (contacts.right_upper or contacts.right_lower)
        firm_phase = status.get("Phase") == Phase.FIRM
        if firm_phase and not touching:
            self.dropped = True
        truth = self.judge.result(self.kernel.now_s, firm_phase)
        first_firm = self.host.firm_s[0] if self.host.firm_s else None
        first_grasp = self.host.grasp_sent_s[0] if self.host.grasp_sent_s else None
        supervisor = self.supervisor.app
        return {
            "object": self.params["object"],
            "pose": self.params["pose"],
            "grasped": firm_phase
            and not truth["false_firm"]
            and truth["grasp_truth"] == "held"
            and not self.dropped,
            "grasp_truth": truth["grasp_truth"],
            "firmware_agrees": firm_phase == (truth["grasp_truth"] == "held")
            and not truth["false_firm"],
            "false_firm": truth["false_firm"],
            "plant_touched": truth["touched"],
            "truth_now": truth["truth_now"],
            "truth_while_firm": truth["truth_while_firm"],
            "grasp_type": GRASP_TYPE_NAMES.get(_grasp_type(self.host)),
            "time_to_firm_grasp_s": (
                None
                if first_firm is None or first_grasp is None
                else round(first_firm - first_grasp, 4)
            ),
            "start_offset_mm": round(self._offset_m(self.start_pose) * 1e3, 2),
            "object_offset_mm": round(self._offset_m(pose) * 1e3, 2),
            "object_pose_mm": [round(pose[0] * 1e3, 2), round(pose[1] * 1e3, 2)],
            "opening_width_mm": round(self.plant.mechanics.opening_width_m() * 1e3, 2),
            "peak_squeeze_torque_nm": round(self.peak_squeeze_nm, 4),
            "dropped": self.dropped,
            "phase": "STALE" if stale else _name(Phase, status.get("Phase")),
            "last_phase": _name(Phase, status.get("Phase")),
            "status_age_s": None if age_s is None else round(age_s, 4),
            "malformed_host_frames": dict(self.host.malformed),
            "reason": _name(Reason, status.get("Reason")),
            "fault_node": status.get("FaultNode", 0),
            "iterations": status.get("Iterations", 0),
            "firm_proofs_failed": supervisor.grasp.proofs_failed if supervisor else None,
            "logic_outside_table": OUTSIDE_THE_TABLE,
            "firm_grasps": len(self.host.firm_s),
            "releases": self.host.released,
            "contacts": _contacts(contacts),
            "cells": dict(sorted(supervisor.grasp.cell_counts.items())) if supervisor else {},
            "rejected_frames": {
                "supervisor": supervisor.rejected_frames if supervisor else None,
                **{
                    mcu.name: (mcu.app.rejected_frames if mcu.app is not None else None)
                    for mcu in self.drives.values()
                },
            },
        }

    def _offset_m(self, pose) -> float:
        return math.dist(self.centre_m, pose[:2])

    def plot(self, path: Path) -> None:
        """Width, roller angles and torques over time on the phases, and the object's path."""
        _plot_run(self, Path(path))

    def close(self) -> None:
        """Power the nodes down (their buses leave the wire); the result stays readable."""
        if self._closed_result is not None:
            return
        self._closed_result = self.result()
        self.plant_task.stop()
        self.record_task.stop()
        self.judge_task.stop()
        for mcu in (self.supervisor, *self.drives.values()):
            mcu.hold_in_reset()
        self.host.close()


def _noise_free(config: GripperConfig) -> GripperConfig:
    return replace(
        config,
        potentiometer=replace(config.potentiometer, noise_sigma_v=0.0),
        squeeze_current_sensor=replace(config.squeeze_current_sensor, noise_sigma_v=0.0),
        roller_current_sensor=replace(config.roller_current_sensor, noise_sigma_v=0.0),
    )


def _grasp_type(host: HostNode) -> int:
    """The grasp type at the first firm grasp, else the latest one reported."""
    if host.first_firm_grasp_type is not None:
        return host.first_firm_grasp_type
    return host.status_log[-1][1]["GraspType"] if host.status_log else 0


def _name(kind, value) -> str | None:
    if value is None:
        return None
    try:
        return kind(value).name
    except ValueError:
        return str(value)


def _contacts(flags) -> list[str]:
    return [
        name
        for name in ("left_upper", "left_lower", "right_upper", "right_lower", "palm")
        if getattr(flags, name)
    ]


PHASE_COLOURS = {
    Phase.BOOT: "0.85",
    Phase.IDLE: "0.93",
    Phase.APPROACH: "#cfe2f3",
    Phase.SQUEEZING: "#fce5cd",
    Phase.ACQUISITIVE: "#f4cccc",
    Phase.FIRM: "#d9ead3",
    Phase.RELEASING: "#fff2cc",
    Phase.FAILED: "#e06666",
    Phase.FAULT: "#cc0000",
    Phase.LOST: "#b4a7d6",
}


def _phase_bands(ax, t, phases) -> set[Phase]:
    """Shade each phase's time span; returns the phases seen."""
    seen: set[Phase] = set()
    start = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or phases[k] != phases[start]:
            if phases[start] >= 0:
                phase = Phase(int(phases[start]))
                seen.add(phase)
                end = t[k] if k < len(t) else t[-1]
                ax.axvspan(t[start], end, color=PHASE_COLOURS[phase], lw=0, zorder=0)
            start = k
    return seen


def _plot_run(scenario: GripperScenario, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Circle, Patch

    if not scenario.samples:
        raise ValueError("gripper bench: nothing recorded to plot (run it first)")
    data = np.array(scenario.samples)
    t, phases = data[:, 0], data[:, 9].astype(int)
    fig = plt.figure(figsize=(13, 8.5))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
    ax_w = fig.add_subplot(grid[0, 0])
    ax_r = fig.add_subplot(grid[1, 0], sharex=ax_w)
    ax_t = fig.add_subplot(grid[2, 0], sharex=ax_w)
    ax_p = fig.add_subplot(grid[:, 1])

    seen = set()
    for ax in (ax_w, ax_r, ax_t):
        seen |= _phase_bands(ax, t, phases)
        ax.grid(alpha=0.3)
    ax_w.plot(t, data[:, 1] * 1e3, "k", lw=1.5, label="opening width (truth)")
    if scenario.host.torque_log:
        log = np.array(scenario.host.torque_log)
        known = log[:, 4] > 0  # 0: no pot reading yet
        ax_w.plot(log[known, 0], log[known, 4], "C0.", ms=3, label="width the supervisor reports")
    ax_w.set_ylabel("width [mm]")
    ax_w.legend(loc="upper right", fontsize=8)
    ax_w.set_title("opening width (phases shaded)", fontsize=10)

    ax_r.plot(t, data[:, 2], "C2", label="left roller")
    ax_r.plot(t, data[:, 3], "C4--", label="right roller")
    ax_r.set_ylabel("roller motor angle [rad]\n(+ inward)")
    ax_r.legend(loc="upper left", fontsize=8)

    ax_t.plot(t, data[:, 4] * 1e3, "C3", lw=1, alpha=0.6, label="squeeze (Kt i, truth)")
    ax_t.plot(t, data[:, 5] * 1e3, "C2", lw=1, alpha=0.6, label="left (Kt i)")
    ax_t.plot(t, data[:, 6] * 1e3, "C4", lw=1, alpha=0.6, label="right (Kt i)")
    if scenario.host.torque_log:
        log = np.array(scenario.host.torque_log)
        ax_t.step(log[:, 0], log[:, 1], "C3", where="post", lw=2, label="squeeze commanded")
        ax_t.step(log[:, 0], log[:, 2], "C2", where="post", lw=2, label="left commanded")
        ax_t.step(log[:, 0], log[:, 3], "C4--", where="post", lw=2, label="right commanded")
    ax_t.set_ylabel("torque [mN m]")
    ax_t.set_xlabel("time [s]")
    ax_t.set_ylim(bottom=min(-100.0, float(np.min(data[:, 4:7])) * 1e3 - 10))
    ax_t.legend(loc="upper left", fontsize=7, ncol=2)

    # -- the object's path in the gripper plane
    plant = scenario.plant
    g = plant.config.geometry
    m = plant.mechanics
    ax_p.axhline(0.0, color="k", lw=3)
    for pair in (m.left_rollers, m.right_rollers):
        for body in (pair.lower, pair.upper):
            x, y = body.position
            ax_p.add_patch(Circle((x * 1e3, y * 1e3), g.roller_radius_m * 1e3, fc="0.75", ec="k"))
    spec = scenario.spec
    _outline(ax_p, spec, data[0, 7], data[0, 8], spec.angle_rad, dict(fill=False, ls=":", ec="C0"))
    end_angle = m.object_pose()[2]
    _outline(ax_p, spec, data[-1, 7], data[-1, 8], end_angle, dict(fill=False, ec="C3", lw=2))
    ax_p.plot(data[:, 7] * 1e3, data[:, 8] * 1e3, "C3", lw=1.5, label="object centre path")
    ax_p.plot(data[0, 7] * 1e3, data[0, 8] * 1e3, "C0o", ms=5, label="start")
    ax_p.plot(data[-1, 7] * 1e3, data[-1, 8] * 1e3, "C3s", ms=5, label="end")
    cx, cy = scenario.centre_m
    ax_p.plot(cx * 1e3, cy * 1e3, "k+", ms=12, mew=2, label="gripper centre")
    ax_p.set_aspect("equal")
    ax_p.set_xlim(-75, 75)
    ax_p.set_ylim(-5, 125)
    ax_p.set_xlabel("x [mm]")
    ax_p.set_ylabel("y [mm] (palm at 0)")
    ax_p.legend(loc="upper right", fontsize=8)
    ax_p.set_title("object: start (dotted), end (red), rollers at the end", fontsize=10)

    handles = [Patch(color=PHASE_COLOURS[p], label=p.name.lower()) for p in Phase if p in seen]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, title="phase")
    r = scenario.result()
    fig.suptitle(
        f"scrollic gripper: {scenario.params['object']} from {scenario.params['pose']}; "
        f"{r['grasp_type']} grasp, firm after {r['time_to_firm_grasp_s']} s, "
        f"offset {r['start_offset_mm']:.1f} -> {r['object_offset_mm']:.1f} mm"
        + (", DROPPED" if r["dropped"] else "")
        + f"; ends {r['phase']}/{r['reason']}, plant: {r['grasp_truth']}"
        + (", FALSE FIRM" if r["false_firm"] else ""),
        fontsize=12,
    )
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _outline(ax, spec: ObjectSpec, x_m: float, y_m: float, angle_rad: float, style: dict) -> None:
    from matplotlib.patches import Circle, Polygon

    if spec.shape == "sphere":
        ax.add_patch(Circle((x_m * 1e3, y_m * 1e3), spec.radius_m * 1e3, **style))
        return
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    points = [
        ((x_m + c * px - s * py) * 1e3, (y_m + s * px + c * py) * 1e3)
        for px, py in spec.polygon_m()
    ]
    ax.add_patch(Polygon(points, closed=True, **style))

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

from canbench.firmware.drive.node import DrivePins, build_drive
from canbench.firmware.runtime.mcu import Mcu
from canbench.firmware.supervisor.app import supervisor_factory
from canbench.firmware.supervisor.config import load_supervisor_config
from canbench.firmware.supervisor.grasp import OUTSIDE_THE_TABLE, Phase, Reason
from canbench.firmware.supervisor.host_interface import (
    HostInterface,
)
from canbench.plant.can.wire import CanWire
from canbench.plant.gripper import GripperPlant, ObjectSpec, load_gripper_config
from canbench.plant.gripper.config import GripperConfig
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.tools.benches.grasp_judge import GraspJudge
from canbench.tools.benches.gripper_host import (
    BITRATE_BPS,
    CHANNEL,
    RECORD_PERIOD_S,
    TRACE_SAMPLES,
    HostNode,
    grasp_type,
)
from canbench.tools.scenario import Parameter, Scenario

#: a status older than this many of its periods is stale: one may be lost or late (assumed)
STATUS_STALE_PERIODS = 2.0
GRASP_TYPE_NAMES = {0: None, 1: "squeezing", 2: "acquisitive", 3: "undetermined"}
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
            "grasp_type": GRASP_TYPE_NAMES.get(grasp_type(self.host)),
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
        from canbench.tools.benches.gripper_plot import plot_run

        plot_run(self, Path(path))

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

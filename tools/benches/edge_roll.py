"""The edge-rolling bench (seed 000, s.VI-B, figs. 10-12): CKBot mobile manipulator on one wire.

Nodes on the 250 kbit/s wire "ckbot":
- module1, module2: wheel modules in motor mode, M1 left, M2 right (mounted mirrored: the
  right module turns backwards to drive forward);
- module3: the servo module steering the effector arm (position commands);
- mocap: the motion-capture system, publishing the measured h at `mocap_rate_hz` with the
  plant's measurement noise and `mocap_latency_s` of processing delay;
- edge_controller: firmware on the MCU runtime, u = Ki * integral(h - h0) dt to M3;
- driver: a host on the wire using the CKBot `Cluster` from inside the simulation; it drives
  the 2.4 m x 1.55 m square open loop, leg by leg, by time at `speed_m_s`.

The plant (canbench.plant.ckbot.edge_roll) is stepped every `PLANT_STEP_S` with the wheel
modules' shaft speeds and the arm module's angle, after the module plants have been stepped.
Its grasp (h0, theta, phi) and the band of h it must stay in come from the grasp planner
(tools/planning, seed 000 s.V); the controller gets the same h0 through its parameters.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canbench.firmware.ckbot.config import load_firmware_params
from canbench.firmware.ckbot.edge_steering import edge_steering
from canbench.firmware.runtime.mcu import Mcu
from canbench.plant.can.wire import CanWire
from canbench.plant.ckbot.edge_roll import (
    EdgeRollPlant,
    load_edge_roll_params,
    rectangle_legs,
)
from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params
from canbench.plant.ckbot.wheel_module import WheelModule, load_wheel_params
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.world import World
from canbench.tools.benches.ckbot_modules import (
    MODULE_FIRMWARE_PARAMETER,
    ModuleNode,
    servo_module_node,
    wheel_module_node,
)
from canbench.tools.benches.edge_roll_hosts import (
    ARM_ID,
    CHANNEL,
    LEFT_ID,
    RIGHT_ID,
    MotionCapture,
    PathDriver,
)
from canbench.tools.planning.edge_roll_bench_grasp import planned_grasp
from canbench.tools.scenario import Parameter, Scenario

BITRATE_BPS = 250_000  # CKBot: CAN at 250 kbit/s
PLANT_STEP_S = 0.005  # assumed: 200 Hz for the analytic plant and the module mechanics
TRACE_PERIOD_S = 0.1
LOST_LINGER_S = 1.0  # keep running this long after the object falls (for the plot)


@dataclass(frozen=True)
class TracePoint:
    time_s: float
    h_error_m: float
    arm_deg: float
    x_m: float
    y_m: float
    distance_m: float
    held: bool


class EdgeRollScenario(Scenario):
    """Everything on one world: plants, module nodes, mocap, controller, driver."""

    name = "edge-roll"
    description = "CKBot mobile manipulator edge-rolling a cylinder around the 2.4 x 1.55 m square"
    parameters = (
        Parameter("steering", True, "integral steering of the effector arm on or off"),
        Parameter("speed_m_s", 0.03, "base speed along the path", minimum=0.005, maximum=0.2),
        Parameter("distance_m", 15.9, "path length to drive", minimum=0.1, maximum=100.0),
        Parameter("mocap_rate_hz", 50.0, "motion-capture frame rate", minimum=1.0, maximum=500.0),
        Parameter("mocap_latency_s", 0.02, "motion-capture latency", minimum=0.0, maximum=1.0),
        Parameter(
            "misalignment_deg", 3.0, "initial object heading error", minimum=-20.0, maximum=20.0
        ),
        Parameter("ki", 5.0, "integral gain Ki [rad/(m s)]", minimum=0.0, maximum=100.0),
        Parameter("reach_forward_m", 0.0, "grasp ahead of M3's axis", minimum=-0.3, maximum=0.3),
        MODULE_FIRMWARE_PARAMETER,
    )
    default_duration_s = 600.0

    def __init__(self, world: World, params: Mapping[str, Any] | None = None) -> None:
        super().__init__(world, params or {})
        p = self.params
        kernel = world.kernel
        self.wire = world.wire(CHANNEL, BITRATE_BPS)
        config = load_edge_roll_params()
        disturbance = dataclasses.replace(
            config.disturbance, initial_misalignment_rad=math.radians(p["misalignment_deg"])
        )
        base = dataclasses.replace(config.base, reach_forward_m=p["reach_forward_m"])
        self.config = config = dataclasses.replace(config, disturbance=disturbance, base=base)
        self.grasp = planned_grasp(config)
        self.steering = steering = p["steering"]
        self.plant = EdgeRollPlant(config, self.grasp, kernel.rng("edge-roll"))
        wheel_params = load_wheel_params()
        self.left = WheelModule(wheel_params, kernel.rng("module1"))
        self.right = WheelModule(wheel_params, kernel.rng("module2"))
        self.arm = ServoModule(load_servo_params(), kernel.rng("module3"))
        firmware = load_firmware_params()
        self.steering_params = steering_params = dataclasses.replace(
            firmware.edge_steering, h0_m=self.grasp.h0_m, ki_rad_per_m_s=p["ki"]
        )
        self.nodes: dict[str, ModuleNode] = {}
        nodes_options: dict[str, Any] = {
            "params": firmware,
            "channel": CHANNEL,
            "firmware": p["module_firmware"],
        }
        for node in (
            wheel_module_node(world, LEFT_ID, self.left, **nodes_options),
            wheel_module_node(world, RIGHT_ID, self.right, **nodes_options),
            servo_module_node(world, ARM_ID, self.arm, **nodes_options),
        ):
            self.nodes[node.name] = node
        self.controller = Mcu(
            world,
            "edge_controller",
            edge_steering(ARM_ID, steering, steering_params),
            can_channels=(CHANNEL,),
        )
        self.mocap = MotionCapture(world, self.plant, p["mocap_rate_hz"], p["mocap_latency_s"])
        self.driver = PathDriver(world, config, p["speed_m_s"], p["distance_m"])
        self.trace: list[TracePoint] = []
        self.peak_error_m = 0.0
        self._closed_counters: dict[str, dict[str, int | None]] | None = None
        self._plant_task = kernel.every(
            PLANT_STEP_S, self._step_plant, name="edge-roll-plant", priority=PRIORITY_PLANT
        )
        self._trace_task = kernel.every(TRACE_PERIOD_S, self._record, name="edge-roll-trace")

    def _step_plant(self) -> None:
        dt = PLANT_STEP_S
        self.left.step(dt)
        self.right.step(dt)
        self.arm.step(dt)
        state = self.plant.step(
            dt, self.left.state.speed_rad_s, -self.right.state.speed_rad_s, self.arm.state.angle_rad
        )
        if state.object_held:
            self.peak_error_m = max(self.peak_error_m, abs(state.h_m - self.grasp.h0_m))

    def _record(self) -> None:
        s = self.plant.state
        self.trace.append(
            TracePoint(
                s.time_s,
                s.h_m - self.grasp.h0_m,
                math.degrees(self.arm.state.angle_rad),
                s.x_m,
                s.y_m,
                s.distance_m,
                s.object_held,
            )
        )

    def finished(self) -> bool:
        s = self.plant.state
        if s.lost_at_s is not None and s.time_s >= s.lost_at_s + LOST_LINGER_S:
            return True
        return self.driver.done and abs(s.speed_m_s) < 1e-3

    def result(self) -> dict[str, Any]:
        s = self.plant.state
        lap_m = sum(leg.length_m for leg in rectangle_legs(self.config.path, 1))
        travelled_m = s.lost_at_distance_m if s.lost_at_distance_m is not None else s.distance_m
        return {
            "steering": self.steering,
            "distance_m": round(s.distance_m, 4),
            "distance_with_object_m": round(travelled_m, 4),
            "laps_with_object": round(travelled_m / lap_m, 3),
            "object_perimeters": round(travelled_m / self.config.object.perimeter_m, 1),
            "object_kept": s.object_held,
            "lost_at_s": None if s.lost_at_s is None else round(s.lost_at_s, 3),
            "lost_at_distance_m": None
            if s.lost_at_distance_m is None
            else round(s.lost_at_distance_m, 4),
            "lost_reason": s.lost_reason,
            "grasp": {
                "h0_m": round(self.grasp.h0_m, 4),
                "theta_deg": round(math.degrees(self.grasp.theta_rad), 2),
                "phi_deg": round(math.degrees(self.grasp.phi_rad), 2),
                "h_band_m": [round(self.grasp.h_min_m, 4), round(self.grasp.h_max_m, 4)],
                "secure": self.grasp.secure,
            },
            "peak_abs_h_error_mm": round(self.peak_error_m * 1000.0, 3),
            "peak_abs_arm_deg": round(max((abs(p.arm_deg) for p in self.trace), default=0.0), 2),
            "final_pose_m": [round(s.x_m, 3), round(s.y_m, 3)],
            "driver_done": self.driver.done,
            "mocap_frames_sent": self.mocap.sequence_total,
            **self._counters(),
        }

    def _counters(self) -> dict[str, dict[str, int | None]]:
        """The nodes' own counters (kept at close: a powered-down node has no RAM to ask)."""
        if self._closed_counters is not None:
            return self._closed_counters
        mcus = {name: node.mcu for name, node in self.nodes.items()}
        mcus["edge_controller"] = self.controller
        apps = {name: mcu.app for name, mcu in mcus.items()}
        return {
            "rejected_frames": {
                name: getattr(app, "rejected_frames", None) for name, app in apps.items()
            },
            "resets": {name: len(mcu.resets) for name, mcu in mcus.items()},
            "module_errors": {name: int(getattr(apps[name], "errors", 0)) for name in self.nodes},
        }

    @property
    def primary_wire(self) -> CanWire:
        return self.wire

    def fault_targets(self) -> dict[str, dict[str, Any]]:
        nodes: dict[str, Any] = {name: node.mcu for name, node in self.nodes.items()}
        nodes["edge_controller"] = self.controller
        return {
            "wires": {self.wire.name: self.wire},
            "nodes": nodes,
            "sensors": {
                "pot3": self.arm.potentiometer,
                "encoder1": self.left.encoder,
                "encoder2": self.right.encoder,
            },
        }

    def close(self) -> None:
        """Power everything down: no node keeps a bus open after the bench."""
        self._closed_counters = self._counters()
        self.driver.close()
        self.mocap.close()
        self._plant_task.stop()
        self._trace_task.stop()
        for node in self.nodes.values():
            node.mcu.hold_in_reset()
        self.controller.hold_in_reset()

    # -- figure ------------------------------------------------------------------------------
    def plot(self, path: Path, others: list[EdgeRollScenario] | None = None) -> None:
        """Fig. 12 style: h - h0 against time, the arm angle, and the path on the floor."""
        from canbench.tools.benches.edge_roll_plot import plot_runs

        plot_runs([self, *(others or [])], path)

"""The whole-arm grasping bench (seed 001, s.4): CKBot chains in pymunk, a host planner on CAN.

Nodes on the 250 kbit/s wire "ckbot": one servo module per joint (module1..moduleN, numbered
along the arms from the first arm's base) and the planner host (whole_arm_host.py), which
preshapes a cage and squeezes it, position commands only. The plan comes from the whole-arm
planner (tools/planning/whole_arm_plan.py: restraint analysis, collision-aware IK; `--set
plan=FILE` or on the fly). This module assembles the bench; its summary is whole_arm_result.py,
its figure whole_arm_plot.py. With many modules and a high command rate the 250 kbit/s wire
saturates: the summary reports the bus load, the command latency and whether the wire kept up.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from canbench.firmware.ckbot.config import load_firmware_params
from canbench.plant.can.stats import BusStatistics
from canbench.plant.can.wire import CanWire
from canbench.plant.ckbot.whole_arm import (
    ObjectPlacement,
    WholeArmPlant,
    load_whole_arm_params,
)
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.world import World
from canbench.tools.benches.ckbot_modules import (
    MODULE_FIRMWARE_PARAMETER,
    ModuleNode,
    servo_module_node,
)
from canbench.tools.benches.whole_arm_host import (
    CHANNEL,
    Motion,
    Phase,
    Planner,
    load_planner_params,
    plan_motions,
    waypoint_motions,
)
from canbench.tools.benches.whole_arm_result import summary
from canbench.tools.planning.convex_polygon import OBJECT_KINDS, PolygonError
from canbench.tools.scenario import Parameter, Scenario, ScenarioError

BITRATE_BPS = 250_000  # CKBot: CAN at 250 kbit/s
PLANT_STEP_S = 0.001  # pymunk chain step (the plant's own tests use 1 ms)
TRACE_PERIOD_S = 0.01
LAYOUTS = ("two_arms", "thirteen")
WAYPOINT_LAYOUTS = ("thirteen",)  # no planned cage yet: hand-written waypoints (whole_arm.toml)


def planned(
    layout: str, object_kind: str, pose: tuple[float, float, float] | None, rng: Any
) -> dict[str, Any]:
    """Plan on the fly (canbench plan whole-arm's JSON); a planning failure is a ScenarioError."""
    from canbench.tools.planning.whole_arm_plan import PlanningFailure
    from canbench.tools.planning.whole_arm_problem import default_pose, plan_document

    try:
        pose = pose if pose is not None else default_pose(layout)
        return plan_document(layout, object_kind, pose, rng)[0]
    except (PlanningFailure, PolygonError) as exc:
        raise ScenarioError(f"whole-arm planning failure: {exc}") from None


class WholeArmScenario(Scenario):
    """Two CKBot arms (or thirteen modules) cage and squeeze a polygon over CAN."""

    name = "whole-arm"
    description = "CKBot arms preshape a cage around a polygon and squeeze it (position control)"
    parameters = (
        Parameter("layout", "two_arms", "module layout", choices=LAYOUTS),
        # the declared ranges are where the two-arm hexagon grasp holds, each end tested
        # (test_input_validation.py). command_rate_hz: at 1 Hz the squeeze has not ended in
        # the 10 s default; at 500 Hz the wire saturates (peak load 0.94) and the grasp still
        # holds; at 1000 Hz the heartbeats starve and the cluster drops modules
        Parameter(
            "command_rate_hz", 50.0, "planner command rate per module", minimum=10.0, maximum=500
        ),
        MODULE_FIRMWARE_PARAMETER,
        Parameter(
            "object", "hexagon", "the object (random: seeded by the run)", choices=OBJECT_KINDS
        ),
        # object_x_mm: off the arms' mid-line by 1, 2, 5, 10 ... 60 mm the planner finds no
        # approach to the cage ("out of reach or collides"): 0 until it does
        Parameter(
            "object_x_mm",
            None,
            "object centre x (unset: the layout's)",
            kind=float,
            minimum=0.0,
            maximum=0.0,
        ),
        # object_y_mm: +-60 mm fails to plan the same way; +-40 mm plans and holds
        Parameter(
            "object_y_mm",
            None,
            "object centre y (unset: the layout's)",
            kind=float,
            minimum=-40.0,
            maximum=40.0,
        ),
        Parameter(
            "object_angle_deg",
            None,
            "object angle (unset: the layout's)",
            kind=float,
            minimum=-180.0,
            maximum=180.0,
        ),
        Parameter(
            "plan", None, "a plan's JSON (canbench plan whole-arm); unset: plan now", kind=str
        ),
    )
    default_duration_s = 10.0

    def __init__(self, world: World, params: Mapping[str, Any] | None = None) -> None:
        super().__init__(world, params or {})
        p = self.params
        layout, object_kind = p["layout"], p["object"]
        self.config = load_whole_arm_params(layout)
        object_pose = _pose(
            self.config.placement, p["object_x_mm"], p["object_y_mm"], p["object_angle_deg"]
        )
        plan = _read_plan(p["plan"])
        kernel = world.kernel
        self.wire = world.wire(CHANNEL, BITRATE_BPS)
        self.stats = BusStatistics.attach(self.wire)
        self.layout = layout
        self.command_rate_hz = command_rate_hz = p["command_rate_hz"]
        planner_params, _ = load_planner_params()
        start_deg = tuple(
            math.degrees(q) for arm in self.config.arms for q in arm.initial_joint_angles_rad
        )
        vertices: tuple[tuple[float, float], ...] | None = None
        if layout in WAYPOINT_LAYOUTS:
            if object_kind != "hexagon" or object_pose is not None or plan is not None:
                raise ScenarioError(
                    f"layout {layout!r} has no planned cage yet: its hand-written waypoints "
                    "take the hexagon at its placement only"
                )
            motions = waypoint_motions(layout, start_deg)
            thresholds = tuple(planner_params.torque_threshold_nm for _ in self.config.arms)
            self.plan: dict[str, Any] | None = None
        else:
            if plan is None:
                plan = planned(layout, object_kind, object_pose, kernel.rng("whole-arm-object"))
            self.plan = plan
            motions, thresholds, vertices = self._from_plan(plan)
        self.plant = WholeArmPlant(self.config, kernel.rng("whole-arm"), vertices)
        firmware = load_firmware_params()
        self.nodes: dict[str, ModuleNode] = {}
        for node_id, module in enumerate(self.plant.modules, start=1):
            node = servo_module_node(
                world,
                node_id,
                module,
                params=firmware,
                channel=CHANNEL,
                firmware=p["module_firmware"],
            )
            self.nodes[node.name] = node
        self.planner = Planner(
            world, self.config, planner_params, motions, thresholds, command_rate_hz
        )
        self.trace: list[tuple[float, float, tuple[float, float], str]] = []
        self.squeeze_distances_m: list[float] = []
        self._closed_rejected: dict[str, int | None] | None = None
        self._plant_task = kernel.every(
            PLANT_STEP_S, self._step_plant, name="whole-arm-plant", priority=PRIORITY_PLANT
        )
        self._trace_task = kernel.every(TRACE_PERIOD_S, self._record, name="whole-arm-trace")

    def _from_plan(
        self, plan: dict[str, Any]
    ) -> tuple[tuple[Motion, ...], tuple[float, ...], tuple[tuple[float, float], ...]]:
        """Motions, per-arm thresholds and the object's outline from a plan; the plant's object
        is put where the plan has it."""
        try:
            if plan.get("layout") != self.layout:
                raise ScenarioError(f"the plan is for layout {plan.get('layout')!r}")
            motions = plan_motions(plan)
            thresholds = tuple(max(float(t) for t in arm) for arm in plan["thresholds_nm"])
            vertices = tuple((float(x), float(y)) for x, y in plan["object_local_m"])
            x_m, y_m, angle_rad = (float(v) for v in plan["object_pose"])
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ScenarioError):
                raise
            raise ScenarioError(f"not a whole-arm plan: {exc!r}") from None
        self.config = dataclasses.replace(
            self.config, placement=ObjectPlacement(x_m, y_m, angle_rad)
        )
        return motions, thresholds, vertices

    def _step_plant(self) -> None:
        self.plant.step(PLANT_STEP_S)

    def _record(self) -> None:
        s = self.plant.state
        self.trace.append((s.time_s, s.effector_distance_m, s.object_pose[:2], self.planner.phase))
        if self.planner.phase in (Phase.SQUEEZE, Phase.SETTLE):
            self.squeeze_distances_m.append(s.effector_distance_m)

    def finished(self) -> bool:
        t = self.planner.terminated_at_s
        return t is not None and self.world.kernel.now_s >= t + self.planner.p.hold_after_s

    def result(self) -> dict[str, Any]:
        return summary(self)

    def rejected_frames(self) -> dict[str, int | None]:
        """The modules' own counters (kept at close: a powered-down node has no RAM to ask)."""
        if self._closed_rejected is not None:
            return self._closed_rejected
        return {
            name: getattr(node.app, "rejected_frames", None) for name, node in self.nodes.items()
        }

    def fault_targets(self) -> dict[str, dict[str, Any]]:
        return {
            "wires": {self.wire.name: self.wire},
            "nodes": {name: node.mcu for name, node in self.nodes.items()},
            "sensors": {
                f"pot{node.node_id}": node.plant.potentiometer for node in self.nodes.values()
            },
            "objects": {"object": self.plant},
        }

    def close(self) -> None:
        """Power everything down: no node keeps a bus open after the bench."""
        self._closed_rejected = self.rejected_frames()
        self.planner.close()
        self._plant_task.stop()
        self._trace_task.stop()
        for node in self.nodes.values():
            node.mcu.hold_in_reset()

    @property
    def primary_wire(self) -> CanWire:
        return self.wire

    def plot(self, path: Path) -> None:
        from canbench.tools.benches.whole_arm_plot import plot_run

        plot_run(self, Path(path))

    def caged(self) -> bool:
        """Not escaped, and the gap between the arcs' rims is narrower than the object's width."""
        s, o, e = self.plant.state, self.config.object, self.config.effector
        min_width_m = 2 * o.circumradius_m * math.cos(math.pi / o.sides)
        rim_reach_m = e.arc_radius_m * (1 - math.cos(e.arc_half_angle_rad))
        return (not s.escaped) and s.effector_distance_m - 2 * rim_reach_m < min_width_m

    def result_held(self) -> bool:
        s = self.plant.state
        return (not s.escaped) and all(s.effector_contacts) and s.object_speed_m_s < 5e-3


def _pose(
    place: ObjectPlacement, x_mm: float | None, y_mm: float | None, angle_deg: float | None
) -> tuple[float, float, float] | None:
    """The object's pose with any unset part from the layout's placement; None if all unset."""
    if x_mm is None and y_mm is None and angle_deg is None:
        return None
    return (
        place.x_m if x_mm is None else x_mm / 1000.0,
        place.y_m if y_mm is None else y_mm / 1000.0,
        place.angle_rad if angle_deg is None else math.radians(angle_deg),
    )


def _read_plan(path: str | None) -> dict[str, Any] | None:
    if path is None:
        return None
    try:
        plan = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ScenarioError(f"cannot read the plan {path}: {exc}") from None
    if not isinstance(plan, dict) or not plan.get("feasible", False):
        raise ScenarioError(f"{path} holds no feasible whole-arm plan")
    return plan

"""The whole-arm grasping bench (seed 001, s.4): CKBot chains in pymunk, a host planner on CAN.

Nodes on the 250 kbit/s wire "ckbot": one servo module per joint (module1..moduleN, numbered
along the arms from the first arm's base) and the planner, a host using the CKBot `Cluster`
from inside the simulation. The planner

1. discovers the modules from their heartbeats and switches their status message on (SDO);
2. preshapes: moves the joint targets along the plan's preshape path so that the two
   end-effectors cage the object. The plan comes from the whole-arm planner (tools/planning/
   whole_arm_plan.py: restraint analysis, collision-aware IK, `--plan FILE` or on the fly);
   the thirteen-module layout, for which the planner finds no cage yet, still replays the
   hand-written waypoints of whole_arm.toml;
3. squeezes: moves toward a configuration that would intersect the object, along the plan's
   squeeze path, whose effector distance (the planner's forward kinematics) decreases
   monotonically - it checks this before it starts, and refuses a plan that does not - and
   checks the same on the joint positions the modules report, within k sigma of the pot noise;
4. terminates after the joints stop moving (measured positions still over `settle_window_s`):
   with every arm's largest reported torque beyond its threshold (the plan's, derived from the
   planned squeeze) the effectors are on the object; below them they met no object ("no
   contact"), as seed 001 states the rule.

Position commands only, sent to every module at `command_rate_hz`; no object pose is used
during the squeeze. With many modules and a high command rate the 250 kbit/s wire saturates:
the result reports the bus load, the command latency and whether the wire kept up.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from statistics import NormalDist
from typing import Any

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.ckbot.config import load_firmware_params
from canbench.firmware.ckbot.protocol import COMMAND_BASE, STATUS_BASE
from canbench.plant.can.stats import BusStatistics
from canbench.plant.ckbot.whole_arm import (
    ObjectPlacement,
    WholeArmParams,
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
from canbench.tools.ckbot_cluster import OD_STATUS_PERIOD, Cluster
from canbench.tools.planning.convex_polygon import OBJECT_KINDS, PolygonError
from canbench.tools.scenario import BenchScenario, Parameter, ScenarioError

CHANNEL = "ckbot"
BITRATE_BPS = 250_000  # CKBot: CAN at 250 kbit/s
PLANT_STEP_S = 0.001  # pymunk chain step (the plant's own tests use 1 ms)
TRACE_PERIOD_S = 0.01
SATURATED_LOAD = 0.95  # a wire busy this much of a window has no room left
LAYOUTS = ("two_arms", "thirteen")
WAYPOINT_LAYOUTS = ("thirteen",)  # no planned cage yet: hand-written waypoints (whole_arm.toml)


@dataclass(frozen=True)
class PlannerParams:
    status_period_ms: int
    discover_timeout_s: float
    configure_timeout_s: float
    settle_window_s: float
    still_deg: float
    torque_threshold_nm: float
    squeeze_timeout_s: float
    hold_after_s: float
    pot_noise_deg: float
    monotonic_false_alarm: float


@dataclass(frozen=True)
class Motion:
    """One stretch of the plan: joint targets along a polyline, its points evenly spaced in time."""

    name: str
    phase: str  # "preshape" or "squeeze"
    duration_s: float
    joints_deg: tuple[tuple[float, ...], ...]  # the whole chain at each point

    def at(self, f: float) -> tuple[float, ...]:
        """The targets a fraction f of the way through."""
        pts = self.joints_deg
        x = min(1.0, max(0.0, f)) * (len(pts) - 1)
        k = min(int(x), len(pts) - 2)
        a, b, g = pts[k], pts[k + 1], x - k
        return tuple(p + g * (q - p) for p, q in zip(a, b, strict=True))


def load_planner_params() -> tuple[PlannerParams, dict[str, Any]]:
    config = tomllib.loads(
        resources.files("canbench.tools.benches").joinpath("whole_arm.toml").read_text()
    )
    return PlannerParams(**config["planner"]), config.get("layouts", {})


def waypoint_motions(layout: str, start_deg: tuple[float, ...]) -> tuple[Motion, ...]:
    """The hand-written waypoints of a layout the planner cannot cage yet, as straight motions."""
    raw = load_planner_params()[1].get(layout, {}).get("waypoint", [])
    if not raw:
        raise ScenarioError(f"whole-arm layout {layout!r} has no waypoints in whole_arm.toml")
    motions, previous = [], start_deg
    for w in raw:
        end = tuple(float(v) for v in w["joints_deg"])
        phase = "squeeze" if w.get("squeeze", False) else "preshape"
        motions.append(Motion(w["name"], phase, w["duration_s"], (previous, end)))
        previous = end
    return tuple(motions)


def plan_motions(plan: dict[str, Any]) -> tuple[Motion, ...]:
    """The planner's segments (plan_to_json) in degrees."""
    return tuple(
        Motion(
            seg["name"],
            seg["phase"],
            float(seg["duration_s"]),
            tuple(tuple(math.degrees(v) for v in q) for q in seg["joints_rad"]),
        )
        for seg in plan["segments"]
    )


def effector_distance_m(params: WholeArmParams, joints_rad: list[float]) -> float:
    """Planner kinematics: tip of the first arm to tip of the last, for joint angles q.

    tip = base + sum_k L (cos phi_k, sin phi_k),  phi_k = base angle + q_0 + ... + q_k
    """
    tips = []
    k = 0
    for arm in params.arms:
        x, y, heading = arm.base_x_m, arm.base_y_m, arm.base_angle_rad
        for _ in range(arm.modules):
            heading += joints_rad[k]
            x += params.link.length_m * math.cos(heading)
            y += params.link.length_m * math.sin(heading)
            k += 1
        tips.append((x, y))
    return math.dist(tips[0], tips[-1])


def check_squeeze_monotonic(params: WholeArmParams, squeeze: Motion) -> None:
    """The squeeze must shorten the effector distance at every step (seed 001, Cor. 4)."""
    previous = math.inf
    for n in range(201):
        f = n / 200
        d = effector_distance_m(params, [math.radians(v) for v in squeeze.at(f)])
        if d > previous + 1e-9:
            raise ScenarioError(
                f"squeeze plan is not monotonic: the effector distance grows at {f:.2f} of the way"
            )
        previous = d


def distance_sigma_m(
    params: WholeArmParams, joints_deg: tuple[float, ...], sigma_deg: float
) -> float:
    """The pot noise carried through the forward kinematics: sqrt(sum (dd/dq_i)^2) sigma_q."""
    q = [math.radians(v) for v in joints_deg]
    base = effector_distance_m(params, q)
    h = 1e-6
    grads = []
    for i in range(len(q)):
        moved = list(q)
        moved[i] += h
        grads.append((effector_distance_m(params, moved) - base) / h)
    return math.sqrt(sum(g * g for g in grads)) * math.radians(sigma_deg)


class Planner:
    """The host node: discover, configure, preshape, squeeze, terminate."""

    def __init__(
        self,
        world: World,
        arm_params: WholeArmParams,
        planner: PlannerParams,
        motions: tuple[Motion, ...],
        thresholds_nm: tuple[float, ...],
        command_rate_hz: float,
    ) -> None:
        self.kernel = world.kernel
        self.bus = CanbenchBus(CHANNEL, world=world, node_name="planner")
        self.cluster = Cluster(self.bus)
        self.arm_params = arm_params
        self.p = planner
        self.motions = motions
        self.thresholds_nm = thresholds_nm  # per arm
        self.node_ids = list(range(1, arm_params.module_count + 1))
        for m in motions:
            if any(len(q) != len(self.node_ids) for q in m.joints_deg) or len(m.joints_deg) < 2:
                raise ScenarioError(
                    f"motion {m.name!r} needs points of {len(self.node_ids)} angles"
                )
        squeeze = [i for i, m in enumerate(motions) if m.phase == "squeeze"]
        if squeeze != [len(motions) - 1] or len(motions) < 2:
            raise ScenarioError("the plan needs exactly one squeeze, last, after a preshape")
        if len(thresholds_nm) != len(arm_params.arms):
            raise ScenarioError("the plan needs one torque threshold per arm")
        self.squeeze_index = squeeze[0]
        check_squeeze_monotonic(arm_params, motions[-1])
        self.phase = "discover"
        self.phase_log: list[tuple[float, str]] = [(0.0, "discover")]
        self.waypoint_log: list[tuple[float, str]] = []
        self.started_s = self.kernel.now_s
        self.segment_start_s = 0.0
        self.segment = 0
        self.segment_from: tuple[float, ...] = ()
        self.target_deg: tuple[float, ...] = ()
        self.history: list[tuple[float, tuple[float, ...]]] = []
        self.terminated_at_s: float | None = None
        self.termination = ""
        self.squeeze_started_s: float | None = None
        self.squeeze_ended_s: float | None = None
        self.commands_sent = 0
        self.commands_refused = 0
        self.sdo_failures = 0
        self.task = self.kernel.every(1.0 / command_rate_hz, self.step, name="planner")

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self.phase_log.append((round(self.kernel.now_s, 4), phase))

    # -- the planner's loop -------------------------------------------------------------------
    def step(self) -> None:
        self.cluster.poll()
        now = self.kernel.now_s
        if self.phase == "discover":
            if set(self.node_ids) <= set(self.cluster.modules):
                self._configure()
            elif now - self.started_s > self.p.discover_timeout_s:
                self._terminate(
                    "modules missing: "
                    + str(sorted(set(self.node_ids) - set(self.cluster.modules)))
                )
        elif self.phase == "configure":
            if self._configured >= len(self.node_ids):
                self._start_motion()
            elif now - self.configure_started_s > self.p.configure_timeout_s:
                self._terminate("status configuration timed out")
        elif self.phase in ("preshape", "squeeze", "settle"):
            missing = sorted(set(self.node_ids) - set(self.cluster.modules))
            if missing:
                # silent for 2 s: on a saturated wire the heartbeats are the first to starve
                self._terminate(f"modules dropped by the cluster: {missing}")
                return
            self._move(now)
        elif self.phase == "hold":
            return

    def _configure(self) -> None:
        self._enter("configure")
        self.configure_started_s = self.kernel.now_s
        self._configured = 0

        def done(_reply: bytes | None, abort: int | None) -> None:
            if abort is None:
                self._configured += 1
            else:
                self.sdo_failures += 1

        period = self.p.status_period_ms.to_bytes(2, "little")
        for node_id in self.node_ids:
            self.cluster.request(node_id, *OD_STATUS_PERIOD, period, callback=done)

    def measured_deg(self) -> tuple[float, ...] | None:
        values = []
        for node_id in self.node_ids:
            info = self.cluster.modules.get(node_id)
            if info is None or info.position_deg is None:
                return None
            values.append(info.position_deg)
        return tuple(values)

    def _start_motion(self) -> None:
        measured = self.measured_deg()
        if measured is None:
            return  # the first status frames are still on their way
        self._enter("preshape")
        self.waypoint_log.append((round(self.kernel.now_s, 4), self.motions[0].name))
        self.segment = 0
        self.segment_from = measured  # the first motion starts where the arms are
        self.segment_start_s = self.kernel.now_s

    def _move(self, now: float) -> None:
        if self.phase != "settle":
            m = self.motions[self.segment]
            f = min(1.0, (now - self.segment_start_s) / m.duration_s)
            self.target_deg = m.at(f)
            if self.segment == 0:  # blend from the measured start into the planned path
                self.target_deg = tuple(
                    t + (1.0 - f) * (s - p)
                    for t, s, p in zip(
                        self.target_deg, self.segment_from, m.joints_deg[0], strict=True
                    )
                )
            if f >= 1.0:
                self._next_segment(now)
        self._send_targets()
        measured = self.measured_deg()
        if measured is not None:
            self.history.append((now, measured))
        if self.phase == "settle":
            self._check_termination(now)

    def _next_segment(self, now: float) -> None:
        if self.segment == self.squeeze_index:
            self.squeeze_ended_s = now
            self._enter("settle")
            return
        self.segment += 1
        self.segment_start_s = now
        if self.segment == self.squeeze_index:
            self.squeeze_started_s = now
            self._enter("squeeze")
        else:
            self.waypoint_log.append((round(now, 4), self.motions[self.segment].name))

    def _send_targets(self) -> None:
        for node_id, target in zip(self.node_ids, self.target_deg, strict=True):
            if node_id not in self.cluster.modules:
                self.commands_refused += 1
            elif self.cluster.set_pos(node_id, target):
                self.commands_sent += 1
            else:
                self.commands_refused += 1

    def _check_termination(self, now: float) -> None:
        """Seed 001: stop once the joints stop moving and their torques pass the thresholds."""
        assert self.squeeze_ended_s is not None
        window = [m for t, m in self.history if t >= now - self.p.settle_window_s]
        spanned = self.history and self.history[0][0] <= now - self.p.settle_window_s
        still = bool(spanned) and len(window) >= 4 and self._still(window)
        if still and self.torques_pass():
            self._terminate("stopped moving with joint torques above the threshold")
        elif still:
            self._terminate("no contact: the joints stopped with torques below the thresholds")
        elif now - self.squeeze_ended_s > self.p.squeeze_timeout_s:
            self._terminate("squeeze timed out before the joints stopped")

    def _still(self, window: list[tuple[float, ...]]) -> bool:
        """Each joint's mean over the window's later half within still_deg of its earlier half.

        Means, not extremes: pot noise and ADC steps jitter single readings by ~0.15 deg.
        """
        half = len(window) // 2
        early, late = window[:half], window[half:]
        return all(
            abs(sum(m[k] for m in late) / len(late) - sum(m[k] for m in early) / len(early))
            < self.p.still_deg
            for k in range(len(self.node_ids))
        )

    def arm_torques_nm(self) -> list[list[float]]:
        out, k = [], 0
        for arm in self.arm_params.arms:
            row = []
            for _ in range(arm.modules):
                info = self.cluster.modules.get(self.node_ids[k])
                row.append(info.torque_nm if info and info.torque_nm is not None else 0.0)
                k += 1
            out.append(row)
        return out

    def torques_pass(self) -> bool:
        """Contact, as the host knows it: every arm's largest reported torque past its threshold."""
        return all(
            max(abs(t) for t in row) >= threshold
            for row, threshold in zip(self.arm_torques_nm(), self.thresholds_nm, strict=True)
        )

    def squeeze_measured(self, sigma_deg: float, false_alarm: float) -> dict[str, Any] | None:
        """The effector distance from the reported joints through the squeeze: non-increasing
        within k sigma? sigma: the pot noise through the forward kinematics, sqrt(2) of it for
        the difference of two readings; k: the one-sided Gaussian quantile that gives the whole
        squeeze's N (N - 1) / 2 reading pairs a family-wise false-alarm rate `false_alarm`
        (Bonferroni), so a noise-only rise fails one squeeze in 1 / false_alarm at most."""
        if self.squeeze_started_s is None:
            return None
        end = self.terminated_at_s if self.terminated_at_s is not None else math.inf
        samples = [m for t, m in self.history if self.squeeze_started_s <= t <= end]
        if len(samples) < 2:
            return None
        sigma = distance_sigma_m(self.arm_params, samples[0], sigma_deg)
        distances = [
            effector_distance_m(self.arm_params, [math.radians(v) for v in m]) for m in samples
        ]
        lowest, rise = distances[0], 0.0
        for d in distances[1:]:
            rise = max(rise, d - lowest)
            lowest = min(lowest, d)
        pairs = len(distances) * (len(distances) - 1) / 2
        k_sigma = NormalDist().inv_cdf(1.0 - false_alarm / pairs)
        allowed = k_sigma * sigma * math.sqrt(2.0)
        return {
            "samples": len(distances),
            "start_m": round(distances[0], 5),
            "end_m": round(distances[-1], 5),
            "max_rise_m": round(rise, 6),
            "allowed_rise_m": round(allowed, 6),
            "k_sigma": round(k_sigma, 2),
            "monotonic": rise <= allowed,
        }

    def _terminate(self, reason: str) -> None:
        self.terminated_at_s = self.kernel.now_s
        self.termination = reason
        self._enter("hold")

    def close(self) -> None:
        self.task.stop()
        self.bus.shutdown()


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


class WholeArmBench:
    def __init__(
        self,
        world: World,
        *,
        layout: str = "two_arms",
        command_rate_hz: float = 50.0,
        module_firmware: str = "python",
        object_kind: str = "hexagon",
        object_pose: tuple[float, float, float] | None = None,
        plan: dict[str, Any] | None = None,
    ):
        """object_pose: x_m, y_m, angle_rad (default: the layout's placement); plan: a plan's
        JSON (canbench plan whole-arm), else the bench plans on the fly."""
        if layout not in LAYOUTS:
            raise ScenarioError(f"layout must be one of {', '.join(LAYOUTS)}, not {layout!r}")
        self.world = world
        kernel = world.kernel
        self.wire = world.wire(CHANNEL, BITRATE_BPS)
        self.stats = BusStatistics.attach(self.wire)
        self.layout = layout
        self.command_rate_hz = command_rate_hz
        self.params = load_whole_arm_params(layout)
        planner_params, _ = load_planner_params()
        start_deg = tuple(
            math.degrees(q) for arm in self.params.arms for q in arm.initial_joint_angles_rad
        )
        vertices: tuple[tuple[float, float], ...] | None = None
        if layout in WAYPOINT_LAYOUTS:
            if object_kind != "hexagon" or object_pose is not None or plan is not None:
                raise ScenarioError(
                    f"layout {layout!r} has no planned cage yet: its hand-written waypoints "
                    "take the hexagon at its placement only"
                )
            motions = waypoint_motions(layout, start_deg)
            thresholds = tuple(planner_params.torque_threshold_nm for _ in self.params.arms)
            self.plan: dict[str, Any] | None = None
        else:
            if plan is None:
                plan = planned(layout, object_kind, object_pose, kernel.rng("whole-arm-object"))
            self.plan = plan
            motions, thresholds, vertices = self._from_plan(plan)
        self.plant = WholeArmPlant(self.params, kernel.rng("whole-arm"), vertices)
        firmware = load_firmware_params()
        self.nodes: dict[str, ModuleNode] = {}
        for node_id, module in enumerate(self.plant.modules, start=1):
            node = servo_module_node(
                world, node_id, module, params=firmware, channel=CHANNEL, firmware=module_firmware
            )
            self.nodes[node.name] = node
        self.planner = Planner(
            world, self.params, planner_params, motions, thresholds, command_rate_hz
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
        self.params = dataclasses.replace(
            self.params, placement=ObjectPlacement(x_m, y_m, angle_rad)
        )
        return motions, thresholds, vertices

    def _step_plant(self) -> None:
        self.plant.step(PLANT_STEP_S)

    def _record(self) -> None:
        s = self.plant.state
        self.trace.append((s.time_s, s.effector_distance_m, s.object_pose[:2], self.planner.phase))
        if self.planner.phase in ("squeeze", "settle"):
            self.squeeze_distances_m.append(s.effector_distance_m)

    def finished(self) -> bool:
        t = self.planner.terminated_at_s
        return t is not None and self.world.kernel.now_s >= t + self.planner.p.hold_after_s

    def result(self) -> dict[str, Any]:
        s = self.plant.state
        now_ns = self.world.kernel.now_ns
        command_ids = {COMMAND_BASE + n for n in self.planner.node_ids}
        latencies = [self.stats.latency[i] for i in command_ids if i in self.stats.latency]
        count = sum(s.count for s in latencies)
        mean_ms = sum(s.total_ns for s in latencies) / count / 1e6 if count else None
        max_ms = max((s.max_ns for s in latencies), default=0) / 1e6 if count else None
        peak = self.stats.peak_load
        period_ms = 1000.0 / self.command_rate_hz
        saturated = (
            peak >= SATURATED_LOAD
            or self.planner.commands_refused > 0
            or (max_ms is not None and max_ms > period_ms)
        )
        planner = self.planner
        held = self.result_held()
        return {
            "layout": self.layout,
            "modules": len(self.nodes),
            "command_rate_hz": self.command_rate_hz,
            "phases": planner.phase_log,
            "waypoints": planner.waypoint_log,
            "termination": planner.termination,
            "modules_dropped": [node for _t, node in planner.cluster.dropped],
            "terminated_at_s": planner.terminated_at_s,
            "object_held": held,
            "object_escaped": s.escaped,
            "object_caged": self.caged(),
            "effector_contacts": list(s.effector_contacts),
            "final_effector_distance_m": round(s.effector_distance_m, 5),
            "squeeze_start_distance_m": round(self.squeeze_distances_m[0], 5)
            if self.squeeze_distances_m
            else None,
            "object_offset_m": round(
                math.hypot(
                    s.object_pose[0] - self.params.placement.x_m,
                    s.object_pose[1] - self.params.placement.y_m,
                ),
                5,
            ),
            "object_speed_m_s": round(s.object_speed_m_s, 6),
            "joint_torques_nm": [round(j.motor_torque_nm, 4) for j in s.joints],
            "reported_torques_nm": [round(t, 3) for row in planner.arm_torques_nm() for t in row],
            "torque_thresholds_nm": [round(t, 4) for t in planner.thresholds_nm],
            "planned": self.plan is not None,
            "contact_pair": None if self.plan is None else self.plan["contact_pair"]["features"],
            "squeeze_measured": planner.squeeze_measured(
                planner.p.pot_noise_deg, planner.p.monotonic_false_alarm
            ),
            "bus": {
                "bitrate_bps": self.wire.bitrate_bps,
                "bus_load": round(self.stats.mean_load(now_ns), 4),
                "peak_load": round(peak, 4),
                "command_frames": count,
                "command_latency_ms": {
                    "mean": None if mean_ms is None else round(mean_ms, 3),
                    "max": None if max_ms is None else round(max_ms, 3),
                },
                "commands_refused_by_tx_queue": planner.commands_refused,
                "status_delivered": self._status_delivered(),
                "saturated": saturated,
            },
            "rejected_frames": self._rejected(),
        }

    def _status_delivered(self) -> float | None:
        """Status frames on the wire over those the modules' event timers asked for."""
        configured_at = next((t for t, p in self.planner.phase_log if p == "configure"), None)
        if configured_at is None:
            return None
        period_s = self.planner.p.status_period_ms / 1000.0
        expected = (self.world.kernel.now_s - configured_at) / period_s * len(self.nodes)
        delivered = sum(
            self.stats.per_id_frames.get(STATUS_BASE + n, 0) for n in self.planner.node_ids
        )
        return round(min(1.0, delivered / expected), 3) if expected >= 1 else None

    def _rejected(self) -> dict[str, int | None]:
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
        self._closed_rejected = self._rejected()
        self.planner.close()
        self._plant_task.stop()
        self._trace_task.stop()
        for node in self.nodes.values():
            node.mcu.hold_in_reset()

    def plot(self, path: Path) -> None:
        """Effector distance through the plan, the squeeze close up with the torques, the grasp."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import pymunk
        from matplotlib.patches import Polygon

        fig, (ax_d, ax_s, ax_w) = plt.subplots(1, 3, figsize=(14, 4.6), constrained_layout=True)
        planner = self.planner
        t = [p[0] for p in self.trace]
        ax_d.plot(t, [p[1] * 1000 for p in self.trace], lw=1.2)
        marks = planner.waypoint_log + [
            (time_s, phase) for time_s, phase in planner.phase_log if phase in ("squeeze", "hold")
        ]
        top = max((p[1] for p in self.trace), default=0.0) * 1000
        for time_s, label in marks:
            ax_d.axvline(time_s, color="0.6", lw=0.8, ls=":")
            ax_d.text(time_s, top, " " + label, rotation=90, va="top", fontsize=8)
        ax_d.set_xlabel("time [s]")
        ax_d.set_ylabel("effector distance [mm]")
        ax_d.set_title(f"{self.layout}, {len(self.nodes)} modules: plan", fontsize=9)
        ax_d.grid(alpha=0.3)
        squeeze = [p for p in self.trace if p[3] in ("squeeze", "settle", "hold")]
        ax_s.plot([p[0] for p in squeeze], [p[1] * 1000 for p in squeeze], lw=1.2)
        ax_s.set_xlabel("time [s]")
        ax_s.set_ylabel("effector distance [mm] (squeeze)")
        ax_s.grid(alpha=0.3)
        if planner.terminated_at_s is not None:
            ax_s.axvline(planner.terminated_at_s, color="tab:green", lw=1)
        ax_s.set_title(f"squeeze: {planner.termination}", fontsize=9)
        torques = self.plant.state.joints
        text = "final joint torques [N m]:\n" + "\n".join(
            f"{j.arm} {j.index}: {j.motor_torque_nm:+.2f}" for j in torques
        )
        ax_s.text(0.98, 0.98, text, transform=ax_s.transAxes, ha="right", va="top", fontsize=7)
        for shape in self.plant.space.shapes:
            body = shape.body
            if isinstance(shape, pymunk.Poly):
                pts = [body.local_to_world(v) for v in shape.get_vertices()]
                is_object = body is self.plant.object_body
                ax_w.add_patch(
                    Polygon(pts, closed=True, alpha=0.6, color="tab:red" if is_object else "0.5")
                )
            elif isinstance(shape, pymunk.Segment):
                a, b = body.local_to_world(shape.a), body.local_to_world(shape.b)
                ax_w.plot([a.x, b.x], [a.y, b.y], color="k", lw=2)
        ax_w.set_aspect("equal")
        ax_w.autoscale_view()
        held = "held" if self.result_held() else "NOT held"
        ax_w.set_title(f"final configuration, top view: object {held}", fontsize=9)
        ax_w.grid(alpha=0.3)
        fig.savefig(path, dpi=110)
        plt.close(fig)

    def caged(self) -> bool:
        """Not escaped, and the gap between the arcs' rims is narrower than the object's width."""
        s, o, e = self.plant.state, self.params.object, self.params.effector
        min_width_m = 2 * o.circumradius_m * math.cos(math.pi / o.sides)
        rim_reach_m = e.arc_radius_m * (1 - math.cos(e.arc_half_angle_rad))
        return (not s.escaped) and s.effector_distance_m - 2 * rim_reach_m < min_width_m

    def result_held(self) -> bool:
        s = self.plant.state
        return (not s.escaped) and all(s.effector_contacts) and s.object_speed_m_s < 5e-3


class WholeArmScenario(BenchScenario):
    name = "whole-arm"
    description = "CKBot arms preshape a cage around a polygon and squeeze it (position control)"
    parameters = (
        Parameter("layout", "two_arms", "module layout", choices=LAYOUTS),
        Parameter(
            "command_rate_hz", 50.0, "planner command rate per module", minimum=1.0, maximum=2000
        ),
        MODULE_FIRMWARE_PARAMETER,
        Parameter(
            "object", "hexagon", "the object (random: seeded by the run)", choices=OBJECT_KINDS
        ),
        Parameter(
            "object_x_mm",
            None,
            "object centre x (unset: the layout's)",
            kind=float,
            minimum=-60.0,
            maximum=60.0,
        ),
        Parameter(
            "object_y_mm",
            None,
            "object centre y (unset: the layout's)",
            kind=float,
            minimum=-60.0,
            maximum=60.0,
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

    def __init__(self, world: World, params: dict[str, Any]) -> None:
        super().__init__(world, params)
        p = self.params
        pose = _pose(p["layout"], p["object_x_mm"], p["object_y_mm"], p["object_angle_deg"])
        self.bench = WholeArmBench(
            world,
            layout=p["layout"],
            command_rate_hz=p["command_rate_hz"],
            module_firmware=p["module_firmware"],
            object_kind=p["object"],
            object_pose=pose,
            plan=_read_plan(p["plan"]),
        )


def _pose(
    layout: str, x_mm: float | None, y_mm: float | None, angle_deg: float | None
) -> tuple[float, float, float] | None:
    """The object's pose with any unset part from the layout's placement; None if all unset."""
    if x_mm is None and y_mm is None and angle_deg is None:
        return None
    place = load_whole_arm_params(layout).placement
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

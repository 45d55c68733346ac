"""The whole-arm grasping bench (seed 001, s.4): CKBot chains in pymunk, a host planner on CAN.

Nodes on the 250 kbit/s wire "ckbot": one servo module per joint (module1..moduleN, numbered
along the arms from the first arm's base) and the planner, a host using the CKBot `Cluster`
from inside the simulation. The planner

1. discovers the modules from their heartbeats and switches their status message on (SDO);
2. preshapes: moves the joint targets through the layout's waypoints (whole_arm.toml) so that
   the two end-effectors cage the object;
3. squeezes: moves toward a configuration that would intersect the object, along a joint-space
   line whose effector distance (the planner's own forward kinematics) decreases monotonically
   - it checks this before it starts, and refuses a plan that does not;
4. terminates after the joints stop moving (measured positions still over `settle_window_s`)
   and every arm has a joint torque beyond `torque_threshold_nm`, as seed 001 states it.

Position commands only, sent to every module at `command_rate_hz`; no object pose is used
during the squeeze. With many modules and a high command rate the 250 kbit/s wire saturates:
the result reports the bus load, the command latency and whether the wire kept up.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.ckbot.config import load_firmware_params
from canbench.firmware.ckbot.protocol import COMMAND_BASE, STATUS_BASE
from canbench.plant.can.stats import BusStatistics
from canbench.plant.ckbot.whole_arm import WholeArmParams, WholeArmPlant, load_whole_arm_params
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.world import World
from canbench.tools.benches.ckbot_modules import MODULE_FIRMWARES, ModuleNode, servo_module_node
from canbench.tools.ckbot_cluster import OD_STATUS_PERIOD, Cluster
from canbench.tools.scenario import BenchScenario, Parameter, ScenarioError

CHANNEL = "ckbot"
BITRATE_BPS = 250_000  # CKBot: CAN at 250 kbit/s
PLANT_STEP_S = 0.001  # pymunk chain step (the plant's own tests use 1 ms)
TRACE_PERIOD_S = 0.01
SATURATED_LOAD = 0.95  # a wire busy this much of a window has no room left
LAYOUTS = ("two_arms", "thirteen")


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


@dataclass(frozen=True)
class Waypoint:
    name: str
    duration_s: float
    joints_deg: tuple[float, ...]
    squeeze: bool = False


def load_plan(layout: str) -> tuple[PlannerParams, tuple[Waypoint, ...]]:
    config = tomllib.loads(
        resources.files("canbench.tools.benches").joinpath("whole_arm.toml").read_text()
    )
    planner = PlannerParams(**config["planner"])
    raw = config.get("layouts", {}).get(layout, {}).get("waypoint", [])
    if not raw:
        raise ScenarioError(f"whole-arm layout {layout!r} has no waypoints in whole_arm.toml")
    waypoints = tuple(
        Waypoint(w["name"], w["duration_s"], tuple(w["joints_deg"]), w.get("squeeze", False))
        for w in raw
    )
    return planner, waypoints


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


def check_squeeze_monotonic(
    params: WholeArmParams, start_deg: tuple[float, ...], end_deg: tuple[float, ...]
) -> None:
    """The squeeze line must shorten the effector distance at every step (seed 001, Cor. 4)."""
    previous = math.inf
    for n in range(101):
        f = n / 100
        q = [math.radians(s + f * (e - s)) for s, e in zip(start_deg, end_deg, strict=True)]
        d = effector_distance_m(params, q)
        if d > previous + 1e-9:
            raise ScenarioError(
                f"squeeze plan is not monotonic: the effector distance grows at {f:.2f} of the way"
            )
        previous = d


class Planner:
    """The host node: discover, configure, preshape, squeeze, terminate."""

    def __init__(
        self,
        world: World,
        arm_params: WholeArmParams,
        planner: PlannerParams,
        waypoints: tuple[Waypoint, ...],
        command_rate_hz: float,
    ) -> None:
        self.kernel = world.kernel
        self.bus = CanbenchBus(CHANNEL, world=world, node_name="planner")
        self.cluster = Cluster(self.bus)
        self.arm_params = arm_params
        self.p = planner
        self.waypoints = waypoints
        self.node_ids = list(range(1, arm_params.module_count + 1))
        for w in waypoints:
            if len(w.joints_deg) != len(self.node_ids):
                raise ScenarioError(f"waypoint {w.name!r} needs {len(self.node_ids)} joint angles")
        squeeze = [i for i, w in enumerate(waypoints) if w.squeeze]
        if len(squeeze) != 1 or squeeze[0] == 0:
            raise ScenarioError("the plan needs exactly one squeeze waypoint after a preshape")
        self.squeeze_index = squeeze[0]
        check_squeeze_monotonic(
            arm_params,
            waypoints[self.squeeze_index - 1].joints_deg,
            waypoints[squeeze[0]].joints_deg,
        )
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
        self.waypoint_log.append((round(self.kernel.now_s, 4), self.waypoints[0].name))
        self.segment = 0
        self.segment_from = measured
        self.segment_start_s = self.kernel.now_s

    def _move(self, now: float) -> None:
        if self.phase != "settle":
            w = self.waypoints[self.segment]
            f = min(1.0, (now - self.segment_start_s) / w.duration_s)
            self.target_deg = tuple(
                s + f * (e - s) for s, e in zip(self.segment_from, w.joints_deg, strict=True)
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
        self.segment_from = self.waypoints[self.segment].joints_deg
        self.segment += 1
        self.segment_start_s = now
        if self.segment == self.squeeze_index:
            self.squeeze_started_s = now
            self._enter("squeeze")
        else:
            self.waypoint_log.append((round(now, 4), self.waypoints[self.segment].name))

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
        elif now - self.squeeze_ended_s > self.p.squeeze_timeout_s:
            self._terminate("squeeze timed out before the torque threshold")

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
        return all(
            max(abs(t) for t in row) >= self.p.torque_threshold_nm for row in self.arm_torques_nm()
        )

    def _terminate(self, reason: str) -> None:
        self.terminated_at_s = self.kernel.now_s
        self.termination = reason
        self._enter("hold")

    def close(self) -> None:
        self.task.stop()
        self.bus.shutdown()


class WholeArmBench:
    def __init__(
        self,
        world: World,
        *,
        layout: str = "two_arms",
        command_rate_hz: float = 50.0,
        module_firmware: str = "python",
    ):
        if layout not in LAYOUTS:
            raise ScenarioError(f"layout must be one of {', '.join(LAYOUTS)}, not {layout!r}")
        self.world = world
        kernel = world.kernel
        self.wire = world.wire(CHANNEL, BITRATE_BPS)
        self.stats = BusStatistics.attach(self.wire)
        self.layout = layout
        self.command_rate_hz = command_rate_hz
        self.params = load_whole_arm_params(layout)
        self.plant = WholeArmPlant(self.params, kernel.rng("whole-arm"))
        firmware = load_firmware_params()
        self.nodes: dict[str, ModuleNode] = {}
        for node_id, module in enumerate(self.plant.modules, start=1):
            node = servo_module_node(
                world, node_id, module, params=firmware, channel=CHANNEL, firmware=module_firmware
            )
            self.nodes[node.name] = node
        planner_params, waypoints = load_plan(layout)
        self.planner = Planner(world, self.params, planner_params, waypoints, command_rate_hz)
        self.trace: list[tuple[float, float, tuple[float, float], str]] = []
        self.squeeze_distances_m: list[float] = []
        self._closed_rejected: dict[str, int | None] | None = None
        self._plant_task = kernel.every(
            PLANT_STEP_S, self._step_plant, name="whole-arm-plant", priority=PRIORITY_PLANT
        )
        self._trace_task = kernel.every(TRACE_PERIOD_S, self._record, name="whole-arm-trace")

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
            "object_offset_m": round(math.hypot(*s.object_pose[:2]), 5),
            "object_speed_m_s": round(s.object_speed_m_s, 6),
            "joint_torques_nm": [round(j.motor_torque_nm, 4) for j in s.joints],
            "reported_torques_nm": [round(t, 3) for row in planner.arm_torques_nm() for t in row],
            "torque_threshold_nm": planner.p.torque_threshold_nm,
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
        Parameter(
            "module_firmware",
            "python",
            "CKBot module firmware: the Python reference or C",
            choices=MODULE_FIRMWARES,
        ),  # fmt: skip
    )
    default_duration_s = 10.0

    def __init__(self, world: World, params: dict[str, Any]) -> None:
        super().__init__(world, params)
        self.bench = WholeArmBench(
            world,
            layout=self.params["layout"],
            command_rate_hz=self.params["command_rate_hz"],
            module_firmware=self.params["module_firmware"],
        )

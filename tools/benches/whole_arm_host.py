"""The whole-arm bench's host node: the planner on the wire, a CKBot `Cluster` host inside the
simulation. It

1. discovers the modules from their heartbeats and switches their status message on (SDO);
2. preshapes: moves the joint targets along the plan's preshape path so that the two
   end-effectors cage the object (the plan: tools/planning/whole_arm_plan.py; the
   thirteen-module layout, for which the planner finds no cage yet, replays the hand-written
   waypoints of whole_arm.toml);
3. squeezes: moves toward a configuration that would intersect the object, along the plan's
   squeeze path, whose effector distance (the planner's forward kinematics) decreases
   monotonically - it checks this before it starts, and refuses a plan that does not - and
   checks the same on the joint positions the modules report, within k sigma of the pot noise;
4. terminates after the joints stop moving (measured positions still over `settle_window_s`):
   with every arm's largest reported torque beyond its threshold (the plan's, derived from the
   planned squeeze) the effectors are on the object; below them they met no object ("no
   contact"), as seed 001 states the rule.

Position commands only, sent to every module at `command_rate_hz`; no object pose is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from statistics import NormalDist
from typing import Any

from canbench.busdrivers.interface import CanbenchBus
from canbench.plant.ckbot.whole_arm import WholeArmParams
from canbench.plant.config_file import ConfigFile
from canbench.plant.world import World
from canbench.tools.ckbot_cluster import OD_STATUS_PERIOD, Cluster
from canbench.tools.scenario import ScenarioError

CHANNEL = "ckbot"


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
    """The host's parameters, and the layouts' hand-written waypoints, from whole_arm.toml."""
    config = ConfigFile.read("canbench.tools.benches", "whole_arm.toml")
    layouts = config.table("layouts") if config.has("layouts") else {}
    return config.build(PlannerParams, "planner"), layouts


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


class Phase(StrEnum):
    """The planner's phases, in order (strings: the summary and the plot name them)."""

    DISCOVER = "discover"
    CONFIGURE = "configure"
    PRESHAPE = "preshape"
    SQUEEZE = "squeeze"
    SETTLE = "settle"
    HOLD = "hold"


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
        squeeze = [i for i, m in enumerate(motions) if m.phase == Phase.SQUEEZE]
        if squeeze != [len(motions) - 1] or len(motions) < 2:
            raise ScenarioError("the plan needs exactly one squeeze, last, after a preshape")
        if len(thresholds_nm) != len(arm_params.arms):
            raise ScenarioError("the plan needs one torque threshold per arm")
        self.squeeze_index = squeeze[0]
        self.configure_started_s = 0.0
        self._configured = 0
        check_squeeze_monotonic(arm_params, motions[-1])
        self.phase = Phase.DISCOVER
        self.phase_log: list[tuple[float, Phase]] = [(0.0, Phase.DISCOVER)]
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

    def _enter(self, phase: Phase) -> None:
        self.phase = phase
        self.phase_log.append((round(self.kernel.now_s, 4), phase))

    # -- the planner's loop -------------------------------------------------------------------
    def step(self) -> None:
        self.cluster.poll()
        now = self.kernel.now_s
        if self.phase == Phase.DISCOVER:
            if set(self.node_ids) <= set(self.cluster.modules):
                self._configure()
            elif now - self.started_s > self.p.discover_timeout_s:
                self._terminate(
                    "modules missing: "
                    + str(sorted(set(self.node_ids) - set(self.cluster.modules)))
                )
        elif self.phase == Phase.CONFIGURE:
            if self._configured >= len(self.node_ids):
                self._start_motion()
            elif now - self.configure_started_s > self.p.configure_timeout_s:
                self._terminate("status configuration timed out")
        elif self.phase in (Phase.PRESHAPE, Phase.SQUEEZE, Phase.SETTLE):
            missing = sorted(set(self.node_ids) - set(self.cluster.modules))
            if missing:
                # silent for 2 s: on a saturated wire the heartbeats are the first to starve
                self._terminate(f"modules dropped by the cluster: {missing}")
                return
            self._move(now)
        elif self.phase == Phase.HOLD:
            return

    def _configure(self) -> None:
        self._enter(Phase.CONFIGURE)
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
        self._enter(Phase.PRESHAPE)
        self.waypoint_log.append((round(self.kernel.now_s, 4), self.motions[0].name))
        self.segment = 0
        self.segment_from = measured  # the first motion starts where the arms are
        self.segment_start_s = self.kernel.now_s

    def _move(self, now: float) -> None:
        if self.phase != Phase.SETTLE:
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
        if self.phase == Phase.SETTLE:
            self._check_termination(now)

    def _next_segment(self, now: float) -> None:
        if self.segment == self.squeeze_index:
            self.squeeze_ended_s = now
            self._enter(Phase.SETTLE)
            return
        self.segment += 1
        self.segment_start_s = now
        if self.segment == self.squeeze_index:
            self.squeeze_started_s = now
            self._enter(Phase.SQUEEZE)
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
        self._enter(Phase.HOLD)

    def close(self) -> None:
        self.task.stop()
        self.bus.shutdown()

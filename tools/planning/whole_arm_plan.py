"""Whole-arm grasp planning (seed 001, s.4.2, Algorithm 1): a computed preshape and squeeze.

Line 1: the contact pair comes from the restraint analysis (curved_restraint.py) of the
object's hull; c_p puts the two end-effectors' arcs on the pair's axis eta, with the gap
between their rims in the middle of the pair's cage interval; c_s puts them `squeeze_overlap_m`
deeper than contact (it "deliberately intersects the object"). Each arm's configuration is a
collision-aware IK (planar_chain.solve_ik): links clear of the object and of the other arm.
Line 2: a joint-space line from the initial configuration to an approach configuration (the
preshape's effectors backed off along eta by `approach_m`), checked for collisions, then a
straight approach along eta; an unreachable or colliding preshape is a planning failure.
Line 3: the squeeze moves both effectors along eta toward each other, headings fixed, so the
effectors' relative velocity lies along eta and the gap decreases monotonically (Theorem 3);
each step is an IK continuation from the last (the object ignored, the other arm not). This
replaces Iben et al.'s energy-based polygon interpolation of the paper: with the effectors'
path fixed in the task space, the monotone gap holds by construction, and the IK keeps the
chain from crossing the other arm.

The termination thresholds come from the planned squeeze: at the planned contact the
effector tips are held at the contact points while the targets run on to c_s; each joint's
position loop then settles where its torque kp (q_s - q) is balanced through the chain,
q_eq = argmin |q_s - q|^2 with the tip at the contact point (the stiffness energy's minimum).
A joint's threshold is `threshold_fraction` of that predicted torque (clipped at the loop's
torque limit); an arm passes when its largest reported torque passes its largest threshold.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize

from canbench.tools.planning.convex_polygon import Polygon
from canbench.tools.planning.curved_restraint import (
    CircularEffector,
    ContactPair,
    synthesize_contact_pairs,
)
from canbench.tools.planning.planar_chain import (
    Chain,
    joint_points,
    link_samples,
    reachable,
    segments_distances,
    signed_distances,
    solve_ik,
    tip_pose,
)

COLLISION_SAMPLES = 40  # points checked along a joint-space line


class PlanningFailure(ValueError):
    """No plan: the cage is out of reach, or every path to it collides (one line)."""


@dataclass(frozen=True)
class PlannerSettings:
    clearance_m: float  # links kept this far from the object and from the other arm
    approach_m: float  # the approach starts with the effectors this much further out
    squeeze_overlap_m: float  # c_s: this much deeper than contact
    joint_speed_rad_s: float  # the fastest joint on a joint-space segment
    approach_speed_m_s: float  # each effector along eta while approaching
    squeeze_speed_m_s: float  # each effector along eta while squeezing
    path_step_m: float  # task-space step between IK solutions
    kp_nm_per_rad: float  # the modules' position-loop stiffness (firmware config.toml)
    torque_limit_nm: float  # the modules' torque limit (firmware config.toml)
    threshold_fraction: float  # of the predicted squeeze torque


@dataclass(frozen=True)
class Problem:
    arms: tuple[Chain, ...]  # the effectors are on the first and the last arm
    initial_q: tuple[tuple[float, ...], ...]
    obstacle: Polygon  # the object in the world frame, as placed
    effector: CircularEffector
    wall_m: float  # the arcs' wall half-thickness: tips sit this far behind the surface
    link_width_m: float


@dataclass(frozen=True)
class Segment:
    name: str
    phase: str  # "preshape" or "squeeze"
    duration_s: float
    joints_rad: tuple[tuple[float, ...], ...]  # evenly spaced in time, the whole chain each


@dataclass(frozen=True)
class Plan:
    pair: ContactPair
    flipped: bool  # the first arm takes the pair's second contact
    preshape_gap_m: float
    contact_gap_m: float
    squeeze_gap_m: float
    segments: tuple[Segment, ...]
    thresholds_nm: tuple[tuple[float, ...], ...]  # per arm, per joint
    predicted_torques_nm: tuple[tuple[float, ...], ...]

    @property
    def preshape_rad(self) -> tuple[float, ...]:
        return next(s for s in self.segments if s.phase == "squeeze").joints_rad[0]

    @property
    def squeeze_rad(self) -> tuple[float, ...]:
        return self.segments[-1].joints_rad[-1]


# -- geometry of the effector targets -------------------------------------------------------------
def tip_distance_m(problem: Problem, gap_m: float) -> float:
    """Tips (the arcs' deepest wall centre) for a rim-to-rim gap between the arcs' surfaces."""
    return gap_m + 2.0 * problem.effector.depth_m + 2.0 * problem.wall_m


def effector_poses(
    problem: Problem, pair: ContactPair, flipped: bool, gap_m: float
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The two tips' poses for a gap, centred on the pair's midpoint; each arc opens inward."""
    (px, py), (qx, qy) = pair.contacts
    ux, uy = pair.axis
    if flipped:
        (px, py), (qx, qy), ux, uy = (qx, qy), (px, py), -ux, -uy
    mx, my = (px + qx) / 2, (py + qy) / 2
    half = tip_distance_m(problem, gap_m) / 2
    heading = math.atan2(uy, ux)
    first = (mx - half * ux, my - half * uy, heading)
    second = (mx + half * ux, my + half * uy, heading + math.pi)
    return first, second


def gap_of(problem: Problem, q_all: Sequence[float]) -> float:
    """The planner's forward kinematics: tip distance less the arcs' depths and walls."""
    qs = split(problem, q_all)
    a = tip_pose(problem.arms[0], qs[0])
    b = tip_pose(problem.arms[-1], qs[-1])
    return math.dist(a[:2], b[:2]) - 2.0 * problem.effector.depth_m - 2.0 * problem.wall_m


def split(problem: Problem, q_all: Sequence[float]) -> list[np.ndarray]:
    out, k = [], 0
    for arm in problem.arms:
        out.append(np.asarray(q_all[k : k + arm.links], dtype=float))
        k += arm.links
    return out


# -- collisions -----------------------------------------------------------------------------------
def _object_clearance(
    problem: Problem, chain: Chain, q: np.ndarray, s: PlannerSettings
) -> np.ndarray:
    """Link sample points' distance to the object beyond half a link width and the clearance.

    The last link is checked up to half its length: its far half carries the arc, whose
    clearance at the preshape is the cage's own (the gap above contact).
    """
    need = problem.link_width_m / 2 + s.clearance_m
    return signed_distances(problem.obstacle, np.array(link_samples(chain, q, 0.5))) - need


def _arm_clearance(
    chain: Chain, q: np.ndarray, others: list[np.ndarray], width_m: float, s: PlannerSettings
) -> np.ndarray:
    points = np.array(link_samples(chain, q))
    need = width_m + s.clearance_m
    return np.concatenate([segments_distances(points, pts) - need for pts in others])


def collides(
    problem: Problem, q_all: Sequence[float], s: PlannerSettings, with_object: bool
) -> bool:
    qs = split(problem, q_all)
    for i, (chain, q) in enumerate(zip(problem.arms, qs, strict=True)):
        if with_object and min(_object_clearance(problem, chain, q, s)) < -1e-6:
            return True
        others = [np.array(joint_points(problem.arms[j], qs[j])) for j in range(i)]
        if others and min(_arm_clearance(chain, q, others, problem.link_width_m, s)) < -1e-6:
            return True
    return False


# -- IK of the whole layout -----------------------------------------------------------------------
def _solve_layout(
    problem: Problem,
    poses: tuple[tuple[float, float, float], tuple[float, float, float]],
    references: list[Sequence[float]],
    s: PlannerSettings,
    with_object: bool,
    continuation: bool = False,
) -> np.ndarray | None:
    """IK of every arm in turn from the first reference that solves; other arms held there."""
    for ref_all in references:
        refs = split(problem, ref_all)
        solved: list[np.ndarray] = []
        for i, chain in enumerate(problem.arms):
            placed = [np.array(joint_points(problem.arms[j], solved[j])) for j in range(i)]

            def clear(q: np.ndarray, chain: Chain = chain, placed=placed) -> np.ndarray:
                parts = [_object_clearance(problem, chain, q, s)] if with_object else []
                if placed:
                    parts.append(_arm_clearance(chain, q, placed, problem.link_width_m, s))
                return np.concatenate(parts) if parts else np.ones(1)

            pose = poses[0] if i == 0 else poses[1] if i == len(problem.arms) - 1 else None
            if pose is None:
                solved.append(refs[i])
                continue
            if not reachable(chain, pose):
                return None
            q = solve_ik(chain, pose, refs[i], clear, math.radians(5.0), continuation)
            if q is None:
                break
            solved.append(q)
        if len(solved) == len(problem.arms):
            return np.concatenate(solved)
    return None


def _references(problem: Problem) -> list[np.ndarray]:
    """Postures to start the IK from: the initial one, straight, and uniform curls."""
    initial = np.concatenate([np.asarray(q) for q in problem.initial_q])
    out = [initial, np.zeros_like(initial)]
    for bend in (0.3, 0.6, -0.3, -0.6):
        curl = []
        for i, arm in enumerate(problem.arms):
            sign = 1.0 if i == 0 else -1.0
            curl += [sign * bend] * arm.links
        out.append(np.array(curl))
    return out


# -- paths ----------------------------------------------------------------------------------------
def _joint_line(
    problem: Problem, start: np.ndarray, end: np.ndarray, s: PlannerSettings, name: str
) -> Segment:
    for f in np.linspace(0.0, 1.0, COLLISION_SAMPLES):
        if collides(problem, start + f * (end - start), s, with_object=True):
            raise PlanningFailure(f"the joint-space path to the {name} collides at {f:.2f} of it")
    duration = max(float(np.max(np.abs(end - start))) / s.joint_speed_rad_s, 0.2)
    return Segment(name, "preshape", duration, (tuple(start), tuple(end)))


def _task_line(
    problem: Problem,
    pair: ContactPair,
    flipped: bool,
    gaps: np.ndarray,
    start: np.ndarray,
    s: PlannerSettings,
    with_object: bool,
) -> list[tuple[float, ...]]:
    """IK continuation through the gaps, each solution the reference of the next."""
    out = [tuple(start)]
    q = start
    for gap in gaps[1:]:
        poses = effector_poses(problem, pair, flipped, float(gap))
        nxt = _solve_layout(problem, poses, [q], s, with_object, continuation=True)
        if nxt is None:
            raise PlanningFailure(
                f"the effectors cannot follow eta at a gap of {gap * 1000:.1f} mm"
            )
        out.append(tuple(nxt))
        q = nxt
    return out


def _gaps(start_m: float, end_m: float, step_m: float) -> np.ndarray:
    n = max(2, int(math.ceil(abs(start_m - end_m) / step_m)) + 1)
    return np.linspace(start_m, end_m, n)


def plan_grasp(problem: Problem, s: PlannerSettings) -> Plan:
    """Algorithm 1 for the first contact pair (and arm assignment) that plans; else a failure."""
    pairs = [p for p in synthesize_contact_pairs(problem.obstacle, problem.effector) if p.usable]
    if not pairs:
        raise PlanningFailure("the object has no contact pair the arcs restrain and cage")
    reasons = []
    for pair in pairs:
        for flipped in (False, True):
            try:
                return _plan_pair(problem, pair, flipped, s)
            except PlanningFailure as exc:
                reasons.append(str(exc))
    raise PlanningFailure(f"no contact pair plans ({len(reasons)} tried); last: {reasons[-1]}")


def _plan_pair(problem: Problem, pair: ContactPair, flipped: bool, s: PlannerSettings) -> Plan:
    assert pair.cage is not None
    preshape_gap = 0.5 * (pair.cage.low_m + pair.cage.high_m)
    contact_gap = pair.cage.low_m
    squeeze_gap = contact_gap - s.squeeze_overlap_m
    if squeeze_gap <= 0:
        raise PlanningFailure("the squeeze would close the arcs' rims onto each other")
    approach_gap = preshape_gap + 2.0 * s.approach_m
    approach = _solve_layout(
        problem,
        effector_poses(problem, pair, flipped, approach_gap),
        _references(problem),
        s,
        with_object=True,
    )
    if approach is None:
        raise PlanningFailure("the approach to the cage is out of reach or collides")
    initial = np.concatenate([np.asarray(q) for q in problem.initial_q])
    to_approach = _joint_line(problem, initial, approach, s, "approach")
    approach_path = _task_line(
        problem, pair, flipped, _gaps(approach_gap, preshape_gap, s.path_step_m), approach, s, True
    )
    squeeze_path = _task_line(
        problem,
        pair,
        flipped,
        _gaps(preshape_gap, squeeze_gap, s.path_step_m),
        np.asarray(approach_path[-1]),
        s,
        False,
    )
    segments = (
        to_approach,
        Segment(
            "preshape (cage)",
            "preshape",
            (approach_gap - preshape_gap) / 2 / s.approach_speed_m_s,
            tuple(approach_path),
        ),
        Segment(
            "squeeze",
            "squeeze",
            (preshape_gap - squeeze_gap) / 2 / s.squeeze_speed_m_s,
            tuple(squeeze_path),
        ),
    )
    contact_q = _at_gap(problem, squeeze_path, contact_gap)
    predicted = predicted_torques(problem, contact_q, np.asarray(squeeze_path[-1]), s)
    thresholds = tuple(tuple(s.threshold_fraction * abs(t) for t in arm) for arm in predicted)
    return Plan(
        pair, flipped, preshape_gap, contact_gap, squeeze_gap, segments, thresholds, predicted
    )


def _at_gap(problem: Problem, path: Sequence[tuple[float, ...]], gap_m: float) -> np.ndarray:
    """The path's configuration where the gap first reaches gap_m (linear between samples)."""
    gaps = [gap_of(problem, q) for q in path]
    for k in range(1, len(path)):
        if gaps[k] <= gap_m <= gaps[k - 1]:
            f = (gaps[k - 1] - gap_m) / (gaps[k - 1] - gaps[k])
            return np.asarray(path[k - 1]) + f * (np.asarray(path[k]) - np.asarray(path[k - 1]))
    return np.asarray(path[-1])


def predicted_torques(
    problem: Problem, contact_q: np.ndarray, target_q: np.ndarray, s: PlannerSettings
) -> tuple[tuple[float, ...], ...]:
    """tau = clip(kp (q_s - q_eq)), q_eq nearest q_s with each effector tip at its contact."""
    out = []
    contacts, targets = split(problem, contact_q), split(problem, target_q)
    for i, chain in enumerate(problem.arms):
        if i not in (0, len(problem.arms) - 1):
            out.append(tuple(0.0 for _ in range(chain.links)))
            continue
        held = tip_pose(chain, contacts[i])[:2]
        res = minimize(
            lambda q, t=targets[i]: float(np.sum((t - q) ** 2)),
            contacts[i],
            method="SLSQP",
            constraints=[
                {
                    "type": "eq",
                    "fun": lambda q, c=chain, h=held: np.array(tip_pose(c, q)[:2]) - np.array(h),
                }
            ],
            options={"maxiter": 200, "ftol": 1e-14},
        )
        tau = np.clip(s.kp_nm_per_rad * (targets[i] - res.x), -s.torque_limit_nm, s.torque_limit_nm)
        out.append(tuple(float(t) for t in tau))
    return tuple(out)


# -- JSON -----------------------------------------------------------------------------------------
def plan_to_json(plan: Plan, problem: Problem) -> dict[str, Any]:
    p = plan.pair
    return {
        "object_m": [list(v) for v in problem.obstacle],
        "contact_pair": {
            "kind": p.kind,
            "features": [list(f) for f in p.features],
            "contacts_m": [list(c) for c in p.contacts],
            "axis": list(p.axis),
            "separation_m": p.separation_m,
            "immobile": p.immobile,
            "cage_gap_m": [p.cage.low_m, p.cage.high_m] if p.cage else None,
            "first_arm_takes": "second" if plan.flipped else "first",
        },
        "preshape_gap_m": plan.preshape_gap_m,
        "contact_gap_m": plan.contact_gap_m,
        "squeeze_gap_m": plan.squeeze_gap_m,
        "segments": [
            {
                "name": seg.name,
                "phase": seg.phase,
                "duration_s": seg.duration_s,
                "joints_rad": [list(q) for q in seg.joints_rad],
            }
            for seg in plan.segments
        ],
        "thresholds_nm": [list(t) for t in plan.thresholds_nm],
        "predicted_torques_nm": [list(t) for t in plan.predicted_torques_nm],
    }

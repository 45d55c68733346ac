"""Kinematics of a planar serial chain of equal links from a fixed base (the whole-arm arms).

Joint k turns link k against the body before it; q = 0 continues straight on, positive
counter-clockwise (plant/ckbot/whole_arm.py's convention):

    phi_k = beta + q_0 + ... + q_k,   p_{k+1} = p_k + L (cos phi_k, sin phi_k)

The effector is the last link's tip; its arc opens along phi_{n-1}. Inverse kinematics of a
redundant chain is a small constrained least-squares problem (scipy SLSQP): stay near a
reference posture, put the tip at a pose, keep sample points of the links clear of obstacles.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from canbench.tools.planning.convex_polygon import Point, Polygon, edge

POSE_TOL = 1e-7  # an IK answer off its pose by more than this (m, rad) is no answer
LINK_SAMPLES = (0.0, 0.25, 0.5, 0.75, 1.0)  # fractions of a link checked against obstacles


@dataclass(frozen=True)
class Chain:
    base: Point
    base_angle_rad: float
    links: int
    link_m: float
    joint_limit_rad: float


def joint_points(chain: Chain, q: Sequence[float]) -> list[Point]:
    """p_0 (the base) .. p_n (the tip)."""
    x, y = chain.base
    heading = chain.base_angle_rad
    out = [(x, y)]
    for qk in q:
        heading += qk
        x += chain.link_m * math.cos(heading)
        y += chain.link_m * math.sin(heading)
        out.append((x, y))
    return out


def tip_pose(chain: Chain, q: Sequence[float]) -> tuple[float, float, float]:
    """(x, y, heading) of the tip."""
    x, y = joint_points(chain, q)[-1]
    return x, y, chain.base_angle_rad + float(sum(q))


def link_samples(chain: Chain, q: Sequence[float], upto: float = 1.0) -> list[Point]:
    """Points along every link (the last one only up to `upto` of its length)."""
    pts = joint_points(chain, q)
    out = []
    for k in range(len(pts) - 1):
        (ax, ay), (bx, by) = pts[k], pts[k + 1]
        last = k == len(pts) - 2
        for f in LINK_SAMPLES:
            f = f * upto if last else f
            out.append((ax + f * (bx - ax), ay + f * (by - ay)))
    return out


def signed_distance(polygon: Polygon, p: Point) -> float:
    """Distance from p to a convex polygon, negative inside (the deepest edge's depth)."""
    depths = []
    outside = math.inf
    for i in range(len(polygon)):
        (ax, ay), (bx, by) = edge(polygon, i)
        ex, ey = bx - ax, by - ay
        length = math.hypot(ex, ey)
        depths.append(((p[0] - ax) * ey - (p[1] - ay) * ex) / length)
        t = max(0.0, min(1.0, ((p[0] - ax) * ex + (p[1] - ay) * ey) / length**2))
        outside = min(outside, math.dist(p, (ax + t * ex, ay + t * ey)))
    deepest = max(depths)  # outward distances to the edge lines: all negative inside
    return deepest if deepest < 0 else outside


def signed_distances(polygon: Polygon, points: np.ndarray) -> np.ndarray:
    """signed_distance for an (m, 2) array of points at once."""
    verts = np.asarray(polygon)
    a, b = verts, np.roll(verts, -1, axis=0)
    e = b - a
    length = np.hypot(e[:, 0], e[:, 1])
    rel = points[:, None, :] - a[None, :, :]
    depth = (rel[..., 0] * e[:, 1] - rel[..., 1] * e[:, 0]) / length
    t = np.clip((rel[..., 0] * e[:, 0] + rel[..., 1] * e[:, 1]) / length**2, 0.0, 1.0)
    near = a[None] + t[..., None] * e[None]
    outside = np.min(np.hypot(*(points[:, None, :] - near).transpose(2, 0, 1)), axis=1)
    deepest = np.max(depth, axis=1)
    return np.where(deepest < 0, deepest, outside)


def segments_distances(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """For each point, its distance to the polyline (joint points p_0 .. p_n)."""
    a, b = polyline[:-1], polyline[1:]
    e = b - a
    rel = points[:, None, :] - a[None]
    t = np.clip((rel[..., 0] * e[:, 0] + rel[..., 1] * e[:, 1]) / np.sum(e * e, axis=1), 0, 1)
    d = points[:, None, :] - (a[None] + t[..., None] * e[None])
    return np.min(np.hypot(d[..., 0], d[..., 1]), axis=1)


def reachable(chain: Chain, pose: tuple[float, float, float]) -> bool:
    """The wrist (one link behind the tip) within the other links' reach of the base."""
    wrist = (pose[0] - chain.link_m * math.cos(pose[2]), pose[1] - chain.link_m * math.sin(pose[2]))
    return math.dist(wrist, chain.base) <= (chain.links - 1) * chain.link_m


def wrap(angle_rad: float) -> float:
    return math.remainder(angle_rad, 2.0 * math.pi)


def solve_ik(
    chain: Chain,
    pose: tuple[float, float, float],
    reference: Sequence[float],
    clearances: Callable[[np.ndarray], np.ndarray] | None = None,
    limit_margin_rad: float = 0.0,
    continuation: bool = False,
) -> np.ndarray | None:
    """The joint angles nearest `reference` that put the tip at pose, or None.

    min |q - q_ref|^2  s.t.  tip(q) = pose (heading mod 2 pi),  clearances(q) >= 0,
    |q_k| <= limit - margin. A failure of the solver, or an answer off the pose, is None.
    A continuation step (the reference one step back on a path) starts from the reference
    alone; otherwise uniform curls either way start the solver too (it stalls at a straight
    chain), and the answer nearest the reference wins.
    """
    ref = np.asarray(reference, dtype=float)
    bound = chain.joint_limit_rad - limit_margin_rad

    def pose_error(q: np.ndarray) -> np.ndarray:
        x, y, h = tip_pose(chain, q)
        return np.array([x - pose[0], y - pose[1], wrap(h - pose[2])])

    constraints = [{"type": "eq", "fun": pose_error}]
    if clearances is not None:
        constraints.append({"type": "ineq", "fun": clearances})
    best: np.ndarray | None = None
    starts = [np.clip(ref, -bound, bound)] if continuation else _starts(ref, bound)
    for start in starts:
        result = minimize(
            lambda q: float(np.sum((q - ref) ** 2)),
            start,
            jac=lambda q: 2.0 * (q - ref),
            method="SLSQP",
            bounds=[(-bound, bound)] * chain.links,
            constraints=constraints,
            options={"maxiter": 100, "ftol": 1e-10},
        )
        q = np.asarray(result.x)
        if np.max(np.abs(pose_error(q))) > POSE_TOL or np.max(np.abs(q)) > bound + 1e-9:
            continue
        if clearances is not None and np.min(clearances(q)) < -1e-6:
            continue
        if best is None or np.sum((q - ref) ** 2) < np.sum((best - ref) ** 2):
            best = q
    return best


def _starts(ref: np.ndarray, bound: float) -> list[np.ndarray]:
    starts = [np.clip(ref, -bound, bound)]
    for bend in (0.4, -0.4, 0.8, -0.8):
        starts.append(np.clip(ref + bend, -bound, bound))
    return starts

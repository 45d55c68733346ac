"""Restraint of a planar convex polygon by curved effectors (seed 001, s.3.1-3.3, fig. 7).

Effectors give frictionless, rigid, unilateral contacts. A circular effector is an arc of
radius r and half-aperture w (seen from its centre of curvature), concave toward the object:
its depth is d = r (1 - cos w), its rim half-width r sin w. A linear effector is a segment.

Immobility (Cor. 1, 2), worked out in the plane:
- Two arcs at a vertex pair (P, Q) whose support lines perpendicular to PQ touch only P and Q,
  contact normals along PQ, D = |PQ|. Both contacts forbid motion along PQ to first order, so
  the only first-order motions are a translation across PQ or a rotation about a point O on
  the line PQ, at a from P (toward Q). P stays in its pocket (the disc of radius r_P centred
  r_P beyond P toward Q) only if its circle about O lies inside that disc: 0 <= a <= r_P;
  likewise 0 <= D - a <= r_Q at Q. A translation leaves both discs (a line is flatter than a
  circle). So the pair is immobilised to second order iff no a exists:  r_P + r_Q < D
  (r < D / 2 for equal arcs, the paper's "radius less than 1/2 d(P, Q)").
- A line on edge E and an arc at the vertex P antipodal to E. The line leaves a slide along
  E and rotations about E's end points; a rotation about an end point A lifts P along the
  normal in proportion to P's offset from A along E, into the arc, unless the foot O of P on
  E is an end point. The slide leaves the arc's disc to second order. Immobilised iff O lies
  strictly inside E, for any finite radius (the paper's "radius can be arbitrary").

Cages (s.3.2, fig. 6a, b and 7a, b), the effectors free to move along their common axis eta
with the gap delta between them (between the rims of two arcs; between an arc's rim and the
line):
- arc-arc on (P, Q): caged iff P and Q are in the pockets, delta < D <= delta + d_P + d_Q, and
  the largest opening c(delta) < D, c the largest distance from a rim point of one arc to a
  point of the other; D cannot pass through an opening shorter than itself.
- line-arc on (P, E): with h the distance from P to E's line, r_c the distance from the foot O
  to E's nearer end and a = sqrt(h^2 + r_c^2) (the inscribed triangle's side, fig. 6b's cone):
  caged iff the apex is in the pocket (h <= delta + d), delta + d < a and delta < h; the line
  must reach r_c plus the arc's rim half-width either side of O.
Both cages stay cages as delta decreases down to contact (c grows with delta): they are
delta-squeezing cages, and Theorem 3 / Cor. 3 then give an equilibrium grasp for any squeeze
along eta that decreases delta monotonically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from canbench.tools.planning.antipodal import AntipodalPair, antipodal_pairs
from canbench.tools.planning.convex_polygon import Point, Polygon, contains, edge

PENETRATION_TOL_M = 1e-6  # an arc point deeper than this inside the object penetrates it
ARC_SAMPLES = 181  # points along an arc for the penetration check (0.7 deg apart at 60 deg)
BISECTION_TOL_M = 1e-7


class RestraintError(ValueError):
    """An effector the analysis cannot take (a radius not positive, an aperture out of range)."""


@dataclass(frozen=True)
class CircularEffector:
    radius_m: float
    half_angle_rad: float

    def __post_init__(self) -> None:
        if not self.radius_m > 0:
            raise RestraintError(f"arc radius must be positive, got {self.radius_m}")
        if not 0 < self.half_angle_rad < math.pi / 2:
            raise RestraintError("arc half-aperture must lie in (0, pi/2) rad")

    @property
    def depth_m(self) -> float:
        return self.radius_m * (1.0 - math.cos(self.half_angle_rad))

    @property
    def rim_half_width_m(self) -> float:
        return self.radius_m * math.sin(self.half_angle_rad)


def arc_points(
    effector: CircularEffector, deepest: Point, opening: Point, samples: int = ARC_SAMPLES
) -> list[Point]:
    """The arc whose deepest point is `deepest`, its pocket opening along the unit `opening`.

    centre of curvature C = deepest + r u;  points C - r (cos t u + sin t u_perp), |t| <= w
    """
    r, (ux, uy) = effector.radius_m, opening
    cx, cy = deepest[0] + r * ux, deepest[1] + r * uy
    ts = np.linspace(-effector.half_angle_rad, effector.half_angle_rad, samples)
    return [
        (
            cx - r * (math.cos(t) * ux - math.sin(t) * uy),
            cy - r * (math.cos(t) * uy + math.sin(t) * ux),
        )
        for t in ts
    ]


def arc_penetrates(polygon: Polygon, points: list[Point]) -> bool:
    """Some sampled arc point lies deeper than PENETRATION_TOL_M inside the polygon."""
    return any(contains(polygon, p, PENETRATION_TOL_M) for p in points)


# -- immobility ----------------------------------------------------------------------------------
def perpendicular_support_only_at(polygon: Polygon, i: int, j: int) -> bool:
    """The lines perpendicular to PQ through P and Q support the polygon and touch only P, Q."""
    p, q = polygon[i], polygon[j]
    dx, dy = q[0] - p[0], q[1] - p[1]
    length2 = dx * dx + dy * dy
    for k, v in enumerate(polygon):
        if k in (i, j):
            continue
        s = ((v[0] - p[0]) * dx + (v[1] - p[1]) * dy) / length2
        if not 1e-9 < s < 1.0 - 1e-9:
            return False
    return True


def arc_arc_immobile(distance_m: float, radius_p_m: float, radius_q_m: float) -> bool:
    """Second-order immobility of a vertex pair held by two arcs: r_P + r_Q < D."""
    return radius_p_m + radius_q_m < distance_m


def foot_fraction(polygon: Polygon, vertex: int, edge_index: int) -> float:
    """Where the perpendicular from the vertex meets the edge: 0 at its start, 1 at its end."""
    (ax, ay), (bx, by) = edge(polygon, edge_index)
    px, py = polygon[vertex]
    return ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / ((bx - ax) ** 2 + (by - ay) ** 2)


def line_arc_immobile(polygon: Polygon, vertex: int, edge_index: int) -> bool:
    """A line on the edge and an arc at the antipodal vertex: the foot strictly inside."""
    return 1e-9 < foot_fraction(polygon, vertex, edge_index) < 1.0 - 1e-9


# -- cages ---------------------------------------------------------------------------------------
def _farthest_on_arc(x: Point, centre: Point, radius_m: float, mid: Point, half: float) -> float:
    """max |x - y| over the arc of the circle (centre, r) within `half` of the direction `mid`."""
    ends = [
        (
            centre[0] + radius_m * (math.cos(s * half) * mid[0] - math.sin(s * half) * mid[1]),
            centre[1] + radius_m * (math.cos(s * half) * mid[1] + math.sin(s * half) * mid[0]),
        )
        for s in (-1.0, 1.0)
    ]
    best = max(math.dist(x, e) for e in ends)
    away = (centre[0] - x[0], centre[1] - x[1])
    norm = math.hypot(*away)
    if norm > 0:
        cos_off = (away[0] * mid[0] + away[1] * mid[1]) / norm
        if cos_off >= math.cos(half):  # the circle's farthest point from x lies on the arc
            best = max(best, norm + radius_m)
    return best


def arc_arc_opening_m(gap_m: float, first: CircularEffector, second: CircularEffector) -> float:
    """c(delta): the largest distance from a rim point of one arc to a point on the other.

    Frame: eta along +x, the first arc's rim chord at x = -delta/2, the second's at +delta/2.
    """
    c1 = (-gap_m / 2 - first.depth_m + first.radius_m, 0.0)
    c2 = (gap_m / 2 + second.depth_m - second.radius_m, 0.0)
    rims1 = [(-gap_m / 2, s * first.rim_half_width_m) for s in (-1.0, 1.0)]
    rims2 = [(gap_m / 2, s * second.rim_half_width_m) for s in (-1.0, 1.0)]
    out1 = max(
        _farthest_on_arc(x, c2, second.radius_m, (1.0, 0.0), second.half_angle_rad) for x in rims1
    )
    out2 = max(
        _farthest_on_arc(x, c1, first.radius_m, (-1.0, 0.0), first.half_angle_rad) for x in rims2
    )
    return max(out1, out2)


@dataclass(frozen=True)
class GapInterval:
    """Gaps delta (m) for which the pair cages the object: contact at low, caged below high."""

    low_m: float
    high_m: float

    @property
    def span_m(self) -> float:
        return self.high_m - self.low_m


def arc_arc_cage(
    distance_m: float, first: CircularEffector, second: CircularEffector
) -> GapInterval | None:
    """The gaps that cage a vertex pair D apart, or None (the arcs too deep or too wide)."""
    contact = distance_m - first.depth_m - second.depth_m
    if contact < 0 or arc_arc_opening_m(contact, first, second) >= distance_m:
        return None
    low, high = contact, distance_m  # delta < D puts both vertices past the rims
    if arc_arc_opening_m(high, first, second) >= distance_m:
        while high - low > BISECTION_TOL_M:
            mid = 0.5 * (low + high)
            if arc_arc_opening_m(mid, first, second) < distance_m:
                low = mid
            else:
                high = mid
    return GapInterval(contact, high)


def line_arc_cage(
    polygon: Polygon, vertex: int, edge_index: int, arc: CircularEffector, line_length_m: float
) -> GapInterval | None:
    """The gaps that cage with a line on the edge and the arc at the vertex, or None."""
    f = foot_fraction(polygon, vertex, edge_index)
    a_pt, b_pt = edge(polygon, edge_index)
    edge_m = math.dist(a_pt, b_pt)
    r_c = min(f, 1.0 - f) * edge_m
    p = polygon[vertex]
    foot = (a_pt[0] + f * (b_pt[0] - a_pt[0]), a_pt[1] + f * (b_pt[1] - a_pt[1]))
    h = math.dist(p, foot)
    slant = math.hypot(h, r_c)
    if r_c <= 0 or line_length_m / 2 < arc.rim_half_width_m + r_c:
        return None
    low = max(0.0, h - arc.depth_m)
    high = min(h, slant - arc.depth_m)
    return GapInterval(low, high) if high > low else None


# -- synthesis -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ContactPair:
    """Two effector contacts on the hull and what they restrain (s.3.3)."""

    kind: str  # "arc-arc" (Cor. 1, fig. 7a) or "line-arc" (Cor. 2, fig. 7b)
    features: tuple[tuple[str, int], tuple[str, int]]
    contacts: tuple[Point, Point]  # where each effector touches at the grasp
    axis: Point  # eta: unit vector from the first contact toward the second
    separation_m: float  # D (arc-arc) or h (line-arc) along eta
    immobile: bool
    cage: GapInterval | None
    clear: bool  # the effectors at the contacts do not cut the object elsewhere

    @property
    def usable(self) -> bool:
        return self.immobile and self.cage is not None and self.clear


def _arc_arc_pair(polygon: Polygon, i: int, j: int, arc: CircularEffector) -> ContactPair | None:
    if not perpendicular_support_only_at(polygon, i, j):
        return None
    p, q = polygon[i], polygon[j]
    distance = math.dist(p, q)
    u = ((q[0] - p[0]) / distance, (q[1] - p[1]) / distance)
    clear = not arc_penetrates(polygon, arc_points(arc, p, u)) and not arc_penetrates(
        polygon, arc_points(arc, q, (-u[0], -u[1]))
    )
    return ContactPair(
        kind="arc-arc",
        features=(("vertex", i), ("vertex", j)),
        contacts=(p, q),
        axis=u,
        separation_m=distance,
        immobile=arc_arc_immobile(distance, arc.radius_m, arc.radius_m),
        cage=arc_arc_cage(distance, arc, arc),
        clear=clear,
    )


def _line_arc_pair(
    polygon: Polygon, vertex: int, edge_index: int, arc: CircularEffector, line_length_m: float
) -> ContactPair:
    f = foot_fraction(polygon, vertex, edge_index)
    a_pt, b_pt = edge(polygon, edge_index)
    foot = (a_pt[0] + f * (b_pt[0] - a_pt[0]), a_pt[1] + f * (b_pt[1] - a_pt[1]))
    p = polygon[vertex]
    h = math.dist(p, foot)
    u = ((p[0] - foot[0]) / h, (p[1] - foot[1]) / h)
    clear = not arc_penetrates(polygon, arc_points(arc, p, (-u[0], -u[1])))
    return ContactPair(
        kind="line-arc",
        features=(("edge", edge_index), ("vertex", vertex)),
        contacts=(foot, p),
        axis=u,
        separation_m=h,
        immobile=line_arc_immobile(polygon, vertex, edge_index),
        cage=line_arc_cage(polygon, vertex, edge_index, arc, line_length_m),
        clear=clear,
    )


def synthesize_contact_pairs(
    polygon: Polygon, arc: CircularEffector, line_length_m: float | None = None
) -> list[ContactPair]:
    """Contact pairs from the hull's antipodal pairs, usable ones first, widest cage first.

    Vertex-vertex pairs give arc-arc pairs; vertex-edge pairs give line-arc pairs when a
    linear effector of line_length_m is on offer. Edge-edge pairs clamp but leave a slide
    (two parallel lines): no pair.
    """
    pairs: list[ContactPair] = []
    for ap in antipodal_pairs(polygon):
        pair = _from_antipodal(polygon, ap, arc, line_length_m)
        if pair is not None:
            pairs.append(pair)
    return sorted(pairs, key=lambda p: (not p.usable, -(p.cage.span_m if p.cage else 0.0)))


def _from_antipodal(
    polygon: Polygon, ap: AntipodalPair, arc: CircularEffector, line_length_m: float | None
) -> ContactPair | None:
    if ap.kind == "vv":
        return _arc_arc_pair(polygon, ap.first.index, ap.second.index, arc)
    if ap.kind == "ve" and line_length_m is not None:
        vertex, side = (ap.first, ap.second) if ap.first.kind == "vertex" else (ap.second, ap.first)
        return _line_arc_pair(polygon, vertex.index, side.index, arc, line_length_m)
    return None

"""Antipodal pairs of a convex polygon (seed 001, s.2): where two parallel support lines touch.

For a direction n the support line with outward normal n touches the polygon in a vertex, or
in an edge when n is that edge's outward normal; the line with normal -n touches the other
side. As n turns once round the circle the pair (support(n), support(-n)) runs through every
antipodal pair: at the breakpoints (the edges' normals and their negatives) one side is an
edge, and between them both are vertices. A pair is vertex-vertex, vertex-edge or edge-edge
(the planar reading of the paper's vertex-vertex, vertex-face and face-face pairs); the width
is attained at a vertex-edge or edge-edge pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from canbench.tools.planning.convex_polygon import Point, Polygon, outward_normal

PARALLEL_TOL_RAD = 1e-9  # normals closer than this are the same breakpoint (parallel edges)


@dataclass(frozen=True)
class Feature:
    kind: str  # "vertex" or "edge"
    index: int  # vertex i, or edge i from vertex i to vertex i + 1


@dataclass(frozen=True)
class AntipodalPair:
    first: Feature
    second: Feature
    direction: Point  # the outward normal of the support line at `first`

    @property
    def kind(self) -> str:
        """ "vv", "ve" or "ee" (a vertex-edge pair is "ve" whichever feature comes first)."""
        vertices = [self.first.kind, self.second.kind].count("vertex")
        return {2: "vv", 1: "ve", 0: "ee"}[vertices]


def _angle(p: Point) -> float:
    return math.atan2(p[1], p[0]) % (2.0 * math.pi)


def _support_feature(polygon: Polygon, direction_rad: float, edge_at: dict[float, int]) -> Feature:
    for angle, index in edge_at.items():
        if abs(math.remainder(angle - direction_rad, 2.0 * math.pi)) < PARALLEL_TOL_RAD:
            return Feature("edge", index)
    c, s = math.cos(direction_rad), math.sin(direction_rad)
    best = max(range(len(polygon)), key=lambda i: polygon[i][0] * c + polygon[i][1] * s)
    return Feature("vertex", best)


def antipodal_pairs(polygon: Polygon) -> list[AntipodalPair]:
    """Every antipodal pair of a counter-clockwise convex polygon, each once."""
    edge_at = {_angle(outward_normal(polygon, i)): i for i in range(len(polygon))}
    breaks = sorted(set(edge_at) | {(a + math.pi) % (2.0 * math.pi) for a in edge_at})
    merged: list[float] = []
    for a in breaks:
        if not merged or a - merged[-1] > PARALLEL_TOL_RAD:
            merged.append(a)
    if 2.0 * math.pi - merged[-1] + merged[0] <= PARALLEL_TOL_RAD:
        merged.pop()
    directions = []
    for k, a in enumerate(merged):
        following = merged[(k + 1) % len(merged)] + (2.0 * math.pi if k == len(merged) - 1 else 0)
        directions += [a, 0.5 * (a + following)]  # the breakpoint, then the open arc after it
    pairs: list[AntipodalPair] = []
    seen: set[frozenset[Feature]] = set()
    for a in directions:
        first = _support_feature(polygon, a, edge_at)
        second = _support_feature(polygon, a + math.pi, edge_at)
        key = frozenset((first, second))
        if key not in seen:
            seen.add(key)
            pairs.append(AntipodalPair(first, second, (math.cos(a), math.sin(a))))
    return pairs

"""Planar convex polygons for the whole-arm planner (seed 001, s.3.3): hull, width, diameter.

A polygon is a tuple of (x, y) vertices in metres, counter-clockwise, no three collinear.
Restraint is decided on the convex hull of an object (s.3.1: "the antipodal pairs of the
convex hull"), so every object the planner takes goes through `convex_hull` first.
"""

from __future__ import annotations

import math

import numpy as np

Point = tuple[float, float]
Polygon = tuple[Point, ...]

COLLINEAR_TOL = 1e-12  # |cross| below this (m^2) counts as collinear: dropped from the hull
OBJECT_KINDS = ("hexagon", "square", "triangle", "random")


class PolygonError(ValueError):
    """An object the planner cannot take (fewer than three hull vertices, a bad kind)."""


def cross(o: Point, a: Point, b: Point) -> float:
    """z of (a - o) x (b - o): positive when o, a, b turn counter-clockwise."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def convex_hull(points: list[Point] | Polygon) -> Polygon:
    """Andrew's monotone chain: the hull's vertices counter-clockwise, collinear ones dropped."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) < 3:
        raise PolygonError(f"an object needs at least 3 distinct vertices, got {len(pts)}")

    def half(seq: list[Point]) -> list[Point]:
        chain: list[Point] = []
        for p in seq:
            while len(chain) >= 2 and cross(chain[-2], chain[-1], p) <= COLLINEAR_TOL:
                chain.pop()
            chain.append(p)
        return chain

    lower, upper = half(pts), half(pts[::-1])
    hull = tuple(lower[:-1] + upper[:-1])
    if len(hull) < 3:
        raise PolygonError("the object's vertices are collinear: it has no area")
    return hull


def edge(polygon: Polygon, i: int) -> tuple[Point, Point]:
    """Edge i runs from vertex i to vertex i + 1."""
    return polygon[i], polygon[(i + 1) % len(polygon)]


def outward_normal(polygon: Polygon, i: int) -> Point:
    """Unit outward normal of edge i of a counter-clockwise polygon: (dy, -dx) / |d|."""
    (ax, ay), (bx, by) = edge(polygon, i)
    length = math.hypot(bx - ax, by - ay)
    return ((by - ay) / length, -(bx - ax) / length)


def support_value(polygon: Polygon, direction: Point) -> float:
    """h(n) = max_v v . n, the support function."""
    return max(x * direction[0] + y * direction[1] for x, y in polygon)


def width_m(polygon: Polygon) -> float:
    """The minimum distance between two parallel support lines (attained at an edge normal)."""
    return min(
        support_value(polygon, n) + support_value(polygon, (-n[0], -n[1]))
        for n in (outward_normal(polygon, i) for i in range(len(polygon)))
    )


def diameter_pair(polygon: Polygon) -> tuple[int, int]:
    """Indices of the two vertices farthest apart (the first such pair in index order)."""
    best, pair = -1.0, (0, 1)
    for i in range(len(polygon)):
        for j in range(i + 1, len(polygon)):
            d = math.dist(polygon[i], polygon[j])
            if d > best + 1e-12:
                best, pair = d, (i, j)
    return pair


def contains(polygon: Polygon, p: Point, margin_m: float = 0.0) -> bool:
    """p lies inside the polygon, deeper than margin_m from every edge line."""
    for i in range(len(polygon)):
        a, b = edge(polygon, i)
        if cross(a, b, p) / math.dist(a, b) <= margin_m:
            return False
    return True


def transformed(polygon: Polygon, x_m: float, y_m: float, angle_rad: float) -> Polygon:
    """The polygon rotated by angle_rad about the origin, then moved to (x_m, y_m)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return tuple((x_m + c * x - s * y, y_m + s * x + c * y) for x, y in polygon)


def regular_polygon(sides: int, circumradius_m: float) -> Polygon:
    """Vertices at angles 2 pi k / sides, the first on +x."""
    return tuple(
        (circumradius_m * math.cos(a), circumradius_m * math.sin(a))
        for a in (2.0 * math.pi * k / sides for k in range(sides))
    )


def random_convex_polygon(
    rng: np.random.Generator, circumradius_m: float, min_gap_rad: float = math.radians(60.0)
) -> Polygon:
    """A seeded random convex polygon: 4 or 5 points on the circumcircle, their hull.

    Points on a circle are all hull vertices. Angular gaps of at least min_gap_rad keep every
    vertex pointed enough for an arc of that full aperture to touch it alone (an edge leaving a
    vertex at gap g runs at g / 2 to the tangent; an arc of half-aperture w stays clear of it
    while 2 (g / 2) >= w): 60 degrees fits the arcs of plant/config/whole_arm.toml. At most
    150 degrees keeps the width away from zero.
    """
    count = int(rng.integers(4, 6))
    while True:
        angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, count))
        gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * math.pi]))
        if gaps.min() >= min_gap_rad and gaps.max() <= math.radians(150.0):
            break
    return convex_hull(
        [(circumradius_m * math.cos(a), circumradius_m * math.sin(a)) for a in angles]
    )


def named_object(kind: str, circumradius_m: float, rng: np.random.Generator) -> Polygon:
    """`--set object=hexagon|square|triangle|random`, centred on the origin."""
    if kind == "hexagon":
        return regular_polygon(6, circumradius_m)
    if kind == "square":
        return regular_polygon(4, circumradius_m)
    if kind == "triangle":
        return regular_polygon(3, circumradius_m)
    if kind == "random":
        return random_convex_polygon(rng, circumradius_m)
    raise PolygonError(f"object must be one of {', '.join(OBJECT_KINDS)}, not {kind!r}")

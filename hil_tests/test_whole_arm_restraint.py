"""Restraint analysis for whole-arm grasps (seed 001, s.2-3.3): antipodal pairs, immobility
with curved effectors, the fig. 7 cages, contact-pair synthesis; against cases worked by hand
and against a brute-force search for a free finite motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canbench.tools.planning.antipodal import antipodal_pairs
from canbench.tools.planning.convex_polygon import (
    PolygonError,
    convex_hull,
    diameter_pair,
    named_object,
    regular_polygon,
    width_m,
)
from canbench.tools.planning.curved_restraint import (
    CircularEffector,
    RestraintError,
    arc_arc_cage,
    arc_arc_immobile,
    arc_arc_opening_m,
    arc_penetrates,
    arc_points,
    foot_fraction,
    line_arc_cage,
    line_arc_immobile,
    perpendicular_support_only_at,
    synthesize_contact_pairs,
)

ARC = CircularEffector(0.035, math.radians(60.0))  # plant/config/whole_arm.toml's effector
# worked by hand below: edges e0 (0,0)-(4,0), e1 (4,0)-(3,2), e2 (3,2)-(0,3), e3 (0,3)-(0,0)
QUAD = tuple((0.02 * x, 0.02 * y) for x, y in [(0, 0), (4, 0), (3, 2), (0, 3)])


def pair_set(polygon):
    return {
        (p.kind, frozenset(((p.first.kind, p.first.index), (p.second.kind, p.second.index))))
        for p in antipodal_pairs(polygon)
    }


def test_hull_drops_interior_and_collinear_points() -> None:
    hull = convex_hull([(0, 0), (2, 0), (1, 0), (2, 2), (0, 2), (1, 1)])
    assert set(hull) == {(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)}
    with pytest.raises(PolygonError, match="collinear"):
        convex_hull([(0, 0), (1, 1), (2, 2)])


@pytest.mark.parametrize(
    ("sides", "vv", "ve", "ee"),
    [(3, 3, 3, 0), (4, 2, 0, 2), (6, 3, 0, 3)],
)
def test_antipodal_pairs_of_regular_polygons(sides: int, vv: int, ve: int, ee: int) -> None:
    """Triangle: each edge against its opposite vertex, and the three vertex pairs; even
    polygons: opposite edges are parallel (edge-edge) and opposite vertices pair up."""
    kinds = [p.kind for p in antipodal_pairs(regular_polygon(sides, 0.05))]
    assert (kinds.count("vv"), kinds.count("ve"), kinds.count("ee")) == (vv, ve, ee)


def test_antipodal_pairs_of_the_hand_worked_quadrilateral() -> None:
    v = lambda i: ("vertex", i)  # noqa: E731
    e = lambda i: ("edge", i)  # noqa: E731
    expected = {
        ("ve", frozenset(p)) for p in [(v(1), e(3)), (v(0), e(1)), (v(0), e(2)), (v(3), e(0))]
    }
    expected |= {
        ("vv", frozenset(p)) for p in [(v(0), v(1)), (v(0), v(2)), (v(0), v(3)), (v(1), v(3))]
    }
    assert pair_set(QUAD) == expected


def test_width_and_diameter() -> None:
    """Width: the smallest vertex-edge distance, v0 to e2's line, 9/sqrt(10) units; diameter:
    v1-v3, 5 units. Regular polygons: sqrt(3) R and 2 R for the hexagon, 1.5 R for a triangle."""
    assert width_m(QUAD) == pytest.approx(0.02 * 9 / math.sqrt(10))
    assert diameter_pair(QUAD) == (1, 3)
    assert width_m(regular_polygon(6, 0.05)) == pytest.approx(math.sqrt(3) * 0.05)
    assert width_m(regular_polygon(3, 0.05)) == pytest.approx(0.075)
    assert perpendicular_support_only_at(QUAD, 1, 3)
    assert not perpendicular_support_only_at(QUAD, 0, 1)  # v3 sits on the line at v0


@pytest.mark.parametrize("seed", range(5))
def test_width_is_the_smallest_caliper_distance(seed: int) -> None:
    polygon = named_object("random", 0.05, np.random.default_rng(seed))
    angles = np.linspace(0.0, math.pi, 20001)
    pts = np.array(polygon)
    spans = [np.ptp(pts @ np.array([math.cos(a), math.sin(a)])) for a in angles]
    assert min(spans) - 1e-5 <= width_m(polygon) <= min(spans)  # the grid only overestimates


# -- immobility: the closed forms against a search for a free finite motion ----------------------
def _rotate(p, centre, angle):
    c, s = math.cos(angle), math.sin(angle)
    x, y = p[0] - centre[0], p[1] - centre[1]
    return (centre[0] + c * x - s * y, centre[1] + s * x + c * y)


def _motions(points, step=0.0025, span=0.12):
    """Small rotations (both senses) about a grid of centres and the features, and translations."""
    eps = 2e-3
    grid = np.arange(-span, span + 1e-9, step)
    centres = [(float(x), float(y)) for x in grid for y in grid] + list(points)
    for c in centres:
        for sign in (-1.0, 1.0):
            yield lambda p, c=c, a=sign * eps: _rotate(p, c, a)
    for a in np.linspace(0.0, 2 * math.pi, 72, endpoint=False):
        d = (1e-4 * math.cos(a), 1e-4 * math.sin(a))
        yield lambda p, d=d: (p[0] + d[0], p[1] + d[1])


def _inside_arc_pocket(p, centre, radius, tol=1e-10):
    return math.dist(p, centre) <= radius + tol


def _free_two_arcs(p, q, r_p, r_q) -> bool:
    """Some small motion of the segment PQ keeps P and Q inside both arcs' discs."""
    d = math.dist(p, q)
    u = ((q[0] - p[0]) / d, (q[1] - p[1]) / d)
    c_p = (p[0] + r_p * u[0], p[1] + r_p * u[1])
    c_q = (q[0] - r_q * u[0], q[1] - r_q * u[1])
    return any(
        _inside_arc_pocket(m(p), c_p, r_p) and _inside_arc_pocket(m(q), c_q, r_q)
        for m in _motions([p, q, ((p[0] + q[0]) / 2, (p[1] + q[1]) / 2)])
    )


@pytest.mark.parametrize("radius_fraction", [0.3, 0.45, 0.55, 0.7])
def test_two_arcs_immobilise_a_vertex_pair_iff_their_radii_sum_below_its_length(
    radius_fraction: float,
) -> None:
    """Cor. 1 / the vertex-vertex grasp: r < d(P, Q) / 2."""
    p, q = (-0.05, 0.0), (0.05, 0.0)
    r = radius_fraction * 0.1
    assert arc_arc_immobile(0.1, r, r) == (radius_fraction < 0.5)
    assert _free_two_arcs(p, q, r, r) == (radius_fraction > 0.5)


def _free_line_arc(polygon, vertex, edge_index, radius) -> bool:
    f = foot_fraction(polygon, vertex, edge_index)
    a, b = polygon[edge_index], polygon[(edge_index + 1) % len(polygon)]
    foot = (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]))
    p = polygon[vertex]
    h = math.dist(p, foot)
    n = ((p[0] - foot[0]) / h, (p[1] - foot[1]) / h)  # from the line into the object
    centre = (p[0] - radius * n[0], p[1] - radius * n[1])

    def above_line(x):
        return (x[0] - foot[0]) * n[0] + (x[1] - foot[1]) * n[1] >= -1e-10

    return any(
        all(above_line(m(v)) for v in polygon) and _inside_arc_pocket(m(p), centre, radius)
        for m in _motions(list(polygon) + [foot])
    )


def test_a_line_and_an_arc_immobilise_iff_the_foot_is_inside_the_edge() -> None:
    """Cor. 2: v0 against e2 (foot at 0.7 of the edge) is immobile with any radius; v1 against
    e3 (foot at e3's end, v0) turns about v1 itself."""
    assert foot_fraction(QUAD, 0, 2) == pytest.approx(0.7)
    assert foot_fraction(QUAD, 1, 3) == pytest.approx(1.0)
    assert line_arc_immobile(QUAD, 0, 2) and not line_arc_immobile(QUAD, 1, 3)
    for radius in (0.01, 0.035, 0.5):
        assert not _free_line_arc(QUAD, 0, 2, radius)
        assert _free_line_arc(QUAD, 1, 3, radius)


# -- cages ---------------------------------------------------------------------------------------
def test_opening_and_cage_of_the_plants_arcs_worked_by_hand() -> None:
    """r = 35 mm, w = 60 deg: depth 17.5 mm, rim half-width 30.31 mm. At contact on D = 100 mm
    the rims are 65 mm apart; the widest opening runs from one rim through the other arc's
    centre (15 mm, 0): 56.35 + 35 = 91.35 mm < D, caged. c(delta) = D where
    (delta - 17.5)^2 + 30.31^2 = 65^2: delta = 75.0 mm."""
    assert ARC.depth_m == pytest.approx(0.0175)
    assert arc_arc_opening_m(0.065, ARC, ARC) == pytest.approx(0.09135, abs=2e-5)
    cage = arc_arc_cage(0.1, ARC, ARC)
    assert cage is not None
    assert cage.low_m == pytest.approx(0.065, abs=1e-6)
    assert cage.high_m == pytest.approx(0.0750, abs=1e-5)
    gaps = np.linspace(0.03, 0.1, 50)
    assert np.all(np.diff([arc_arc_opening_m(g, ARC, ARC) for g in gaps]) > 0)  # squeezing cage


def test_no_cage_when_the_arcs_are_too_wide_or_too_deep() -> None:
    """A 20 mm segment: two arcs of depth 17.5 mm overlap before they reach it; shallow wide
    arcs (r = 0.2 m, 20 deg) open 137 mm wide at contact, more than D = 0.1 m."""
    assert arc_arc_cage(0.02, ARC, ARC) is None
    wide = CircularEffector(0.2, math.radians(20.0))
    assert arc_arc_cage(0.1, wide, wide) is None


def test_line_arc_cage_worked_by_hand() -> None:
    """v0 against e2: h = 56.92 mm, r_c = 0.3 |e2| = 18.97 mm, a = 60 mm (= |v0 v3|). Caged for
    h - d = 39.42 mm <= delta < min(h, a - d) = 42.5 mm, with a line at least
    2 (30.31 + 18.97) = 98.6 mm long."""
    assert line_arc_cage(QUAD, 0, 2, ARC, 0.08) is None
    cage = line_arc_cage(QUAD, 0, 2, ARC, 0.1)
    assert cage is not None
    assert cage.low_m == pytest.approx(0.05692 - 0.0175, abs=1e-5)
    assert cage.high_m == pytest.approx(0.0425, abs=1e-5)


def test_arc_clearance_depends_on_the_vertex_angle() -> None:
    """A hexagon's edges leave a vertex at 30 deg to its support line: an arc of half-aperture
    w stays clear while 2 * 30 >= w (the tangent-chord angle)."""
    hexagon = regular_polygon(6, 0.05)
    for half_deg, clear in ((50.0, True), (60.0, True), (70.0, False)):
        arc = CircularEffector(0.035, math.radians(half_deg))
        assert arc_penetrates(hexagon, arc_points(arc, hexagon[0], (-1.0, 0.0))) != clear


def test_effector_parameters_are_checked() -> None:
    with pytest.raises(RestraintError):
        CircularEffector(0.0, 1.0)
    with pytest.raises(RestraintError):
        CircularEffector(0.03, 2.0)


# -- synthesis -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["hexagon", "square", "triangle"])
def test_synthesis_picks_a_usable_diameter_pair(kind: str) -> None:
    polygon = named_object(kind, 0.05, np.random.default_rng(0))
    best = synthesize_contact_pairs(polygon, ARC)[0]
    assert best.usable and best.kind == "arc-arc"
    i, j = diameter_pair(polygon)
    assert best.separation_m == pytest.approx(math.dist(polygon[i], polygon[j]))


def test_synthesis_offers_line_arc_pairs_with_a_line() -> None:
    """The plant's 60-degree arc cuts v0's edges (they leave v0 at 18.4 deg to the support
    line, 2 * 18.4 < 60); a 30-degree arc fits, and an 80 mm link reaches 2 (17.5 + 18.97) mm."""
    wide = {p.features: p for p in synthesize_contact_pairs(QUAD, ARC, line_length_m=0.1)}
    assert not wide[(("edge", 2), ("vertex", 0))].clear
    narrow = CircularEffector(0.035, math.radians(30.0))
    pairs = synthesize_contact_pairs(QUAD, narrow, line_length_m=0.08)
    line_arc = {p.features for p in pairs if p.kind == "line-arc" and p.usable}
    # v0 on e1 too: foot at 0.8 of e1, h = 71.55 mm, cage from h - d = 66.86 mm to
    # a - d = |v0 v2| - d = 67.42 mm (a pair that does not determine the width, still a cage)
    assert line_arc == {(("edge", 2), ("vertex", 0)), (("edge", 1), ("vertex", 0))}
    e1 = next(p for p in pairs if p.features == (("edge", 1), ("vertex", 0)))
    assert (e1.cage.low_m, e1.cage.high_m) == pytest.approx((0.06686, 0.06742), abs=1e-5)
    assert all(p.kind == "arc-arc" for p in synthesize_contact_pairs(QUAD, ARC))

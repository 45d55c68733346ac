"""Grasp synthesis for edge-rolling (seed 000, section V): the secure set and the phi bound.

A grasp is (h, theta, phi) on a right circular cylinder of radius r (s.V, fig. 4(b)):
h the distance from the bottom face to the effector, theta the angle between the ground and
the object's axis, phi the angular position of the contacts on the base circle, measured about
the axis from the ground contact G to contact A (B is antipodal to A as seen along the axis).

Frame (object): origin at the centre of the bottom face, e_z along the axis, e_x toward G, the
lowest point of the bottom rim; the ground's upward normal is n = sin(theta) e_z - cos(theta) e_x.

Contacts (s.IV-B, fig. 4(a)). A at station h, B at station h + d (d fixed by the rigid effector;
the paper prints d = 0.14 m but not its definition: read here as the axial spacing of the two
contacts, antipodal "as seen in the direction of the axis", an interpretation):
    p_A = r e_A + h e_z,  p_B = -r e_A + (h + d) e_z,  e_A = cos(phi) e_x + sin(phi) e_y
Each exerts a planar wrench cone in the plane perpendicular to the axis, of aperture psi,
spanned by the unit forces  cos(psi/2) n_in +- sin(psi/2) t  (n_in toward the axis, t the
tangent): no friction enters (s.V-A). G exerts a friction cone of half-angle atan(mu_G) about n,
linearised as a pyramid of `friction_edges` edges.

Secure (s.V-A): force-direction closure except along the axis, and torque closure. Each unit
force f at p gives the wrench (f, p x f); the axial force row is dropped (the grasp is not
meant to hold the object along its axis: it slides there). With the 5 x m matrix F of these
wrenches, the grasp is secure iff rank F = 5 and the linear programme
    find k:  F k = 0,  k_i >= 1
is feasible (Lynch and Park, Modern Robotics, s.12.1: a strictly positive null combination
means the columns positively span R^5, so every wrench, gravity and any disturbance included,
is resisted).

Rolling (s.V-B, fig. 6): planar, in the bottom face, unit length = r, G at (0, -1). Rolling
clockwise about G, the object spins inside the effector; A and B slide and exert forces on the
edge of their friction cones that opposes the spin, w = n_in + mu t (unit-normal scaled). The
dynamic load f is parallel to the ground along the tangent at the top, (1, 0) at (0, 1). The
desired contact mode exists iff
    g_1 e_1 + g_2 e_2 + a w_A + b w_B = f,   g, a, b >= 0
(wrenches (f_x, f_y, moment about G); e_1, e_2 the edges of G's friction cone): fig. 6's
w_ext in pos({f, -w_A, -w_B}). Its moment row alone needs w_B's moment about G to have f's
sign: mu_B (1 + cos phi) - sin phi < 0, i.e.  phi > phi_lb = 2 atan(mu_B)  (22.62 deg at 0.2).
phi < 0 rolls the other way (counter-clockwise), with the mirrored bound; A's friction sets
the bound when the roles of the contacts swap (|phi| > 90 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

AXIAL_FORCE_ROW = 2  # f_z in (f_x, f_y, f_z, tau_x, tau_y, tau_z)
WRENCH_DIM = 5  # the secure set's closure space: the wrench without its axial force


class GraspProblemError(ValueError):
    """An impossible planning problem (a negative radius, a friction coefficient below zero)."""


@dataclass(frozen=True)
class EdgeRollProblem:
    radius_m: float
    d_m: float
    mu_a: float
    mu_b: float
    mu_ground: float
    aperture_rad: float
    friction_edges: int = 8

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and self.d_m >= 0):
            raise GraspProblemError("radius must be positive and d not negative")
        if min(self.mu_a, self.mu_b, self.mu_ground) < 0:
            raise GraspProblemError("friction coefficients must not be negative")
        if not 0 < self.aperture_rad < math.pi:
            raise GraspProblemError("the wrench cones' aperture must lie in (0, pi) rad")
        if self.friction_edges < 3:
            raise GraspProblemError("the friction pyramid needs at least 3 edges")


@dataclass(frozen=True)
class Grasp:
    h_m: float
    theta_rad: float
    phi_rad: float


class LpOutcome:
    """What the LP said: `feasible`, and the solver's status line when it was not."""

    def __init__(self, feasible: bool, status: str) -> None:
        self.feasible = feasible
        self.status = status


Vec = tuple[float, float, float]


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit_wrench(point: Vec, force: Vec) -> list[float]:
    """(f, p x f) of the unit force along `force` at `point` (plain floats: np.cross is slow)."""
    norm = math.sqrt(force[0] ** 2 + force[1] ** 2 + force[2] ** 2)
    unit = (force[0] / norm, force[1] / norm, force[2] / norm)
    return [*unit, *_cross(point, unit)]


def effector_wrenches(problem: EdgeRollProblem, grasp: Grasp) -> list[list[float]]:
    """The two edges of each planar wrench cone at A and B (s.IV-B)."""
    c, s = math.cos(grasp.phi_rad), math.sin(grasp.phi_rad)
    ch, sh = math.cos(problem.aperture_rad / 2.0), math.sin(problem.aperture_rad / 2.0)
    wrenches = []
    for sign_r, station_m in ((1.0, grasp.h_m), (-1.0, grasp.h_m + problem.d_m)):
        radial = (sign_r * c, sign_r * s, 0.0)
        tangent = (-radial[1], radial[0], 0.0)  # e_z x radial
        point = (problem.radius_m * radial[0], problem.radius_m * radial[1], station_m)
        for sign_t in (1.0, -1.0):
            force = (
                -ch * radial[0] + sign_t * sh * tangent[0],
                -ch * radial[1] + sign_t * sh * tangent[1],
                0.0,
            )
            wrenches.append(_unit_wrench(point, force))
    return wrenches


def ground_wrenches(problem: EdgeRollProblem, grasp: Grasp) -> list[list[float]]:
    """The edges of G's friction pyramid: n + mu_G (cos b t1 + sin b t2)."""
    st, ct = math.sin(grasp.theta_rad), math.cos(grasp.theta_rad)
    up = (-ct, 0.0, st)  # sin(theta) e_z - cos(theta) e_x
    t1 = (st, 0.0, ct)  # up x e_y, a unit vector in the ground plane
    t2 = _cross(up, t1)
    point = (problem.radius_m, 0.0, 0.0)
    wrenches = []
    for k in range(problem.friction_edges):
        b = 2.0 * math.pi * k / problem.friction_edges
        cb, sb = problem.mu_ground * math.cos(b), problem.mu_ground * math.sin(b)
        force = (
            up[0] + cb * t1[0] + sb * t2[0],
            up[1] + cb * t1[1] + sb * t2[1],
            up[2] + cb * t1[2] + sb * t2[2],
        )
        wrenches.append(_unit_wrench(point, force))
    return wrenches


def closure_matrix(problem: EdgeRollProblem, grasp: Grasp) -> np.ndarray:
    """F: one column per unit contact wrench, the axial force row removed (5 x m)."""
    columns = effector_wrenches(problem, grasp) + ground_wrenches(problem, grasp)
    return np.delete(np.array(columns).T, AXIAL_FORCE_ROW, axis=0)


def positive_span(matrix: np.ndarray) -> LpOutcome:
    """Do the columns positively span the row space R^n? rank n, and F k = 0 with k >= 1."""
    rows, columns = matrix.shape
    if np.linalg.matrix_rank(matrix) < rows:  # SVD: a few tens of microseconds at 5 x 12
        return LpOutcome(False, "rank deficient: the contact wrenches span too few directions")
    result = linprog(
        np.ones(columns),
        A_eq=matrix,
        b_eq=np.zeros(rows),
        bounds=[(1.0, None)] * columns,
        method="highs",
    )
    return LpOutcome(result.status == 0, str(result.message))


def is_secure(problem: EdgeRollProblem, grasp: Grasp) -> bool:
    """Section V-A: force-direction closure but along the axis, and torque closure."""
    return positive_span(closure_matrix(problem, grasp)).feasible


# -- rolling (s.V-B) ---------------------------------------------------------------------------
def _planar(point: np.ndarray, force: np.ndarray, about: np.ndarray) -> list[float]:
    arm = point - about
    return [float(force[0]), float(force[1]), float(arm[0] * force[1] - arm[1] * force[0])]


def rolling_lp(problem: EdgeRollProblem, phi_rad: float, clockwise: bool) -> LpOutcome:
    """Fig. 6: can w_G, w_A, w_B on their cone edges combine into the dynamic load f?"""
    spin = 1.0 if clockwise else -1.0  # friction on the object along +t when it rolls clockwise
    ground = np.array([0.0, -1.0])
    contact_a = np.array([math.sin(phi_rad), -math.cos(phi_rad)])
    columns = []
    for mu, point in ((problem.mu_a, contact_a), (problem.mu_b, -contact_a)):
        inward = -point
        tangent = np.array([-point[1], point[0]])
        columns.append(_planar(point, inward + spin * mu * tangent, ground))
    for sign in (1.0, -1.0):
        columns.append(_planar(ground, np.array([sign * problem.mu_ground, 1.0]), ground))
    load = _planar(np.array([0.0, 1.0]), np.array([spin, 0.0]), ground)
    result = linprog(
        np.ones(len(columns)),
        A_eq=np.array(columns).T,
        b_eq=load,
        bounds=[(0.0, None)] * len(columns),
        method="highs",
    )
    return LpOutcome(result.status == 0, str(result.message))


def rolling_direction(problem: EdgeRollProblem, phi_rad: float) -> str | None:
    """'clockwise', 'counter-clockwise' or None: which way the grasp can edge-roll."""
    if rolling_lp(problem, phi_rad, clockwise=True).feasible:
        return "clockwise"
    if rolling_lp(problem, phi_rad, clockwise=False).feasible:
        return "counter-clockwise"
    return None


def phi_lower_bound_rad(problem: EdgeRollProblem, tol_rad: float = 1e-6) -> float:
    """The smallest phi in (0, pi/2) that rolls clockwise, found on the LP by bisection.

    The LP's answer; 2 atan(mu_B) is the closed form (module docstring). Raises if no phi in
    (0, pi/2) rolls (a sticky effector on slippery ground, s.V-C).
    """
    step = math.radians(0.5)
    high = next(
        (k * step for k in range(1, 180) if rolling_lp(problem, k * step, True).feasible), None
    )
    if high is None:
        raise GraspProblemError("no phi in (0, 90) deg rolls: sticky effector, slippery ground")
    low = high - step
    while high - low > tol_rad:
        mid = 0.5 * (low + high)
        if rolling_lp(problem, mid, True).feasible:
            high = mid
        else:
            low = mid
    return high


def phi_rolling_upper_rad(problem: EdgeRollProblem, phi_lb_rad: float) -> float:
    """The largest phi above phi_lb that still rolls clockwise (G's cone caps it, fig. 6)."""
    step = math.radians(0.25)
    phi = phi_lb_rad
    while phi + step < math.pi / 2 and rolling_lp(problem, phi + step, True).feasible:
        phi += step
    return phi

"""The secure set over (h, theta, phi) and the grasp to choose from it (seed 000, s.V-A, V-C).

phi_ub(h, theta) is the largest |phi| of a secure grasp at (h, theta), scanned on a grid (the
secure phi form one interval about 0, fig. 5(c)); a grasp is feasible when it is secure and
can roll, phi_lb <= |phi| <= phi_ub. The strategy of s.V-C: find phi_lb; choose h and theta
with phi_ub > phi_lb; choose phi between them. Here: the (h, theta) of the grid with the widest
window [phi_lb, min(phi_ub, phi_roll)], ties to the middle of their theta and h ranges (margin
to the set's edges), and phi in the window's middle. The h band a bench keeps is the interval
of h around h0 in which the chosen (theta, phi) stays secure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from canbench.tools.planning.edge_roll_grasp import (
    EdgeRollProblem,
    Grasp,
    GraspProblemError,
    is_secure,
    phi_lower_bound_rad,
    phi_rolling_upper_rad,
)


@dataclass(frozen=True)
class Recommendation:
    grasp: Grasp
    phi_lb_rad: float
    phi_roll_max_rad: float
    phi_max_rad: float  # top of the phi window: min(secure phi_ub, rolling cap)
    h_band_m: tuple[float, float]


def phi_upper_bound_rad(
    problem: EdgeRollProblem,
    h_m: float,
    theta_rad: float,
    tol_rad: float = 1e-3,
    phi_floor_rad: float = 0.0,
) -> float | None:
    """Largest secure |phi| at (h, theta), by bisection; None if phi_floor_rad is not secure.

    Bisection assumes the secure phi form one interval about 0 (fig. 5(c), and every scan of
    this LP so far); hil_tests/test_edge_roll_planner.py checks it against a 1-degree scan.
    A planner that only needs phi_ub above phi_lb passes phi_floor_rad = phi_lb: one LP says no.
    """
    if not is_secure(problem, Grasp(h_m, theta_rad, phi_floor_rad)):
        return None
    if is_secure(problem, Grasp(h_m, theta_rad, math.pi / 2)):
        return math.pi / 2
    low, high = phi_floor_rad, math.pi / 2
    while high - low > tol_rad:
        mid = 0.5 * (low + high)
        if is_secure(problem, Grasp(h_m, theta_rad, mid)):
            low = mid
        else:
            high = mid
    return low


def h_band_m(
    problem: EdgeRollProblem, grasp: Grasp, h_limits_m: tuple[float, float], tol_m: float = 1e-4
) -> tuple[float, float]:
    """The interval of h around grasp.h_m (within h_limits_m) where (h, theta, phi) is secure.

    Each edge by bisection between h0 and the limit (one interval, as phi_upper_bound_rad).
    """
    if not is_secure(problem, grasp):
        raise GraspProblemError("the grasp is not secure: it has no band")
    return (
        _edge(problem, grasp, grasp.h_m, h_limits_m[0], tol_m),
        _edge(problem, grasp, grasp.h_m, h_limits_m[1], tol_m),
    )


def _edge(problem: EdgeRollProblem, grasp: Grasp, inside: float, limit: float, tol: float) -> float:
    if is_secure(problem, _at(grasp, limit)):
        return limit
    outside = limit
    while abs(outside - inside) > tol:
        mid = 0.5 * (inside + outside)
        if is_secure(problem, _at(grasp, mid)):
            inside = mid
        else:
            outside = mid
    return inside


def _at(grasp: Grasp, h_m: float) -> Grasp:
    return Grasp(h_m, grasp.theta_rad, grasp.phi_rad)


def recommend(
    problem: EdgeRollProblem,
    hs_m: np.ndarray,
    thetas_rad: np.ndarray,
    h_limits_m: tuple[float, float],
) -> Recommendation | None:
    """S.V-C's strategy on the grid; None when no grid point is both secure and rollable."""
    phi_lb = phi_lower_bound_rad(problem)
    phi_roll = phi_rolling_upper_rad(problem, phi_lb)
    windows: dict[tuple[float, float], float] = {}
    for h in hs_m:
        for theta in thetas_rad:
            phi_ub = phi_upper_bound_rad(problem, float(h), float(theta), phi_floor_rad=phi_lb)
            if phi_ub is not None and phi_ub > phi_lb:
                windows[(float(h), float(theta))] = min(phi_ub, phi_roll)
    if not windows:
        return None
    widest = max(windows.values())
    tied = sorted(key for key, top in windows.items() if top >= widest - 1e-9)
    thetas = sorted({t for _, t in tied})
    theta = thetas[len(thetas) // 2]  # the middle of the widest window's theta range
    heights = [h for h, t in tied if t == theta]
    h0 = heights[len(heights) // 2]  # and of its h range: margin on either side
    grasp = Grasp(h0, theta, 0.5 * (phi_lb + widest))
    band = h_band_m(problem, grasp, h_limits_m)
    return Recommendation(grasp, phi_lb, phi_roll, windows[(h0, theta)], band)

"""The edge-roll bench's grasp from the planner: h0, theta, phi and the sets the plant checks.

The plant (compiled, on the hot path) gets plain numbers; this host-side module runs the LPs
once per parameter set (cached) and hands them over. Firmware gets h0 the same way, through
its config: the bench writes the planned h0 into the steering controller's parameters.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from canbench.plant.ckbot.edge_roll import EdgeRollParams, RollingGrasp
from canbench.tools.planning.edge_roll_grasp import (
    EdgeRollProblem,
    Grasp,
    GraspProblemError,
    is_secure,
    phi_lower_bound_rad,
    phi_rolling_upper_rad,
)
from canbench.tools.planning.edge_roll_secure import h_band_m, recommend

H_STEP_M = 0.02
THETA_GRID_RAD = tuple(math.radians(t) for t in range(30, 86, 5))


def planning_problem(params: EdgeRollParams) -> EdgeRollProblem:
    e = params.effector
    return EdgeRollProblem(
        radius_m=params.object.radius_m,
        d_m=e.contact_spacing_m,
        mu_a=e.mu_a,
        mu_b=e.mu_b,
        mu_ground=e.mu_ground,
        aperture_rad=e.aperture_rad,
    )


def h_limits_m(params: EdgeRollParams) -> tuple[float, float]:
    """A stays on the object (h >= 0) and B below its top face (h + d <= length)."""
    return 0.0, params.object.length_m - params.effector.contact_spacing_m


@lru_cache(maxsize=16)
def _recommended(problem: EdgeRollProblem, h_top_m: float) -> Grasp:
    hs = np.arange(H_STEP_M, h_top_m + 1e-9, H_STEP_M)
    plan = recommend(problem, hs, np.array(THETA_GRID_RAD), (0.0, h_top_m))
    if plan is None:
        raise GraspProblemError("the planner finds no grasp both secure and rollable")
    return plan.grasp


def planned_grasp(
    params: EdgeRollParams,
    phi_rad: float | None = None,
    theta_rad: float | None = None,
    h0_m: float | None = None,
) -> RollingGrasp:
    """The planner's recommended grasp (s.V-C), or the one given, with its secure band."""
    problem = planning_problem(params)
    limits = h_limits_m(params)
    chosen = _recommended(problem, limits[1])
    grasp = Grasp(
        chosen.h_m if h0_m is None else h0_m,
        chosen.theta_rad if theta_rad is None else theta_rad,
        chosen.phi_rad if phi_rad is None else phi_rad,
    )
    phi_lb = phi_lower_bound_rad(problem)
    secure = is_secure(problem, grasp)
    band = h_band_m(problem, grasp, limits) if secure else (grasp.h_m, grasp.h_m)
    return RollingGrasp(
        h0_m=grasp.h_m,
        theta_rad=grasp.theta_rad,
        phi_rad=grasp.phi_rad,
        secure=secure,
        h_min_m=band[0],
        h_max_m=band[1],
        phi_lb_rad=phi_lb,
        phi_roll_rad=phi_rolling_upper_rad(problem, phi_lb),
    )

"""Fig. 5 of seed 000 for a plan: the secure grasps as a point cloud in (h, theta, phi)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from canbench.tools.planning.edge_roll_grasp import EdgeRollProblem, Grasp, is_secure
from canbench.tools.planning.edge_roll_secure import Recommendation

H_RANGE_M = (0.0, 0.2)
THETA_RANGE_DEG = (20.0, 89.0)
PHI_RANGE_DEG = (-90.0, 90.0)


def sample_grasps(
    problem: EdgeRollProblem, samples: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(points, secure mask): grasps drawn uniformly in the ranges, as s.V-A samples them."""
    rng = np.random.default_rng(seed)
    points = np.column_stack(
        [
            rng.uniform(*H_RANGE_M, samples),
            rng.uniform(*THETA_RANGE_DEG, samples),
            rng.uniform(*PHI_RANGE_DEG, samples),
        ]
    )
    secure = np.array(
        [is_secure(problem, Grasp(h, math.radians(t), math.radians(p))) for h, t, p in points]
    )
    return points, secure


def plot_secure_set(
    problem: EdgeRollProblem, plan: Recommendation | None, path: Path, samples: int, seed: int
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points, secure = sample_grasps(problem, samples, seed)
    good = points[secure]
    fig = plt.figure(figsize=(14, 4.4), constrained_layout=True)
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.scatter(good[:, 0], good[:, 1], good[:, 2], s=4)
    ax3.set_xlabel("h [m]")
    ax3.set_ylabel("theta [deg]")
    ax3.set_zlabel("phi [deg]", labelpad=-2)
    ax3.set_title(f"(a) secure grasps: {len(good)} of {samples} sampled", fontsize=10)
    ax_ht = fig.add_subplot(1, 3, 2)
    ax_ht.scatter(points[~secure, 0], points[~secure, 1], s=3, color="0.85", label="not secure")
    ax_ht.scatter(good[:, 0], good[:, 1], s=4, label="secure")
    ax_ht.set_xlabel("h [m]")
    ax_ht.set_ylabel("theta [deg]")
    ax_ht.set_title("(b) projected onto the h-theta plane", fontsize=10)
    ax_hp = fig.add_subplot(1, 3, 3)
    ax_hp.scatter(good[:, 0], good[:, 2], s=4, label="secure")
    phi_lb = math.degrees(2 * math.atan(problem.mu_b))
    for sign in (1, -1):
        ax_hp.axhline(sign * phi_lb, color="r", ls=":", lw=1)
    ax_hp.set_xlabel("h [m]")
    ax_hp.set_ylabel("phi [deg]")
    ax_hp.set_title(f"(c) onto h-phi; dotted: rolling bound +-{phi_lb:.2f} deg", fontsize=10)
    if plan is not None:
        g = plan.grasp
        ax_ht.plot([g.h_m], [math.degrees(g.theta_rad)], "r*", ms=12, label="recommended")
        ax_hp.plot([g.h_m], [math.degrees(g.phi_rad)], "r*", ms=12, label="recommended")
    for ax in (ax_ht, ax_hp):
        ax.set_xlim(*H_RANGE_M)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(
        f"r = {problem.radius_m} m, d = {problem.d_m} m, mu_G = {problem.mu_ground}, "
        f"mu_A = {problem.mu_a}, mu_B = {problem.mu_b}, aperture {problem.aperture_rad:.3g} rad"
        + ("" if plan is not None else ": no grasp both secure and rollable (LP infeasible)"),
        fontsize=10,
    )
    fig.savefig(path, dpi=100)
    plt.close(fig)

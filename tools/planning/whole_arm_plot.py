"""The whole-arm plan drawn (top view): object, contact pair and eta, the arms at the initial,
approach, preshape (cage) and squeeze configurations, the effector paths, and the planned gap."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from canbench.tools.planning.curved_restraint import arc_points
from canbench.tools.planning.planar_chain import joint_points, tip_pose
from canbench.tools.planning.whole_arm_plan import Plan, Problem, gap_of, split

STAGES = (("initial", "0.75"), ("approach", "tab:blue"), ("preshape", "tab:green"))


def _draw_arms(ax, problem: Problem, q_all, colour: str, label: str) -> None:
    qs = split(problem, q_all)
    for i, (chain, q) in enumerate(zip(problem.arms, qs, strict=True)):
        pts = np.array(joint_points(chain, q))
        ax.plot(
            pts[:, 0] * 1000,
            pts[:, 1] * 1000,
            "-o",
            color=colour,
            ms=3,
            lw=2,
            label=label if i == 0 else None,
        )
        x, y, h = tip_pose(chain, q)
        arc = np.array(arc_points(problem.effector, (x, y), (math.cos(h), math.sin(h)), 30))
        ax.plot(arc[:, 0] * 1000, arc[:, 1] * 1000, color=colour, lw=1.5)


def plot_plan(problem: Problem, plan: Plan, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as PolygonPatch

    fig, (ax, ax_g) = plt.subplots(1, 2, figsize=(12, 5.2), constrained_layout=True)
    ax.add_patch(
        PolygonPatch(np.array(problem.obstacle) * 1000, closed=True, color="tab:red", alpha=0.35)
    )
    (px, py), (qx, qy) = plan.pair.contacts
    ax.plot([px * 1000, qx * 1000], [py * 1000, qy * 1000], "r--", lw=1, label="contact pair, eta")
    configs = (plan.segments[0].joints_rad[0], plan.segments[0].joints_rad[-1], plan.preshape_rad)
    for (label, colour), q in zip(STAGES, configs, strict=True):
        _draw_arms(ax, problem, q, colour, label)
    _draw_arms(ax, problem, plan.squeeze_rad, "tab:purple", "squeeze target c_s")
    for seg in plan.segments[1:]:
        for i in (0, len(problem.arms) - 1):
            tips = np.array(
                [tip_pose(problem.arms[i], split(problem, q)[i])[:2] for q in seg.joints_rad]
            )
            ax.plot(tips[:, 0] * 1000, tips[:, 1] * 1000, "k-", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title, fontsize=9)
    t0, times, gaps = 0.0, [], []
    for seg in plan.segments[1:]:
        n = len(seg.joints_rad)
        times += [t0 + seg.duration_s * k / max(1, n - 1) for k in range(n)]
        gaps += [gap_of(problem, q) * 1000 for q in seg.joints_rad]
        t0 += seg.duration_s
    ax_g.plot(times, gaps, "-", lw=1.5, label="planned rim gap")
    cage = plan.pair.cage
    assert cage is not None
    ax_g.axhspan(
        cage.low_m * 1000,
        cage.high_m * 1000,
        color="tab:green",
        alpha=0.15,
        label="cage interval (contact .. opening = D)",
    )
    ax_g.axhline(plan.contact_gap_m * 1000, color="tab:red", lw=0.8, ls=":", label="contact")
    ax_g.set_xlabel("time from the approach [s]")
    ax_g.set_ylabel("gap between the arcs' rims [mm]")
    ax_g.grid(alpha=0.3)
    ax_g.legend(fontsize=7)
    thresholds = ", ".join(f"{max(t):.2f}" for t in plan.thresholds_nm)
    ax_g.set_title(
        f"approach, cage, squeeze; torque thresholds per arm {thresholds} N m", fontsize=9
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)

"""The edge-roll bench's figure (fig. 12 style): h - h0 against time with the planner's band,
the arm angle, and the base's path on the floor, one row a run."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from canbench.plant.ckbot.edge_roll import rectangle_corners

if TYPE_CHECKING:
    from canbench.tools.benches.edge_roll import EdgeRollScenario


def plot_runs(benches: list[EdgeRollScenario], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = len(benches)
    fig = plt.figure(figsize=(12, 3.2 * rows + 0.9), constrained_layout=True)
    grid = fig.add_gridspec(rows + 1, 2, width_ratios=(1.6, 1), height_ratios=(*[1] * rows, 0.2))
    path_ax = fig.add_subplot(grid[:rows, 1])
    first = benches[0]
    # the legs start at (turn radius, 0) of the rectangle; the base starts at the origin
    shift_m = first.config.path.turn_radius_m
    corners = rectangle_corners(first.config.path)
    corners = [(x - shift_m, y) for x, y in corners + corners[:1]]
    path_ax.plot(*zip(*corners, strict=True), color="0.7", ls="--", lw=1, label="2.4 m x 1.55 m")
    h_ax = None
    for row, bench in enumerate(benches):
        label = "steering on" if bench.steering else "steering off"
        t = [p.time_s for p in bench.trace]
        h_ax = fig.add_subplot(grid[row, 0], sharex=None)
        g = bench.grasp
        h_ax.axhspan((g.h_min_m - g.h0_m) * 1e3, (g.h_max_m - g.h0_m) * 1e3, color="g", alpha=0.06)
        for bound in (g.h_min_m, g.h_max_m):
            h_ax.axhline((bound - g.h0_m) * 1e3, color="r", lw=0.8, ls=":")
        h_ax.plot(t, [p.h_error_m * 1e3 for p in bench.trace], lw=1.0, label="h - h0")
        s = bench.plant.state
        title = f"({chr(ord('a') + row)}) {label}: "
        if s.lost_at_s is not None:
            h_ax.axvline(s.lost_at_s, color="r", lw=1)
            title += f"object lost at {s.lost_at_s:.1f} s after {s.lost_at_distance_m:.2f} m"
        else:
            title += f"object kept for {s.distance_m:.1f} m, peak |h - h0| "
            title += f"{bench.peak_error_m * 1e3:.1f} mm"
        h_ax.set_title(title, fontsize=10)
        h_ax.set_ylabel("axial error h - h0 [mm]")
        h_ax.grid(alpha=0.3)
        speed = bench.driver.speed_m_s
        top = h_ax.secondary_xaxis(
            "top", functions=(lambda t, v=speed: t * v, lambda d, v=speed: d / v)
        )
        top.set_xlabel("distance rolled [m]", fontsize=8)
        arm_ax = h_ax.twinx()
        arm_ax.plot(t, [p.arm_deg for p in bench.trace], color="tab:orange", lw=0.8, alpha=0.8)
        arm_ax.set_ylabel("arm M3 [deg]", color="tab:orange")
        arm_ax.set_ylim(-20, 20)
        xs = [p.x_m for p in bench.trace if p.held]
        ys = [p.y_m for p in bench.trace if p.held]
        path_ax.plot(xs, ys, lw=1.2, label=f"{label}: path while the object is held")
        if s.lost_at_s is not None:
            path_ax.plot([s.x_m], [s.y_m], "rx", ms=8)
    assert h_ax is not None
    h_ax.set_xlabel("time [s]")
    summary_ax = fig.add_subplot(grid[len(benches), 0])
    summary_ax.axis("off")
    summary_ax.text(
        0.0,
        1.0,
        "Integral steering u = Ki * int(h - h0) dt, |u| <= 17 deg, sent to M3 over CAN;\n"
        "dotted red lines: the planner's secure band of h (the grasp is lost outside it);\n"
        "orange: the steering arm's angle (M3, right axis).",
        va="top",
        fontsize=9,
    )
    path_ax.set_aspect("equal")
    path_ax.set_xlabel("x [m]")
    path_ax.set_ylabel("y [m]")
    path_ax.set_title("base path (x: object lost)", fontsize=10)
    path_ax.legend(fontsize=8, loc="center")
    path_ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)

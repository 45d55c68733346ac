"""The gripper bench's plot of a run: width, roller angles and torques over the phases, and
the object's path (`canbench run gripper --plot out.png`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

from canbench.firmware.supervisor.grasp import Phase
from canbench.plant.gripper import ObjectSpec

if TYPE_CHECKING:
    from canbench.tools.benches.gripper import GripperScenario


PHASE_COLOURS = {
    Phase.BOOT: "0.85",
    Phase.IDLE: "0.93",
    Phase.APPROACH: "#cfe2f3",
    Phase.SQUEEZING: "#fce5cd",
    Phase.ACQUISITIVE: "#f4cccc",
    Phase.FIRM: "#d9ead3",
    Phase.RELEASING: "#fff2cc",
    Phase.FAILED: "#e06666",
    Phase.FAULT: "#cc0000",
    Phase.LOST: "#b4a7d6",
}


def _phase_bands(ax, t, phases) -> set[Phase]:
    """Shade each phase's time span; returns the phases seen."""
    seen: set[Phase] = set()
    start = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or phases[k] != phases[start]:
            if phases[start] >= 0:
                phase = Phase(int(phases[start]))
                seen.add(phase)
                end = t[k] if k < len(t) else t[-1]
                ax.axvspan(t[start], end, color=PHASE_COLOURS[phase], lw=0, zorder=0)
            start = k
    return seen


def plot_run(scenario: GripperScenario, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Circle, Patch

    if not scenario.samples:
        raise ValueError("gripper bench: nothing recorded to plot (run it first)")
    data = np.array(scenario.samples)
    t, phases = data[:, 0], data[:, 9].astype(int)
    fig = plt.figure(figsize=(13, 8.5))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
    ax_w = fig.add_subplot(grid[0, 0])
    ax_r = fig.add_subplot(grid[1, 0], sharex=ax_w)
    ax_t = fig.add_subplot(grid[2, 0], sharex=ax_w)
    ax_p = fig.add_subplot(grid[:, 1])

    seen = set()
    for ax in (ax_w, ax_r, ax_t):
        seen |= _phase_bands(ax, t, phases)
        ax.grid(alpha=0.3)
    ax_w.plot(t, data[:, 1] * 1e3, "k", lw=1.5, label="opening width (truth)")
    if scenario.host.torque_log:
        log = np.array(scenario.host.torque_log)
        known = log[:, 4] > 0  # 0: no pot reading yet
        ax_w.plot(log[known, 0], log[known, 4], "C0.", ms=3, label="width the supervisor reports")
    ax_w.set_ylabel("width [mm]")
    ax_w.legend(loc="upper right", fontsize=8)
    ax_w.set_title("opening width (phases shaded)", fontsize=10)

    ax_r.plot(t, data[:, 2], "C2", label="left roller")
    ax_r.plot(t, data[:, 3], "C4--", label="right roller")
    ax_r.set_ylabel("roller motor angle [rad]\n(+ inward)")
    ax_r.legend(loc="upper left", fontsize=8)

    ax_t.plot(t, data[:, 4] * 1e3, "C3", lw=1, alpha=0.6, label="squeeze (Kt i, truth)")
    ax_t.plot(t, data[:, 5] * 1e3, "C2", lw=1, alpha=0.6, label="left (Kt i)")
    ax_t.plot(t, data[:, 6] * 1e3, "C4", lw=1, alpha=0.6, label="right (Kt i)")
    if scenario.host.torque_log:
        log = np.array(scenario.host.torque_log)
        ax_t.step(log[:, 0], log[:, 1], "C3", where="post", lw=2, label="squeeze commanded")
        ax_t.step(log[:, 0], log[:, 2], "C2", where="post", lw=2, label="left commanded")
        ax_t.step(log[:, 0], log[:, 3], "C4--", where="post", lw=2, label="right commanded")
    ax_t.set_ylabel("torque [mN m]")
    ax_t.set_xlabel("time [s]")
    ax_t.set_ylim(bottom=min(-100.0, float(np.min(data[:, 4:7])) * 1e3 - 10))
    ax_t.legend(loc="upper left", fontsize=7, ncol=2)

    # -- the object's path in the gripper plane
    plant = scenario.plant
    g = plant.config.geometry
    m = plant.mechanics
    ax_p.axhline(0.0, color="k", lw=3)
    for pair in (m.left_rollers, m.right_rollers):
        for body in (pair.lower, pair.upper):
            x, y = body.position
            ax_p.add_patch(Circle((x * 1e3, y * 1e3), g.roller_radius_m * 1e3, fc="0.75", ec="k"))
    spec = scenario.spec
    _outline(ax_p, spec, data[0, 7], data[0, 8], spec.angle_rad, dict(fill=False, ls=":", ec="C0"))
    end_angle = m.object_pose()[2]
    _outline(ax_p, spec, data[-1, 7], data[-1, 8], end_angle, dict(fill=False, ec="C3", lw=2))
    ax_p.plot(data[:, 7] * 1e3, data[:, 8] * 1e3, "C3", lw=1.5, label="object centre path")
    ax_p.plot(data[0, 7] * 1e3, data[0, 8] * 1e3, "C0o", ms=5, label="start")
    ax_p.plot(data[-1, 7] * 1e3, data[-1, 8] * 1e3, "C3s", ms=5, label="end")
    cx, cy = scenario.centre_m
    ax_p.plot(cx * 1e3, cy * 1e3, "k+", ms=12, mew=2, label="gripper centre")
    ax_p.set_aspect("equal")
    ax_p.set_xlim(-75, 75)
    ax_p.set_ylim(-5, 125)
    ax_p.set_xlabel("x [mm]")
    ax_p.set_ylabel("y [mm] (palm at 0)")
    ax_p.legend(loc="upper right", fontsize=8)
    ax_p.set_title("object: start (dotted), end (red), rollers at the end", fontsize=10)

    handles = [Patch(color=PHASE_COLOURS[p], label=p.name.lower()) for p in Phase if p in seen]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, title="phase")
    r = scenario.result()
    fig.suptitle(
        f"scrollic gripper: {scenario.params['object']} from {scenario.params['pose']}; "
        f"{r['grasp_type']} grasp, firm after {r['time_to_firm_grasp_s']} s, "
        f"offset {r['start_offset_mm']:.1f} -> {r['object_offset_mm']:.1f} mm"
        + (", DROPPED" if r["dropped"] else "")
        + f"; ends {r['phase']}/{r['reason']}, plant: {r['grasp_truth']}"
        + (", FALSE FIRM" if r["false_firm"] else ""),
        fontsize=12,
    )
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _outline(ax, spec: ObjectSpec, x_m: float, y_m: float, angle_rad: float, style: dict) -> None:
    from matplotlib.patches import Circle, Polygon

    if spec.shape == "sphere":
        ax.add_patch(Circle((x_m * 1e3, y_m * 1e3), spec.radius_m * 1e3, **style))
        return
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    points = [
        ((x_m + c * px - s * py) * 1e3, (y_m + s * px + c * py) * 1e3)
        for px, py in spec.polygon_m()
    ]
    ax.add_patch(Polygon(points, closed=True, **style))

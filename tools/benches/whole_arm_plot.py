"""The whole-arm bench's figure: effector distance through the plan, the squeeze close up with
the final joint torques, and the final configuration seen from above."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from canbench.tools.benches.whole_arm_host import Phase

if TYPE_CHECKING:
    from canbench.tools.benches.whole_arm import WholeArmScenario


def plot_run(bench: WholeArmScenario, path: Path) -> None:
    """Effector distance through the plan, the squeeze close up with the torques, the grasp."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pymunk
    from matplotlib.patches import Polygon

    fig, (ax_d, ax_s, ax_w) = plt.subplots(1, 3, figsize=(14, 4.6), constrained_layout=True)
    planner = bench.planner
    t = [p[0] for p in bench.trace]
    ax_d.plot(t, [p[1] * 1000 for p in bench.trace], lw=1.2)
    marks = planner.waypoint_log + [
        (time_s, phase)
        for time_s, phase in planner.phase_log
        if phase in (Phase.SQUEEZE, Phase.HOLD)
    ]
    top = max((p[1] for p in bench.trace), default=0.0) * 1000
    for time_s, label in marks:
        ax_d.axvline(time_s, color="0.6", lw=0.8, ls=":")
        ax_d.text(time_s, top, " " + label, rotation=90, va="top", fontsize=8)
    ax_d.set_xlabel("time [s]")
    ax_d.set_ylabel("effector distance [mm]")
    ax_d.set_title(f"{bench.layout}, {len(bench.nodes)} modules: plan", fontsize=9)
    ax_d.grid(alpha=0.3)
    squeeze = [p for p in bench.trace if p[3] in (Phase.SQUEEZE, Phase.SETTLE, Phase.HOLD)]
    ax_s.plot([p[0] for p in squeeze], [p[1] * 1000 for p in squeeze], lw=1.2)
    ax_s.set_xlabel("time [s]")
    ax_s.set_ylabel("effector distance [mm] (squeeze)")
    ax_s.grid(alpha=0.3)
    if planner.terminated_at_s is not None:
        ax_s.axvline(planner.terminated_at_s, color="tab:green", lw=1)
    ax_s.set_title(f"squeeze: {planner.termination}", fontsize=9)
    torques = bench.plant.state.joints
    text = "final joint torques [N m]:\n" + "\n".join(
        f"{j.arm} {j.index}: {j.motor_torque_nm:+.2f}" for j in torques
    )
    ax_s.text(0.98, 0.98, text, transform=ax_s.transAxes, ha="right", va="top", fontsize=7)
    for shape in bench.plant.space.shapes:
        body = shape.body
        if isinstance(shape, pymunk.Poly):
            pts = [body.local_to_world(v) for v in shape.get_vertices()]
            is_object = body is bench.plant.object_body
            ax_w.add_patch(
                Polygon(pts, closed=True, alpha=0.6, color="tab:red" if is_object else "0.5")
            )
        elif isinstance(shape, pymunk.Segment):
            a, b = body.local_to_world(shape.a), body.local_to_world(shape.b)
            ax_w.plot([a.x, b.x], [a.y, b.y], color="k", lw=2)
    ax_w.set_aspect("equal")
    ax_w.autoscale_view()
    held = "held" if bench.result_held() else "NOT held"
    ax_w.set_title(f"final configuration, top view: object {held}", fontsize=9)
    ax_w.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)

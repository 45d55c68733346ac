"""The whole-arm bench's summary: what the host decided, what the plant shows, what the wire
carried (its load, the command latency, whether it kept up with the command rate)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from canbench.firmware.ckbot.protocol import COMMAND_BASE, STATUS_BASE
from canbench.tools.benches.whole_arm_host import Phase

if TYPE_CHECKING:
    from canbench.tools.benches.whole_arm import WholeArmScenario

SATURATED_LOAD = 0.95  # a wire busy this much of a window has no room left


def summary(bench: WholeArmScenario) -> dict[str, Any]:
    """The bench's part of the run summary: the host's verdict, the plant's truth, the wire."""
    s = bench.plant.state
    now_ns = bench.world.kernel.now_ns
    command_ids = {COMMAND_BASE + n for n in bench.planner.node_ids}
    latencies = [bench.stats.latency[i] for i in command_ids if i in bench.stats.latency]
    count = sum(s.count for s in latencies)
    mean_ms = sum(s.total_ns for s in latencies) / count / 1e6 if count else None
    max_ms = max((s.max_ns for s in latencies), default=0) / 1e6 if count else None
    peak = bench.stats.peak_load
    period_ms = 1000.0 / bench.command_rate_hz
    saturated = (
        peak >= SATURATED_LOAD
        or bench.planner.commands_refused > 0
        or (max_ms is not None and max_ms > period_ms)
    )
    planner = bench.planner
    held = bench.result_held()
    return {
        "layout": bench.layout,
        "modules": len(bench.nodes),
        "command_rate_hz": bench.command_rate_hz,
        "phases": planner.phase_log,
        "waypoints": planner.waypoint_log,
        "termination": planner.termination,
        "modules_dropped": [node for _t, node in planner.cluster.dropped],
        "terminated_at_s": planner.terminated_at_s,
        "object_held": held,
        "object_escaped": s.escaped,
        "object_caged": bench.caged(),
        "effector_contacts": list(s.effector_contacts),
        "final_effector_distance_m": round(s.effector_distance_m, 5),
        "squeeze_start_distance_m": round(bench.squeeze_distances_m[0], 5)
        if bench.squeeze_distances_m
        else None,
        "object_offset_m": round(
            math.hypot(
                s.object_pose[0] - bench.config.placement.x_m,
                s.object_pose[1] - bench.config.placement.y_m,
            ),
            5,
        ),
        "object_speed_m_s": round(s.object_speed_m_s, 6),
        "joint_torques_nm": [round(j.motor_torque_nm, 4) for j in s.joints],
        "reported_torques_nm": [round(t, 3) for row in planner.arm_torques_nm() for t in row],
        "torque_thresholds_nm": [round(t, 4) for t in planner.thresholds_nm],
        "planned": bench.plan is not None,
        "contact_pair": None if bench.plan is None else bench.plan["contact_pair"]["features"],
        "squeeze_measured": planner.squeeze_measured(
            planner.p.pot_noise_deg, planner.p.monotonic_false_alarm
        ),
        "bus": {
            "bitrate_bps": bench.wire.bitrate_bps,
            "bus_load": round(bench.stats.mean_load(now_ns), 4),
            "peak_load": round(peak, 4),
            "command_frames": count,
            "command_latency_ms": {
                "mean": None if mean_ms is None else round(mean_ms, 3),
                "max": None if max_ms is None else round(max_ms, 3),
            },
            "commands_refused_by_tx_queue": planner.commands_refused,
            "status_delivered": status_delivered(bench),
            "saturated": saturated,
        },
        "rejected_frames": bench.rejected_frames(),
    }


def status_delivered(bench: WholeArmScenario) -> float | None:
    """Status frames on the wire over those the modules' event timers asked for."""
    configured_at = next((t for t, p in bench.planner.phase_log if p == Phase.CONFIGURE), None)
    if configured_at is None:
        return None
    period_s = bench.planner.p.status_period_ms / 1000.0
    expected = (bench.world.kernel.now_s - configured_at) / period_s * len(bench.nodes)
    delivered = sum(
        bench.stats.per_id_frames.get(STATUS_BASE + n, 0) for n in bench.planner.node_ids
    )
    return round(min(1.0, delivered / expected), 3) if expected >= 1 else None

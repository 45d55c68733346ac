"""Real-time factor and bus load of a CKBot chain against the number of modules on one wire.

Each module is a full node: the servo plant stepped at `--plant-hz`, the module firmware's 100 Hz
loop, its heartbeat and its status report every `--status-ms`; one host (the CKBot `Cluster`
inside the simulation) sends every module a position command at each command rate. All frames
cross the timed 250 kbit/s wire.

    python -m canbench.tools.benchmarks.ckbot_scaling --modules 1 4 13 32 --rates 10 50 100 200

prints, for each module count, the real-time factor (simulated seconds per wall second) at the
first command rate, the wall cost per module, and the mean and peak bus load at every rate (the
wire saturates where the load reaches ~1 and the commands stop fitting in their period).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.ckbot.protocol import COMMAND_BASE, STATUS_BASE
from canbench.plant.can.stats import BusStatistics
from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.world import World
from canbench.tools.benches.ckbot_modules import servo_module_node
from canbench.tools.ckbot_cluster import OD_STATUS_PERIOD, Cluster

CHANNEL = "ckbot"
BITRATE_BPS = 250_000
WARMUP_S = 1.0  # boot-up, discovery and the status configuration


def run(
    modules: int,
    rate_hz: float,
    seconds: float,
    plant_hz: float,
    status_ms: int,
    firmware: str = "python",
):
    world = World(0)
    kernel = world.kernel
    wire = world.wire(CHANNEL, BITRATE_BPS)
    servo_params = load_servo_params()
    plants = [ServoModule(servo_params, kernel.rng(f"module{n}")) for n in range(1, modules + 1)]
    nodes = [
        servo_module_node(world, n, p, channel=CHANNEL, firmware=firmware)
        for n, p in enumerate(plants, 1)
    ]
    dt_s = 1.0 / plant_hz

    def step_plants() -> None:
        for plant in plants:
            plant.step(dt_s)

    kernel.every(dt_s, step_plants, name="plants", priority=PRIORITY_PLANT)
    bus = CanbenchBus(CHANNEL, world=world, node_name="host")
    cluster = Cluster(bus)
    configured: set[int] = set()
    refused = [0]

    def host() -> None:
        cluster.poll()
        t = kernel.now_s
        for node_id in cluster.modules:
            if node_id not in configured and status_ms > 0:
                configured.add(node_id)
                cluster.request(node_id, *OD_STATUS_PERIOD, status_ms.to_bytes(2, "little"))
            # a slow sweep, different per module, so that every frame carries a new target
            if not cluster.set_pos(node_id, 30.0 * math.sin(0.5 * t + node_id)):
                refused[0] += 1

    kernel.every(1.0 / rate_hz, host, name="host")
    kernel.run_for(WARMUP_S)
    stats = BusStatistics.attach(wire)
    start_ns = kernel.now_ns
    wall_start = time.perf_counter()
    kernel.run_for(seconds)
    wall_s = time.perf_counter() - wall_start
    duration_ns = kernel.now_ns - start_ns
    commands = [stats.latency.get(COMMAND_BASE + n) for n in range(1, modules + 1)]
    commands = [c for c in commands if c is not None]
    status_frames = sum(stats.per_id_frames.get(STATUS_BASE + n, 0) for n in range(1, modules + 1))
    expected_status = modules * seconds / (status_ms / 1000.0) if status_ms > 0 else 0
    sent = sum(c.count for c in commands)
    result: dict[str, Any] = {
        "modules": modules,
        "command_rate_hz": rate_hz,
        "sim_s": seconds,
        "wall_s": round(wall_s, 3),
        "real_time_factor": round(seconds / wall_s, 2),
        "frames_per_s": round(stats.frames / seconds, 1),
        "bus_load": round(stats.mean_load(duration_ns), 3),
        "peak_load": round(stats.peak_load, 3),
        "commands_delivered": round(sent / (modules * rate_hz * seconds), 3),
        "command_latency_max_ms": round(max((c.max_ns for c in commands), default=0) / 1e6, 3),
        "status_delivered": round(status_frames / expected_status, 3) if expected_status else None,
        "host_tx_refused": refused[0],
    }
    bus.shutdown()
    for node in nodes:
        node.mcu.hold_in_reset()
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modules", type=int, nargs="+", default=[1, 4, 13, 32])
    parser.add_argument("--rates", type=float, nargs="+", default=[10.0, 50.0, 100.0, 200.0])
    parser.add_argument("--seconds", type=float, default=3.0, help="simulated seconds measured")
    parser.add_argument("--plant-hz", type=float, default=1000.0)
    parser.add_argument("--status-ms", type=int, default=20)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON lines")
    args = parser.parse_args(argv)
    if any(n < 1 or n > 127 for n in args.modules):
        parser.error("module counts must be 1..127 (CKBot node ids)")
    rows = []
    for modules in args.modules:
        for rate in args.rates:
            row = run(modules, rate, args.seconds, args.plant_hz, args.status_ms)
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
    if args.json:
        return 0
    first = args.rates[0]
    print(f"CKBot chain on one {BITRATE_BPS // 1000} kbit/s wire, {args.seconds} s simulated")
    print(f"\nreal-time factor at {first:g} Hz commands (plant {args.plant_hz:g} Hz):")
    print(f"{'modules':>8} {'RTF':>8} {'wall ms per sim s per module':>30}")
    for row in (r for r in rows if r["command_rate_hz"] == first):
        per_module_ms = row["wall_s"] / row["sim_s"] / row["modules"] * 1000
        print(f"{row['modules']:>8} {row['real_time_factor']:>8} {per_module_ms:>30.1f}")
    print("\nbus load (mean / peak) and commands delivered, per command rate:")
    header = "".join(f"{f'{r:g} Hz':>24}" for r in args.rates)
    print(f"{'modules':>8}{header}")
    for modules in args.modules:
        cells = []
        for rate in args.rates:
            row = next(r for r in rows if r["modules"] == modules and r["command_rate_hz"] == rate)
            mark = " SAT" if row["peak_load"] >= 0.95 or row["commands_delivered"] < 0.99 else ""
            load = f"{row['bus_load']:.2f}/{row['peak_load']:.2f}"
            cells.append(f"{load} {row['commands_delivered']:.2f}{mark}")
        print(f"{modules:>8}" + "".join(f"{c:>24}" for c in cells))
    print("\n(SAT: peak load >= 0.95 or commands not all delivered; status_delivered in --json)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

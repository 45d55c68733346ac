"""Real-time delivery at frame granularity: a 1 kHz periodic frame, paced to the wall clock, as a
python-can reader sees it, against python-can's own `virtual` bus in the same run.

    python -m canbench.tools.benchmarks.realtime_delivery [--seconds 5] [--slice-ms 5]

Three readers, each in its own thread, stamp every frame with `time.perf_counter()` on arrival:
- canbench: a `CanbenchBus` reader on the paced wire (the sender is `send_periodic` at 1 ms);
- bridged: a python-can `virtual` bus joined to the wire by a `WireBridge`;
- virtual: python-can's `virtual` bus alone, its own `send_periodic` at 1 ms (the reference).
For each: p99 of |receive interval - 1 ms|; for the two canbench readers also the latency, the
arrival minus the frame's end-of-frame instant mapped to the wall (`RealtimePacer.wall_of`).
The first `--skip` frames of each reader are left out (start-up of the threads). The targets
(issue 26): interval p99 at most 0.5x python-can's, latency p99 at most 1 ms.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any

import can
import numpy as np

from canbench.busdrivers.bridge import WireBridge
from canbench.busdrivers.interface import CanbenchBus
from canbench.plant.kernel import NS_PER_S
from canbench.plant.realtime import RealtimePacer
from canbench.plant.world import World

PERIOD_S = 0.001
FRAME_ID = 0x123
BITRATE_BPS = 500_000


class Reader(threading.Thread):
    """Collects (arrival wall instant, message timestamp) until stopped."""

    def __init__(self, bus: can.BusABC, name: str) -> None:
        super().__init__(name=f"reader-{name}", daemon=True)
        self.bus = bus
        self.arrivals: list[tuple[float, float]] = []
        self.stopping = threading.Event()

    def run(self) -> None:
        while not self.stopping.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None and msg.arbitration_id == FRAME_ID:
                self.arrivals.append((time.perf_counter(), msg.timestamp))


def p99(values: np.ndarray) -> float:
    return float(np.percentile(values, 99)) if len(values) else float("nan")


def figures(reader: Reader, skip: int, pacer: RealtimePacer | None) -> dict[str, Any]:
    rows = np.array(reader.arrivals[skip:])
    if len(rows) < 2:
        return {"frames": len(rows)}
    jitter = np.abs(np.diff(rows[:, 0]) - PERIOD_S)
    out: dict[str, Any] = {"frames": len(rows), "interval_p99_ms": p99(jitter) * 1e3}
    if pacer is not None:
        due = np.array([pacer.wall_of(round(ts * NS_PER_S)) for ts in rows[:, 1]])
        latency = rows[:, 0] - due
        out["latency_p50_ms"] = float(np.median(latency)) * 1e3
        out["latency_p99_ms"] = p99(latency) * 1e3
        out["latency_max_ms"] = float(np.max(latency)) * 1e3
        out["early_frames"] = int(np.sum(latency < 0))
    return out


def run(seconds: float, slice_s: float, skip: int) -> dict[str, dict[str, Any]]:
    world = World(seed=0)
    sender = CanbenchBus("can0", world=world, bitrate=BITRATE_BPS, node_name="sender")
    direct = CanbenchBus("can0", world=world, node_name="reader")
    channel = f"rt-bench-{id(world)}"
    outside = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    bridged_bus = can.Bus(interface="virtual", channel=channel)
    bridge = WireBridge(world.wire("can0"), outside, world=world)
    ref_tx = can.Bus(interface="virtual", channel=f"{channel}-ref")
    ref_rx = can.Bus(interface="virtual", channel=f"{channel}-ref")
    readers = {
        "canbench": Reader(direct, "canbench"),
        "bridged": Reader(bridged_bus, "bridged"),
        "virtual": Reader(ref_rx, "virtual"),
    }
    frame = can.Message(arbitration_id=FRAME_ID, data=bytes(8), is_extended_id=False)
    pacer = world.pacer = RealtimePacer(world.kernel, 1.0, slice_s=slice_s)
    try:
        bridge.start()
        sender.send_periodic(frame, PERIOD_S)
        pacer.start(seconds)  # before the readers: a reader's recv never drives the kernel itself
        for reader in readers.values():
            reader.start()
        ref_task = ref_tx.send_periodic(frame, PERIOD_S)
        cpu_start_s = time.process_time()
        time.sleep(seconds)
        cpu_s = time.process_time() - cpu_start_s
        ref_task.stop()
        report = pacer.stop()
        for reader in readers.values():
            reader.stopping.set()
            reader.join()
    finally:
        bridge.stop()
        for bus in (sender, direct, outside, bridged_bus, ref_tx, ref_rx):
            bus.shutdown()
    results = {
        name: figures(reader, skip, pacer if name != "virtual" else None)
        for name, reader in readers.items()
    }
    if report is not None:
        results["pacer"] = {
            "late_slices": report.late_slices,
            "slices": report.slices,
            "process_cpu_percent": 100.0 * cpu_s / seconds,  # all threads, python-can's too
        }
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--slice-ms", type=float, default=5.0, help="pacing slice (5 ms)")
    parser.add_argument("--skip", type=int, default=20, help="frames left out at the start")
    args = parser.parse_args(argv)
    if not (args.seconds > 0 and args.slice_ms > 0):
        parser.error("--seconds and --slice-ms must be positive")
    results = run(args.seconds, args.slice_ms / 1e3, args.skip)
    reference = results["virtual"].get("interval_p99_ms", float("nan"))
    for name, row in results.items():
        shown = "  ".join(
            f"{key} {value:.3f}" if isinstance(value, float) else f"{key} {value}"
            for key, value in row.items()
        )
        print(f"{name:<9} {shown}")
    ours = results["canbench"].get("interval_p99_ms", float("nan"))
    latency = results["canbench"].get("latency_p99_ms", float("nan"))
    print(
        f"interval p99 ratio canbench/virtual {ours / reference:.2f} (target <= 0.5); "
        f"latency p99 {latency:.3f} ms (target <= 1)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

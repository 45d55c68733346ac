"""`canbench serve` between two processes, against in-process nodes and python-can's own
`udp_multicast`, in one run.

    python -m canbench.tools.benchmarks.serve [--rounds 5000] [--frames 2000] [--rate-hz 1000]

(a) lockstep: two client processes play ping and answer (`--rounds` rounds, two frames each)
    through `canbench serve` on a Unix socket; frames/s is the exchange's frames over the
    ping process's wall time from its first send to its last answer. The reference is the same
    exchange between two `CanbenchBus` nodes of one world in this process. Target: at least
    0.3x in-process.
(b) real time, `--frames` 8-byte frames offered at `--rate-hz` (below the 1 Mbit/s wire's ~7,400
    frames/s): a sender process stamps each frame's data with its `time.time()`, a receiver
    process records arrival minus that stamp; loss and p99 latency, through `canbench serve
    --realtime`, and between the same two roles on python-can's `udp_multicast` (hop limit 0,
    python-can's default group). Target: loss 0.

Wall-clock figures: on a machine shared with other work they move with its load.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np

from canbench.busdrivers.interface import CanbenchBus
from canbench.plant.world import World

PING_ID, PONG_ID, RT_ID = 0x100, 0x200, 0x123
TIMEOUT_S = 1.0
BITRATE_BPS = 1_000_000
UDP = {"interface": "udp_multicast", "hop_limit": 0}
_STAMP = struct.Struct("<d")


# -- the roles, each run in a process of its own -------------------------------------------------
def _ping(bus: can.BusABC, rounds: int) -> float:
    start = time.perf_counter()
    for i in range(rounds):
        bus.send(
            can.Message(arbitration_id=PING_ID + i % 7, data=bytes(i % 9), is_extended_id=False)
        )
        if bus.recv(TIMEOUT_S) is None:
            raise SystemExit(f"ping: no answer to round {i}")
    return time.perf_counter() - start


def _pong(bus: can.BusABC, rounds: int) -> float:
    for i in range(rounds):
        msg = bus.recv(TIMEOUT_S)
        if msg is None:
            raise SystemExit(f"pong: nothing in round {i}")
        bus.send(can.Message(arbitration_id=PONG_ID, data=msg.data, is_extended_id=False))
    return 0.0


def _send_paced(bus: can.BusABC, frames: int, rate_hz: float) -> float:
    start = time.perf_counter()
    for i in range(frames):
        due = start + i / rate_hz
        while (left := due - time.perf_counter()) > 0:
            time.sleep(left)
        stamp = _STAMP.pack(time.time())
        bus.send(can.Message(arbitration_id=RT_ID, data=stamp, is_extended_id=False))
    return time.perf_counter() - start


def _receive(bus: can.BusABC, frames: int, idle_s: float) -> list[float]:
    """Latencies of what arrives, until `frames` came or nothing came for `idle_s` (wall)."""
    latencies: list[float] = []
    last = time.monotonic()
    while len(latencies) < frames and time.monotonic() - last < idle_s:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == RT_ID:
            latencies.append(time.time() - _STAMP.unpack(bytes(msg.data))[0])
            last = time.monotonic()
    return latencies


def role_main(argv: list[str]) -> int:
    """`python -m canbench.tools.benchmarks.serve --role ROLE CHANNEL N [RATE]`: one process."""
    role, channel, count = argv[0], argv[1], int(argv[2])
    kwargs: dict[str, Any] = dict(UDP) if channel == "udp" else {"interface": "canbench",
                                                                 "channel": channel}  # fmt: skip
    with can.Bus(**kwargs) as bus:
        print("ready", flush=True)
        if role == "ping":
            result: Any = _ping(bus, count)
        elif role == "pong":
            result = _pong(bus, count)
        elif role == "send":
            sys.stdin.readline()  # the receiver is ready
            result = _send_paced(bus, count, float(argv[3]))
        else:
            result = _receive(bus, count, idle_s=3.0)
    print(json.dumps(result), flush=True)
    return 0


# -- the benchmark ------------------------------------------------------------------------------
ROLE = [sys.executable, "-m", "canbench.tools.benchmarks.serve", "--role"]
SERVE = [sys.executable, "-m", "canbench.tools.cli", "serve"]


@contextlib.contextmanager
def processes() -> Iterator[list[subprocess.Popen]]:
    """Processes started in the block, killed at its end, whatever happened."""
    started: list[subprocess.Popen] = []
    try:
        yield started
    finally:
        for process in started:
            if process.poll() is None:
                process.kill()
            process.wait(timeout=10)


def _start(started: list[subprocess.Popen], argv: list[str]) -> subprocess.Popen:
    process = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    started.append(process)
    return process


def _serve(started: list[subprocess.Popen], folder: Path, *argv: str) -> str:
    sock = folder / f"bench-{len(started)}.sock"
    log = folder / f"serve-{len(started)}.err"
    with open(log, "w") as err:
        process = subprocess.Popen([*SERVE, *argv, "--listen", f"unix:{sock}"], stderr=err,
                                   stdout=subprocess.DEVNULL)  # fmt: skip
    started.append(process)
    while "listening on" not in log.read_text():
        if process.poll() is not None:
            raise SystemExit(f"canbench serve did not start: {log.read_text()}")
        time.sleep(0.05)
    return f"can0@unix:{sock}"


def _result(process: subprocess.Popen) -> Any:
    out, _ = process.communicate(timeout=600)
    if process.returncode:
        raise SystemExit(f"a benchmark process failed: {out}")
    return json.loads(out.splitlines()[-1])


def lockstep(rounds: int, folder: Path) -> dict[str, float]:
    world = World()
    with (
        CanbenchBus("can0", world=world, bitrate=BITRATE_BPS) as a,
        CanbenchBus("can0", world=world) as b,
    ):
        start = time.perf_counter()
        for i in range(rounds):
            a.send(can.Message(arbitration_id=PING_ID + i % 7, data=bytes(i % 9),
                               is_extended_id=False))  # fmt: skip
            msg = b.recv(TIMEOUT_S)
            assert msg is not None
            b.send(can.Message(arbitration_id=PONG_ID, data=msg.data, is_extended_id=False))
            assert a.recv(TIMEOUT_S) is not None
        in_process_s = time.perf_counter() - start
    with processes() as started:
        channel = _serve(started, folder, "--wait", "2", "--wire", f"can0:{BITRATE_BPS}")
        pong = _start(started, [*ROLE, "pong", channel, str(rounds)])
        ping = _start(started, [*ROLE, "ping", channel, str(rounds)])
        served_s = _result(ping)
        _result(pong)
    frames = 2 * rounds
    return {
        "frames": frames,
        "in_process_frames_per_s": frames / in_process_s,
        "served_frames_per_s": frames / served_s,
        "ratio": in_process_s / served_s,
    }


def _exchange_realtime(channel: str, frames: int, rate_hz: float) -> dict[str, float]:
    with processes() as started:
        receiver = _start(started, [*ROLE, "receive", channel, str(frames)])
        sender = _start(started, [*ROLE, "send", channel, str(frames), str(rate_hz)])
        for process in (receiver, sender):
            assert process.stdout is not None and process.stdout.readline() == "ready\n"
        assert sender.stdin is not None
        sender.stdin.write("go\n")
        sender.stdin.flush()
        offered_s = _result(sender)
        latencies = np.array(_result(receiver))
    return {
        "offered_frames_per_s": frames / offered_s,
        "lost": frames - len(latencies),
        "latency_p50_ms": float(np.percentile(latencies, 50)) * 1e3 if len(latencies) else 0.0,
        "latency_p99_ms": float(np.percentile(latencies, 99)) * 1e3 if len(latencies) else 0.0,
    }


def realtime(frames: int, rate_hz: float, folder: Path) -> dict[str, Any]:
    with processes() as started:
        channel = _serve(started, folder, "--realtime", "--wait", "2", "--wire",
                         f"can0:{BITRATE_BPS}")  # fmt: skip
        served = _exchange_realtime(channel, frames, rate_hz)
    return {"canbench_serve": served, "udp_multicast": _exchange_realtime("udp", frames, rate_hz)}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--role"]:
        return role_main(argv[1:])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5000, help="lockstep rounds (2 frames)")
    parser.add_argument("--frames", type=int, default=2000, help="real-time frames offered")
    parser.add_argument("--rate-hz", type=float, default=1000.0, help="real-time offered rate")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="canbench-serve-bench-") as folder:
        report = {
            "lockstep": lockstep(args.rounds, Path(folder)),
            "realtime": realtime(args.frames, args.rate_hz, Path(folder)),
            "load_average": os.getloadavg()[0],
        }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

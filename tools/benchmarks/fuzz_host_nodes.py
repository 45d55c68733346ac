"""Fuzz the host side of every bench: random frames in, no exception out, every rejection counted.

    python -m canbench.tools.benchmarks.fuzz_host_nodes [--frames 10000] [--seed 0]

The firmware nodes have their own fuzz test (hil_tests/test_fuzz_nodes.py); this is the other
end of the wire, the code on the host that decodes what the firmware sends: the gripper bench's
host node (GripperStatus 0x6F1, GripperTorques 0x6F2), the CKBot cluster host of the edge-roll and
whole-arm benches (heartbeats, status, EMCY, SDO answers) and the demo's responder (the sensor
frame). Frames come from a seeded numpy generator: half on the ids the target decodes, with any
length and flags, half anywhere. Each target is fed directly through the handler its bus calls
for every received frame; the report is frames fed, rejected (counted by the target), and
exceptions (which must be 0). hil_tests/test_fuzz_hosts.py runs the same targets under
hypothesis with a fixed seed.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from canbench.busdrivers.interface import CanbenchBus
from canbench.busdrivers.registry import use_world
from canbench.plant.can.message import Frame
from canbench.plant.world import World

CAN_SFF_MAX_ID = 0x7FF
CAN_EFF_MAX_ID = 0x1FFFFFFF
CLASSIC_MAX_DLC = 8


class HostTarget:
    """One bench's host side: the ids it decodes, the frame handler, its rejection counter."""

    def __init__(
        self,
        name: str,
        ids: tuple[int, ...],
        feed: Callable[[Frame], None],
        rejected: Callable[[], int],
        keep: Any = None,
    ) -> None:
        self.name = name
        self.ids = ids
        self.feed = feed
        self.rejected = rejected
        self._keep = keep  # the world and buses the handler needs, alive while fed

    def close(self) -> None:
        for bus in getattr(self._keep, "buses", ()):
            bus.shutdown()


class _Kept:
    def __init__(self, world: World, *buses: Any) -> None:
        self.world = world
        self.buses = buses


def gripper_host() -> HostTarget:
    from canbench.firmware.supervisor.host_interface import (
        GRIPPER_STATUS_ID,
        GRIPPER_TORQUES_ID,
        HostInterface,
    )
    from canbench.tools.benches.gripper_host import HostNode

    world = World(seed=0)
    host = HostNode(world, HostInterface(), cycle_period_s=0.0, hold_s=0.3)
    return HostTarget(
        "gripper_host",
        (GRIPPER_STATUS_ID, GRIPPER_TORQUES_ID),
        host._on_frame,
        lambda: sum(host.malformed.values()),
        _Kept(world, host.bus),
    )


def ckbot_host() -> HostTarget:
    from canbench.tools import ckbot_cluster as ck

    world = World(seed=0)
    bus = CanbenchBus("can0", world=world, bitrate=250_000, node_name="host")
    cluster = ck.Cluster(bus)
    nodes = (1, 2, 3)
    ids = tuple(
        base + node
        for node in nodes
        for base in (ck.HEARTBEAT_BASE, ck.STATUS_BASE, ck.EMCY_BASE, ck.SDO_RESPONSE_BASE)
    )
    return HostTarget(
        "ckbot_host", ids, cluster.on_message, lambda: cluster.rejected_frames, _Kept(world, bus)
    )


def demo_host() -> HostTarget:
    from canbench.tools.scenarios.demo import SENSOR_ID, DemoScenario

    world = World(seed=0)
    with use_world(world):
        demo = DemoScenario(world, {})
    return HostTarget(
        "demo_responder",
        (SENSOR_ID,),
        demo._echo,
        lambda: demo.malformed,
        _Kept(world, demo.sensor, demo.responder),
    )


TARGETS: dict[str, Callable[[], HostTarget]] = {
    "gripper_host": gripper_host,
    "ckbot_host": ckbot_host,
    "demo_responder": demo_host,
}


def make_frame(
    can_id: int, data: bytes, *, extended: bool = False, remote: bool = False, dlc: int = -1
) -> Frame:
    """A frame as a controller delivers it (a remote frame carries its DLC and no data)."""
    if remote:
        return Frame(can_id, b"", max(dlc, 0), is_extended_id=extended, is_remote_frame=True)
    return Frame(can_id, data, len(data), is_extended_id=extended)


def random_frames(rng: np.random.Generator, ids: tuple[int, ...], count: int) -> Iterator[Frame]:
    """Half on the target's ids, half anywhere; any length 0..8, a few remote or extended."""
    for _ in range(count):
        extended = rng.random() < 0.1
        if rng.random() < 0.5:
            can_id = int(ids[rng.integers(len(ids))])
        else:
            can_id = int(rng.integers(CAN_EFF_MAX_ID + 1 if extended else CAN_SFF_MAX_ID + 1))
        length = int(rng.integers(CLASSIC_MAX_DLC + 1))
        data = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
        yield make_frame(can_id, data, extended=extended, remote=rng.random() < 0.05, dlc=length)


def fuzz(target: HostTarget, frames: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    exceptions = 0
    first: str | None = None
    start = time.perf_counter()
    for frame in random_frames(rng, target.ids, frames):
        try:
            target.feed(frame)
        except Exception as exc:  # noqa: BLE001 - what this script looks for
            exceptions += 1
            first = first or f"{type(exc).__name__}: {exc} ({frame!r})"
    return {
        "target": target.name,
        "frames": frames,
        "rejected": target.rejected(),
        "exceptions": exceptions,
        "first_exception": first,
        "wall_s": round(time.perf_counter() - start, 2),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000, help="frames per target (10000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--targets", default=",".join(TARGETS), help="comma-separated")
    args = parser.parse_args(argv)
    names = args.targets.split(",")
    unknown = [n for n in names if n not in TARGETS]
    if unknown or args.frames < 1:
        parser.error(f"unknown target {unknown[0]}" if unknown else "--frames must be >= 1")
    failed = False
    for name in names:
        target = TARGETS[name]()
        try:
            row = fuzz(target, args.frames, args.seed)
        finally:
            target.close()
        failed = failed or row["exceptions"] > 0
        print(
            f"{row['target']:<15} {row['frames']:>7} frames  {row['rejected']:>6} rejected  "
            f"{row['exceptions']} exceptions  {row['wall_s']:.2f} s"
            + (f"  first: {row['first_exception']}" if row["first_exception"] else "")
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

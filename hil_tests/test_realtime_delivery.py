"""Real-time mode releases frames to the outside at frame granularity: the pacer runs a slice
ahead of the wall clock, and a python-can reader on another thread or a bridged bus gets each
frame no earlier than the wall instant of its end of frame (`RealtimePacer.wall_of`), not in
one burst per slice. The boot (the first slice) is not lateness. Behaviour only: how late a
frame comes on a loaded machine is measured by tools/benchmarks/realtime_delivery.py."""

import time

import can

from canbench.busdrivers.bridge import WireBridge
from canbench.busdrivers.interface import CanbenchBus
from canbench.plant import realtime
from canbench.plant.kernel import NS_PER_S
from canbench.plant.realtime import RealtimePacer
from canbench.plant.world import World

SLICE_S = 0.02  # long slices: a burst per slice would be plain to see
RUN_S = 0.4
PERIOD_S = 0.002


def collect(bus, until):
    arrivals = []
    while time.perf_counter() < until:
        msg = bus.recv(0.01)
        if msg is not None:
            arrivals.append((time.perf_counter(), msg.timestamp))
    return arrivals


def paced_world():
    world = World(seed=0)
    sender = CanbenchBus("can0", world=world, bitrate=500_000, node_name="sender")
    frame = can.Message(arbitration_id=0x123, data=bytes(2), is_extended_id=False)
    sender.send_periodic(frame, PERIOD_S)
    pacer = world.pacer = RealtimePacer(world.kernel, 1.0, slice_s=SLICE_S)
    return world, sender, pacer


def paced_part(arrivals):
    """The frames the pacer timed: not the first slice's (due before the wall clock was
    anchored), nor those after the run (a reader then runs virtual time itself, lockstep)."""
    return [(wall, ts) for wall, ts in arrivals if SLICE_S < ts < RUN_S]


def test_a_reader_on_another_thread_gets_no_frame_before_its_end_of_frame():
    world, sender, pacer = paced_world()
    reader = CanbenchBus("can0", world=world, node_name="reader")
    try:
        pacer.start(RUN_S)
        arrivals = paced_part(collect(reader, time.perf_counter() + RUN_S))
        pacer.stop()
    finally:
        reader.shutdown()
        sender.shutdown()
    assert len(arrivals) > 0.5 * RUN_S / PERIOD_S
    assert all(wall >= pacer.wall_of(round(ts * NS_PER_S)) for wall, ts in arrivals)
    # one slice holds ten frames; released at their own instants, not ten at once
    gaps = [b[0] - a[0] for a, b in zip(arrivals, arrivals[1:], strict=False)]
    assert sorted(gaps)[len(gaps) // 2] > PERIOD_S / 4


def test_a_bridge_sends_no_frame_out_before_its_end_of_frame():
    world, sender, pacer = paced_world()
    channel = f"rt-test-{id(world)}"
    outside = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    listener = can.Bus(interface="virtual", channel=channel)
    bridge = WireBridge(world.wire("can0"), outside, world=world)
    try:
        bridge.start()
        pacer.start(RUN_S)
        arrivals = paced_part(collect(listener, time.perf_counter() + RUN_S))
        pacer.stop()
    finally:
        bridge.stop()
        for bus in (outside, listener, sender):
            bus.shutdown()
    assert len(arrivals) > 0.5 * RUN_S / PERIOD_S
    assert all(wall >= pacer.wall_of(round(ts * NS_PER_S)) for wall, ts in arrivals)


def test_the_boot_slice_is_not_counted_late():
    world = World(seed=0)
    pacer = RealtimePacer(world.kernel, 1.0, slice_s=0.005)
    world.kernel.call_at(0, lambda: time.sleep(0.05))  # a slow first slice, as a boot is
    report = pacer.run_for(0.05)
    assert report.late_slices == 0


def test_without_pacing_a_reader_gets_frames_in_virtual_time():
    world = World(seed=0)
    sender = CanbenchBus("can0", world=world, node_name="sender")
    reader = CanbenchBus("can0", world=world, node_name="reader")
    try:
        sender.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False))
        assert reader.recv(0.01) is not None  # lockstep: no wall clock involved
    finally:
        sender.shutdown()
        reader.shutdown()


class FakeWall:
    """A wall clock that moves only when the pacer waits or an event costs time: the pacer's
    schedule is then exact, with no scheduler in the way."""

    EVENT_COST_S = 2e-5

    def __init__(self) -> None:
        self.now = 100.0

    def perf_counter(self) -> float:
        return self.now

    def wait(self, seconds: float) -> bool:
        self.now += max(seconds, 0.0)
        return False

    def is_set(self) -> bool:
        return False


def test_the_pacer_computes_ahead_and_pauses_around_each_release(monkeypatch):
    wall = FakeWall()
    monkeypatch.setattr(realtime, "time", wall)
    world = World(seed=0)
    pacer = RealtimePacer(world.kernel, 1.0, slice_s=0.005)
    pacer._stop = wall  # its waits move the fake wall
    events: list[tuple[int, float]] = []  # (virtual ns, wall instant it ran)
    releases: list[tuple[int, float]] = []

    def frame_for_outside() -> None:  # as a bus read from outside does for each frame
        wall.now += FakeWall.EVENT_COST_S
        events.append((world.kernel.now_ns, wall.now))
        due = pacer.wall_of(world.kernel.now_ns)
        releases.append((world.kernel.now_ns, due))
        pacer.note_release(due)

    def busy() -> None:  # other work of the bench, every 0.1 ms
        wall.now += FakeWall.EVENT_COST_S
        events.append((world.kernel.now_ns, wall.now))

    world.kernel.every(0.001, frame_for_outside, name="frame")
    world.kernel.every(0.0001, busy, name="busy")
    report = pacer.run_for(0.05)
    assert report.late_slices == 0
    paced = [(t_ns, at) for t_ns, at in events if t_ns > pacer.slice_ns]  # after the boot
    # every event is computed before the wall reaches its instant (a slice starts LEAD_S early)
    assert all(at <= pacer.wall_of(t_ns) for t_ns, at in paced)
    # and none runs while a reader takes a frame: from YIELD_S before until RELEASE_S after
    for release in [due for t_ns, due in releases if t_ns > pacer.slice_ns]:
        window = (release - realtime.YIELD_S + FakeWall.EVENT_COST_S, release + realtime.RELEASE_S)
        assert not [at for _, at in paced if window[0] < at < window[1]]

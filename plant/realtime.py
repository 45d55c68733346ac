"""Real-time mode: the same virtual clock, paced to the wall clock at a chosen rate.

At rate 1.0 one virtual second takes one wall second, so external tools (candump, cantools
monitor, another process on a bridge) see traffic at its true pace. The pacer runs the kernel in
small slices and sleeps between them; when the simulation cannot keep up, it records how late
each slice was rather than silently slowing virtual time.

A slice runs ahead of the wall clock (it is computed as fast as it goes, then the pacer waits),
so what leaves the simulation for the outside world is released at frame granularity, not per
slice: `wall_of(t_ns)` maps a virtual instant to the wall (`time.perf_counter()`) instant it
stands for, and python-can readers (`CanbenchBus.recv` outside the kernel's events) and bridges
hold each frame until the wall reaches its end-of-frame instant. The mapping is anchored after
the first slice, so the boot (the first events build state, parse EDS files) is not lateness.

Where the precision of a release goes, and what keeps it:
- a slice's first frames would be computed after their instant if the slice started at it:
  each slice starts `LEAD_S` before its first instant (so the wall trails the virtual clock by
  that much more, and a frame from outside lands that much later in virtual time);
- a timed wait wakes 50-150 us late (timer slack, the scheduler): a reader sleeps to `SPIN_S`
  before the instant and spins the rest (`spin_until`, the GIL held for at most that long);
- a reader woken while the pacer computes waits for the GIL (up to the interpreter's switch
  interval, 5 ms): readers tell the pacer their release instants (`note_release`), and the
  pacer pauses its slice from `YIELD_S` before each until `RELEASE_S` after it, as long as it
  stays ahead of the wall by the pause.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from canbench.plant.kernel import NS_PER_S, Kernel, KernelError

#: a slice starts this long before its first instant: the pacer's own wake-up (~0.1 ms) and
#: its first events (assumed: measured 0.2 ms for a 1 kHz frame's slice, loaded machine)
LEAD_S = 5e-4
#: the last stretch before a release is spun, not slept: a timed wait wakes 50-150 us late
SPIN_S = 1.5e-4
#: the pacer pauses from this long before a release (a reader's spin and its wake-up) ...
YIELD_S = 3e-4
#: ... until this long after it (the reader takes the GIL and the frame)
RELEASE_S = 1e-4


def spin_until(wall: float) -> None:
    """Busy-wait until `time.perf_counter()` reaches `wall`; called within `SPIN_S` of it."""
    while time.perf_counter() < wall:
        pass


@dataclass(frozen=True, slots=True)
class PacingReport:
    virtual_s: float
    wall_s: float
    target_rate: float
    max_lateness_s: float
    late_slices: int
    slices: int

    @property
    def achieved_rate(self) -> float:
        return self.virtual_s / self.wall_s if self.wall_s > 0 else float("inf")


class RealtimePacer:
    """Drives a kernel so that virtual time advances `rate` times as fast as the wall clock."""

    def __init__(self, kernel: Kernel, rate: float = 1.0, slice_s: float = 0.002) -> None:
        if not rate > 0:
            raise KernelError(f"real-time rate must be positive, got {rate}")
        if not slice_s > 0:
            raise KernelError(f"pacing slice must be positive, got {slice_s} s")
        self.kernel = kernel
        self.rate = rate
        self.slice_ns = round(slice_s * NS_PER_S)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._report: PacingReport | None = None
        self.on_slice: Callable[[], None] | None = None
        self._anchor_ns = 0
        self._anchor_wall = 0.0
        #: wall instants at which readers outside the kernel take a frame, oldest first
        self._releases: deque[float] = deque()
        #: True while `run_for` paces: `wall_of` is meaningful
        self.pacing = False

    def wall_of(self, time_ns: int) -> float:
        """The `time.perf_counter()` instant virtual time `time_ns` stands for while pacing."""
        return self._anchor_wall + (time_ns - self._anchor_ns) / NS_PER_S / self.rate

    def _anchor(self, time_ns: int, wall: float) -> None:
        self._anchor_ns, self._anchor_wall = time_ns, wall

    def note_release(self, wall: float) -> None:
        """A reader outside the kernel takes a frame at `wall` (called from a kernel event, so
        from the pacer's thread): the pacer does not compute across that instant."""
        releases = self._releases
        if not releases or wall > releases[-1]:
            releases.append(wall)

    def _release_near(self) -> bool:
        """The kernel's stop predicate while pacing: a release is within `YIELD_S`."""
        releases = self._releases
        if not releases:
            return False
        now = time.perf_counter()
        while releases and releases[0] + RELEASE_S <= now:
            releases.popleft()
        return bool(releases) and releases[0] - now <= YIELD_S

    def _run_slice(self, target_ns: int) -> None:
        """Run the kernel to `target_ns`, paused around the releases due meanwhile."""
        kernel = self.kernel
        while kernel.run_until_ns(target_ns, self._release_near):
            release = self._releases.popleft()
            now = time.perf_counter()
            pause = release + RELEASE_S - now
            if pause > 0 and self.wall_of(kernel.now_ns) - now > pause:
                self._stop.wait(pause)  # ahead of the wall by more than the pause: yield

    # -- blocking use -------------------------------------------------------------------------
    def run_for(self, seconds: float) -> PacingReport:
        """Pace the kernel for `seconds` of virtual time (or until `stop()`), then report."""
        start_ns = self.kernel.now_ns
        end_ns = start_ns + round(seconds * NS_PER_S)
        wall_start = time.perf_counter()
        self._anchor(start_ns, wall_start + LEAD_S)
        self._releases.clear()
        self.pacing = True
        max_late = 0.0
        late = slices = 0
        try:
            while not self._stop.is_set() and self.kernel.now_ns < end_ns:
                target_ns = min(self.kernel.now_ns + self.slice_ns, end_ns)
                self._run_slice(target_ns)
                slices += 1
                if slices == 1:  # the boot: the wall clock starts when it is done
                    self._anchor(target_ns, time.perf_counter() + LEAD_S)
                    self._releases.clear()  # the boot's frames: due at once on the new anchor
                if self.on_slice is not None:
                    self.on_slice()
                ahead = self.wall_of(target_ns) - time.perf_counter()
                if ahead > LEAD_S:
                    self._stop.wait(ahead - LEAD_S)  # the next slice starts LEAD_S early
                elif ahead < 0 and slices > 1:
                    late += 1
                    max_late = max(max_late, -ahead)
        finally:
            self.pacing = False
            self._releases.clear()
        self._report = PacingReport(
            virtual_s=(self.kernel.now_ns - start_ns) / NS_PER_S,
            wall_s=time.perf_counter() - wall_start,
            target_rate=self.rate,
            max_lateness_s=max_late,
            late_slices=late,
            slices=slices,
        )
        return self._report

    # -- background use -----------------------------------------------------------------------
    def start(self, seconds: float = float("inf")) -> None:
        """Pace in a background thread (for bridges and scripts that block on `recv`)."""
        if self._thread is not None:
            raise KernelError("this pacer is already running")
        duration = seconds if seconds != float("inf") else 1e9
        self._thread = threading.Thread(
            target=self.run_for, args=(duration,), name="canbench-pacer", daemon=True
        )
        self._thread.start()

    @property
    def report(self) -> PacingReport | None:
        """The report of the last finished `run_for`, if any."""
        return self._report

    @property
    def running(self) -> bool:
        """Started in the background and not stopped. Past its duration the kernel stands
        still, but the world stays in real time: a reader waits on the wall clock instead of
        running virtual time itself (lockstep) until `stop()`."""
        return self._thread is not None

    def stop(self) -> PacingReport | None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        return self._report

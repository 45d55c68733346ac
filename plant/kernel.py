"""The discrete-event kernel: one virtual clock for firmware ticks, bus events and plant steps.

Time is an integer count of nanoseconds, so no float drift accumulates over long runs. Events are
ordered by time, then priority, then the order in which they were scheduled, which makes every
run with the same seed replay the same order of events.

The queue is a list of the pending events themselves, kept sorted latest first, so the next
event is popped off the end; a new one is placed by bisection on its key (time and priority
packed into one int), after every event of its key already queued, which keeps scheduling
order at one instant. Every queued thing is an `_Event`: a periodic task is its own event and
re-queues itself, so a tick allocates nothing; a one-shot `call_at` queues its `EventHandle`.
Compiled, a comparison is a machine-word compare of native fields (the keys stay below 2**62),
where heapq compared boxed ints through the object protocol, with a dict of buckets to keep
equal keys in order. An insertion moves the later events along, which costs little for the
tens of events a bench keeps pending. A cancelled event stays queued, flagged, until it is
due.

The kernel is single-threaded by design; `lock` serialises access for code that drives it from
other threads (python-can notifiers, the real-time pacer, bridges).
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable
from typing import Final

import numpy as np

from canbench.plant.rounding import round_half_even

NS_PER_S: Final = 1_000_000_000

#: Event priorities at the same instant: the wire settles frames before timers fire, so a frame
#: that ends exactly on a tick is already in the receiver's FIFO when the tick reads it.
PRIORITY_WIRE: Final = 0
PRIORITY_DEFAULT: Final = 10
PRIORITY_PLANT: Final = 20


def seconds_to_ns(seconds: float) -> int:
    """Convert seconds to integer nanoseconds, rounding to the nearest nanosecond."""
    return round_half_even(seconds * NS_PER_S)


class KernelError(ValueError):
    """A kernel was asked for something impossible (time travel, a bad period)."""


# An event's key: time_ns above priority, so keys order as the (time, priority) pairs would.
# (Final: compiled, they are C constants rather than a module-dict lookup per event)
_PRIORITY_BITS: Final = 8
MAX_PRIORITY: Final = (1 << _PRIORITY_BITS) - 1
#: the latest instant a key can hold as a machine-word int (2**54 ns: 208 days)
MAX_TIME_NS: Final = (1 << (62 - _PRIORITY_BITS)) - 1


class _Event:
    """A pending (or spent) event in the kernel's queue: what runs, and where it sorts."""

    def __init__(self) -> None:
        self._key = -1  # time_ns << _PRIORITY_BITS | priority, set when queued
        self._queued = False
        self._cancelled = False

    def _run(self) -> None:
        raise NotImplementedError


def _insert(queue: list[_Event], event: _Event) -> None:
    """Put `event` into `queue`, kept latest first: after every event of a later key, before
    those of its own key (scheduled earlier, so due first) and of earlier keys."""
    key = event._key
    low, high = 0, len(queue)
    while low < high:
        middle = (low + high) >> 1
        if queue[middle]._key > key:
            low = middle + 1
        else:
            high = middle
    queue.insert(low, event)


class EventHandle(_Event):
    """What `call_at` returns, the queued event itself: lets the caller cancel it."""

    def __init__(self, callback: Callable[[], None]) -> None:
        super().__init__()
        self._callback = callback

    def _run(self) -> None:
        self._callback()

    @property
    def time_ns(self) -> int:
        return self._key >> _PRIORITY_BITS

    @property
    def pending(self) -> bool:
        return self._queued and not self._cancelled

    def cancel(self) -> None:
        """A no-op if the event already ran or was cancelled."""
        self._cancelled = True


class Timer(_Event):
    """A one-shot event armed again after each time it runs: one object for a callback that
    recurs at irregular instants (the wire's arbitration and end of frame), where `call_at`
    would build a handle per event."""

    def __init__(self, kernel: Kernel, callback: Callable[[], None], priority: int) -> None:
        super().__init__()
        self._kernel = kernel
        self._callback = callback
        self._priority = priority

    @property
    def armed(self) -> bool:
        return self._queued

    def arm_at(self, time_ns: int) -> None:
        if self._queued:
            raise KernelError("timer is already armed")
        kernel = self._kernel
        kernel._enqueue(self, kernel._key_of(time_ns, self._priority))

    def _run(self) -> None:
        self._callback()


class Kernel:
    """Virtual time, an event queue, and the seeded random streams of one simulation run."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.lock = threading.RLock()
        #: pending events (cancelled ones flagged), latest first: the next one is the last
        self._queue: list[_Event] = []
        self._now_ns = 0
        self._running_thread: int | None = None
        self._stop_requested = False

    # -- time ---------------------------------------------------------------------------------
    @property
    def now_ns(self) -> int:
        return self._now_ns

    @property
    def now_s(self) -> float:
        return self._now_ns / NS_PER_S

    @property
    def in_event(self) -> bool:
        """True while this thread is executing an event callback (time cannot be advanced)."""
        return self._running_thread == threading.get_ident()

    def next_event_ns(self) -> int | None:
        """The time of the earliest pending event, or None if the queue is empty."""
        queue = self._queue
        while queue and queue[-1]._cancelled:
            queue.pop()._queued = False
        return queue[-1]._key >> _PRIORITY_BITS if queue else None

    # -- scheduling ---------------------------------------------------------------------------
    def call_at(
        self, time_ns: int, callback: Callable[[], None], priority: int = PRIORITY_DEFAULT
    ) -> EventHandle:
        handle = EventHandle(callback)
        self._enqueue(handle, self._key_of(time_ns, priority))
        return handle

    def timer(self, callback: Callable[[], None], priority: int = PRIORITY_DEFAULT) -> Timer:
        """A re-armable one-shot event (`Timer.arm_at`), for hot paths."""
        if not 0 <= priority <= MAX_PRIORITY:
            raise KernelError(f"event priority must be in 0..{MAX_PRIORITY}, got {priority}")
        return Timer(self, callback, priority)

    def _key_of(self, time_ns: int, priority: int) -> int:
        if time_ns < self._now_ns:
            raise KernelError(f"cannot schedule at {time_ns} ns: the clock is at {self._now_ns} ns")
        if not 0 <= priority <= MAX_PRIORITY:
            raise KernelError(f"event priority must be in 0..{MAX_PRIORITY}, got {priority}")
        if time_ns > MAX_TIME_NS:
            raise KernelError(f"cannot schedule at {time_ns} ns: the clock ends at {MAX_TIME_NS}")
        return time_ns << _PRIORITY_BITS | priority

    def _enqueue(self, event: _Event, key: int) -> None:
        event._key = key
        event._queued = True
        event._cancelled = False
        _insert(self._queue, event)

    def call_later(
        self, delay_s: float, callback: Callable[[], None], priority: int = PRIORITY_DEFAULT
    ) -> EventHandle:
        if delay_s < 0:
            raise KernelError(f"delay must not be negative, got {delay_s} s")
        return self.call_at(self._now_ns + seconds_to_ns(delay_s), callback, priority)

    def every(
        self,
        period_s: float,
        handler: Callable[[], None],
        *,
        offset_s: float = 0.0,
        drift_ppm: float = 0.0,
        jitter_s: float = 0.0,
        name: str = "task",
        priority: int = PRIORITY_DEFAULT,
    ) -> PeriodicTask:
        """Declare a periodic task (Drake's DeclarePeriodicDiscreteUpdateEvent, in spirit)."""
        return PeriodicTask(
            self,
            handler,
            period_s=period_s,
            offset_s=offset_s,
            drift_ppm=drift_ppm,
            jitter_s=jitter_s,
            name=name,
            priority=priority,
        )

    def rng(self, name: str) -> np.random.Generator:
        """A random stream derived from the run's seed and a stable name.

        Each component gets its own stream, so adding a noisy sensor does not shift the noise
        every other component sees.
        """
        digest = hashlib.sha256(f"{self.seed}:{name}".encode()).digest()
        return np.random.default_rng(int.from_bytes(digest[:8], "little"))

    # -- running ------------------------------------------------------------------------------
    def run_until_ns(self, end_ns: int, predicate: Callable[[], object] | None = None) -> bool:
        """Run events up to and including `end_ns`; stop early once `predicate()` holds.

        Returns True if the predicate became true (checked after each event), else False. The
        clock ends at `end_ns` unless stopped early, in which case it stays at the last event.
        """
        if end_ns < self._now_ns:
            raise KernelError(f"cannot run back to {end_ns} ns: the clock is at {self._now_ns} ns")
        with self.lock:
            if self.in_event:
                raise KernelError("cannot advance time from inside an event callback")
            if predicate is not None and predicate():
                return True
            self._stop_requested = False
            queue = self._queue
            past_end = (end_ns + 1) << _PRIORITY_BITS  # the first key after end_ns
            self._running_thread = threading.get_ident()
            try:
                while queue:
                    event = queue[-1]
                    key = event._key
                    if key >= past_end:
                        break
                    queue.pop()  # it leaves the queue before it runs
                    event._queued = False
                    if event._cancelled:
                        continue
                    self._now_ns = key >> _PRIORITY_BITS
                    event._run()
                    if predicate is not None and predicate():
                        return True
                    if self._stop_requested:
                        return False
                self._now_ns = end_ns
                return False
            finally:
                self._running_thread = None

    def run_for(self, seconds: float) -> None:
        if seconds < 0:
            raise KernelError(f"run_for needs a non-negative duration, got {seconds} s")
        self.run_until_ns(self._now_ns + seconds_to_ns(seconds))

    def run_until(self, predicate: Callable[[], object], timeout_s: float) -> bool:
        """Run until `predicate()` holds or `timeout_s` of virtual time pass; True if it held."""
        if timeout_s < 0:
            raise KernelError(f"timeout must not be negative, got {timeout_s} s")
        return self.run_until_ns(self._now_ns + seconds_to_ns(timeout_s), predicate)

    def request_stop(self) -> None:
        """Ask a running `run_*` call to return after the current event (e.g. on SIGINT)."""
        self._stop_requested = True


class PeriodicTask(_Event):
    """A handler called every period on the virtual clock, optionally drifting and jittering.

    Clock drift models a node's oscillator: a +100 ppm crystal ticks 100 ppm fast, so its nominal
    period is 1e-4 shorter in true (kernel) time. Jitter delays each activation by a seeded
    uniform amount in [0, jitter_s) without accumulating into the schedule.
    """

    def __init__(
        self,
        kernel: Kernel,
        handler: Callable[[], None],
        *,
        period_s: float,
        offset_s: float = 0.0,
        drift_ppm: float = 0.0,
        jitter_s: float = 0.0,
        name: str = "task",
        priority: int = PRIORITY_DEFAULT,
    ) -> None:
        if period_s <= 0:
            raise KernelError(f"task {name!r}: period must be positive, got {period_s} s")
        if offset_s < 0 or jitter_s < 0:
            raise KernelError(f"task {name!r}: offset and jitter must not be negative")
        if not -1e6 < drift_ppm < 1e6:
            raise KernelError(f"task {name!r}: drift of {drift_ppm} ppm is not a clock")
        if not 0 <= priority <= MAX_PRIORITY:
            raise KernelError(f"task {name!r}: priority must be in 0..{MAX_PRIORITY}")
        super().__init__()
        self.kernel = kernel
        self.handler = handler
        self.name = name
        self.priority = priority
        self.period_s = period_s
        self.drift_ppm = drift_ppm
        self.jitter_s = jitter_s
        self.ticks = 0
        self._period_ns = round_half_even(period_s * NS_PER_S / (1.0 + drift_ppm * 1e-6))
        if self._period_ns <= 0:
            raise KernelError(f"task {name!r}: period {period_s} s is below 1 ns")
        self._jitter_ns = seconds_to_ns(jitter_s)
        self._rng = kernel.rng(f"jitter:{name}") if self._jitter_ns > 0 else None
        self._next_nominal_ns = kernel.now_ns + seconds_to_ns(offset_s)
        self._schedule(self._next_nominal_ns)

    @property
    def running(self) -> bool:
        return not self._cancelled

    def _schedule(self, when: int) -> None:
        """Queue the activation due at nominal time `when`, plus its jitter (now, if past)."""
        if self._rng is not None:
            when += int(self._rng.integers(0, self._jitter_ns))
        kernel = self.kernel
        now = kernel._now_ns
        kernel._enqueue(self, kernel._key_of(when if when > now else now, self.priority))

    def _run(self) -> None:
        self._next_nominal_ns = when = self._next_nominal_ns + self._period_ns
        self._schedule(when)
        self.ticks += 1
        self._tick()

    def _tick(self) -> None:
        """One activation (a subclass's override is a direct call once compiled)."""
        self.handler()

    def stop(self) -> None:
        self._cancelled = True

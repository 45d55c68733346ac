"""The discrete-event kernel: one virtual clock for firmware ticks, bus events and plant steps.

Time is an integer count of nanoseconds, so no float drift accumulates over long runs. Events are
ordered by (time, priority, sequence number): the sequence number is the order in which events
were scheduled, which makes every run with the same seed replay the same order of events.

The queue is a heap of plain ints, each event's key with those three packed into it, and a dict
from key to callback. An int compares in one C call where a list entry took four (equality,
then order, of its first items), and the heap's compares were a tenth of a gripper bench's run.

The kernel is single-threaded by design; `lock` serialises access for code that drives it from
other threads (python-can notifiers, the real-time pacer, bridges).
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable
from heapq import heappop, heappush
from typing import Final

import numpy as np

NS_PER_S: Final = 1_000_000_000

#: Event priorities at the same instant: the wire settles frames before timers fire, so a frame
#: that ends exactly on a tick is already in the receiver's FIFO when the tick reads it.
PRIORITY_WIRE: Final = 0
PRIORITY_DEFAULT: Final = 10
PRIORITY_PLANT: Final = 20


def seconds_to_ns(seconds: float) -> int:
    """Convert seconds to integer nanoseconds, rounding to the nearest nanosecond."""
    return round(seconds * NS_PER_S)


class KernelError(ValueError):
    """A kernel was asked for something impossible (time travel, a bad period)."""


# An event's key: time_ns, then priority, then seq, each in its own bit field, so keys order as
# the (time, priority, seq) tuples would.
# (Final: compiled, they are C constants rather than a module-dict lookup per event)
_SEQ_BITS: Final = 40  # 1.1e12 events: 35 years of a 1 MHz event rate
_PRIORITY_BITS: Final = 8
_TIME_SHIFT: Final = _SEQ_BITS + _PRIORITY_BITS
MAX_PRIORITY: Final = (1 << _PRIORITY_BITS) - 1


def _time_of(key: int) -> int:
    return key >> _TIME_SHIFT


class EventHandle:
    """What `call_at` returns: lets the caller cancel a pending event."""

    def __init__(self, kernel: Kernel, key: int) -> None:
        self._kernel = kernel
        self._key = key

    @property
    def time_ns(self) -> int:
        return _time_of(self._key)

    @property
    def pending(self) -> bool:
        return self._key in self._kernel._callbacks

    def cancel(self) -> None:
        self._kernel.cancel(self._key)


class Kernel:
    """Virtual time, an event queue, and the seeded random streams of one simulation run."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.lock = threading.RLock()
        self._queue: list[int] = []  # a heap of event keys
        self._callbacks: dict[int, Callable[[], None]] = {}  # pending events only
        self._seq = 0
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
        queue, callbacks = self._queue, self._callbacks
        while queue and queue[0] not in callbacks:
            heappop(queue)
        return _time_of(queue[0]) if queue else None

    # -- scheduling ---------------------------------------------------------------------------
    def call_at(
        self, time_ns: int, callback: Callable[[], None], priority: int = PRIORITY_DEFAULT
    ) -> EventHandle:
        return EventHandle(self, self.push(time_ns, callback, priority))

    def push(self, time_ns: int, callback: Callable[[], None], priority: int) -> int:
        """`call_at` without the handle object, for hot paths: returns the event's key, which
        `cancel` takes."""
        if time_ns < self._now_ns:
            raise KernelError(f"cannot schedule at {time_ns} ns: the clock is at {self._now_ns} ns")
        if not 0 <= priority <= MAX_PRIORITY:
            raise KernelError(f"event priority must be in 0..{MAX_PRIORITY}, got {priority}")
        return self._queue_event(time_ns, priority, callback)

    def _queue_event(self, time_ns: int, priority: int, callback: Callable[[], None]) -> int:
        self._seq = seq = self._seq + 1
        if seq >> _SEQ_BITS:
            raise KernelError(f"more than {(1 << _SEQ_BITS) - 1} events in one run")
        key = (((time_ns << _PRIORITY_BITS) | priority) << _SEQ_BITS) | seq
        self._callbacks[key] = callback
        heappush(self._queue, key)
        return key

    def cancel(self, key: int) -> None:
        """Drop the pending event `key` (a no-op if it already ran or was cancelled); its key
        leaves the heap when it reaches the top."""
        self._callbacks.pop(key, None)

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
            queue, callbacks = self._queue, self._callbacks
            past_end = (end_ns + 1) << _TIME_SHIFT  # the first key after end_ns
            self._running_thread = threading.get_ident()
            try:
                while queue and queue[0] < past_end:
                    key = heappop(queue)
                    callback = callbacks.pop(key, None)
                    if callback is None:  # cancelled
                        continue
                    self._now_ns = key >> _TIME_SHIFT
                    callback()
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


class PeriodicTask:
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
        self.kernel = kernel
        self.handler = handler
        self.name = name
        self.priority = priority
        self.period_s = period_s
        self.drift_ppm = drift_ppm
        self.jitter_s = jitter_s
        self.ticks = 0
        self._period_ns = round(period_s * NS_PER_S / (1.0 + drift_ppm * 1e-6))
        if self._period_ns <= 0:
            raise KernelError(f"task {name!r}: period {period_s} s is below 1 ns")
        self._jitter_ns = seconds_to_ns(jitter_s)
        self._rng = kernel.rng(f"jitter:{name}") if jitter_s > 0 else None
        self._next_nominal_ns = kernel.now_ns + seconds_to_ns(offset_s)
        self._key: int | None = None
        self._fire_callback = self._fire  # one bound method, not a new one per activation
        self._schedule(self._next_nominal_ns)

    @property
    def running(self) -> bool:
        return self._key is not None

    def _schedule(self, when: int) -> None:
        """Queue the activation due at nominal time `when` (a jittered or late time is never
        in the past, the priority was checked at construction)."""
        if self._rng is not None:
            when += int(self._rng.integers(0, self._jitter_ns))
        kernel = self.kernel
        now = kernel._now_ns
        when = when if when > now else now
        self._key = kernel._queue_event(when, self.priority, self._fire_callback)

    def _fire(self) -> None:
        self._next_nominal_ns = when = self._next_nominal_ns + self._period_ns
        self._schedule(when)
        self.ticks += 1
        self.handler()

    def stop(self) -> None:
        if self._key is not None:
            self.kernel.cancel(self._key)
            self._key = None

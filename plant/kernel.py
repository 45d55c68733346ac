"""The discrete-event kernel: one virtual clock for firmware ticks, bus events and plant steps.

Time is an integer count of nanoseconds, so no float drift accumulates over long runs. Events are
ordered by time, then priority, then the order in which they were scheduled, which makes every
run with the same seed replay the same order of events.

The queue is a heap of distinct event keys, time and priority packed into one int, and a dict
from each key to its callbacks in the order they were scheduled. The keys stay below 2**62, the
machine-word ints compiled code computes with inline: a key that also packed a sequence number
was a heap-allocated big int, and building, shifting, hashing and comparing those was a fifth
of a gripper bench's run. Once scheduled, a key travels as the one Python int object (typed
`object`) that the heap, the dict and the task or handle share: compiled code computes a key
unboxed, and each boxing of it allocates a new int.

The kernel is single-threaded by design; `lock` serialises access for code that drives it from
other threads (python-can notifiers, the real-time pacer, bridges).
"""

from __future__ import annotations

import hashlib
import heapq
import threading
from collections.abc import Callable
from typing import Final, cast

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


# An event's key: time_ns above priority, so keys order as the (time, priority) pairs would.
# (Final: compiled, they are C constants rather than a module-dict lookup per event)
_PRIORITY_BITS: Final = 8
MAX_PRIORITY: Final = (1 << _PRIORITY_BITS) - 1
#: the latest instant a key can hold as a machine-word int (2**54 ns: 208 days)
MAX_TIME_NS: Final = (1 << (62 - _PRIORITY_BITS)) - 1
#: heapq's functions held as C constants rather than looked up in the module at every event,
#: typed for the boxed keys the heap holds (ints, which heapq compares as they are)
_heappush: Final = cast(Callable[[list[object], object], None], heapq.heappush)
_heappop: Final = cast(Callable[[list[object]], object], heapq.heappop)


def _time_of(key: object) -> int:
    return cast(int, key) >> _PRIORITY_BITS


class EventHandle:
    """What `call_at` returns: lets the caller cancel a pending event.

    The handle is itself the queued callback, so it can never be mistaken for another event
    scheduled later at the same instant with the same callback.
    """

    def __init__(self, kernel: Kernel, key: object, callback: Callable[[], None]) -> None:
        self._kernel = kernel
        self._key = key
        self._callback = callback

    def __call__(self) -> None:
        self._callback()

    @property
    def time_ns(self) -> int:
        return _time_of(self._key)

    @property
    def pending(self) -> bool:
        return self._kernel.is_pending(self._key, self)

    def cancel(self) -> None:
        self._kernel.cancel(self._key, self)


class Kernel:
    """Virtual time, an event queue, and the seeded random streams of one simulation run."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.lock = threading.RLock()
        self._queue: list[object] = []  # a heap of the distinct keys of pending events
        #: key -> the callbacks due at it, in scheduling order (pending events only)
        self._buckets: dict[object, list[Callable[[], None]]] = {}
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
        queue, buckets = self._queue, self._buckets
        while queue and not buckets[queue[0]]:
            del buckets[_heappop(queue)]  # every event at that key was cancelled
        return _time_of(queue[0]) if queue else None

    # -- scheduling ---------------------------------------------------------------------------
    def call_at(
        self, time_ns: int, callback: Callable[[], None], priority: int = PRIORITY_DEFAULT
    ) -> EventHandle:
        key: object = self._key_of(time_ns, priority)
        handle = EventHandle(self, key, callback)
        self._enqueue(key, handle)
        return handle

    def push(self, time_ns: int, callback: Callable[[], None], priority: int) -> object:
        """`call_at` without the handle object, for hot paths: returns the event's key, which
        `cancel` takes with the same callback."""
        key: object = self._key_of(time_ns, priority)
        self._enqueue(key, callback)
        return key

    def _key_of(self, time_ns: int, priority: int) -> int:
        if time_ns < self._now_ns:
            raise KernelError(f"cannot schedule at {time_ns} ns: the clock is at {self._now_ns} ns")
        if not 0 <= priority <= MAX_PRIORITY:
            raise KernelError(f"event priority must be in 0..{MAX_PRIORITY}, got {priority}")
        if time_ns > MAX_TIME_NS:
            raise KernelError(f"cannot schedule at {time_ns} ns: the clock ends at {MAX_TIME_NS}")
        return time_ns << _PRIORITY_BITS | priority

    def _enqueue(self, key: object, callback: Callable[[], None]) -> None:
        bucket = self._buckets.get(key)
        if bucket is None:
            self._buckets[key] = [callback]
            _heappush(self._queue, key)
        else:
            bucket.append(callback)

    def is_pending(self, key: object, callback: Callable[[], None]) -> bool:
        bucket = self._buckets.get(key)
        return bucket is not None and any(pending is callback for pending in bucket)

    def cancel(self, key: object, callback: Callable[[], None]) -> None:
        """Drop the pending event `callback` at `key` (a no-op if it already ran or was
        cancelled); an emptied key leaves the heap when it reaches the top."""
        bucket = self._buckets.get(key)
        if bucket is not None:
            for index, pending in enumerate(bucket):
                if pending is callback:
                    del bucket[index]
                    return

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
            queue, buckets = self._queue, self._buckets
            past_end = (end_ns + 1) << _PRIORITY_BITS  # the first key after end_ns
            self._running_thread = threading.get_ident()
            try:
                while queue:
                    entry = queue[0]
                    key = cast(int, entry)
                    if key >= past_end:
                        break
                    bucket = buckets[entry]
                    if len(bucket) > 1:
                        callback = bucket.pop(0)
                    else:  # the key's last event: it leaves the queue before it runs
                        _heappop(queue)
                        del buckets[entry]
                        if not bucket:  # cancelled
                            continue
                        callback = bucket[0]
                    self._now_ns = key >> _PRIORITY_BITS
                    if isinstance(callback, PeriodicTask):
                        callback._fire()  # compiled, a direct call: most events are tasks
                    else:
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
        self._key: object = None  # the pending activation's key, None when stopped
        self._schedule(self._next_nominal_ns)

    @property
    def running(self) -> bool:
        return self._key is not None

    def _schedule(self, when: int) -> None:
        """Queue the activation due at nominal time `when`, plus its jitter (now, if past)."""
        if self._rng is not None:
            when += int(self._rng.integers(0, self._jitter_ns))
        kernel = self.kernel
        now = kernel._now_ns
        key: object = kernel._key_of(when if when > now else now, self.priority)
        self._key = key
        kernel._enqueue(key, self)  # the task is its own queued callback

    def __call__(self) -> None:
        self._fire()

    def _fire(self) -> None:
        self._next_nominal_ns = when = self._next_nominal_ns + self._period_ns
        self._schedule(when)
        self.ticks += 1
        self._tick()

    def _tick(self) -> None:
        """One activation (a subclass's override is a direct call once compiled)."""
        self.handler()

    def stop(self) -> None:
        if self._key is not None:
            self.kernel.cancel(self._key, self)
            self._key = None

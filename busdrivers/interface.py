"""The `canbench` python-can interface: `can.Bus(interface="canbench", channel="can0")`.

A bus is one node on a simulated wire of the active world (see `registry`). It follows
python-can's backend shape: the public `recv()` of `BusABC` calls `_recv_internal()`, filters are
applied in the node's CAN controller (so they count as hardware filters), and `send_periodic`
runs on the virtual clock.

Time: in lockstep use (the default) a `recv(timeout)` that finds no frame runs the simulation
forward until a frame arrives or `timeout` seconds of virtual time have passed; when a real-time
pacer drives the world from another thread, `recv` waits on the wall clock instead. Inside a
kernel event (a bench's periodic task polling its bus) `recv` never advances time.

Threads: when more than one thread uses a world's buses (python-can's `Notifier` receives while
another thread sends, as in the `canopen` library), a free-running lockstep `recv` would race the
other thread: virtual time would run on, by whole seconds, while that thread works on the frame
it was just given, and its answer would come late (or after a CiA 301 timeout). There is no way to
see that the other thread is done, so such a `recv` runs virtual time at most
`world.threaded_lockstep_rate` times as fast as the wall clock, in short slices with the kernel
released between them: the other thread's frames go out within a slice of when it acts.
"""

from __future__ import annotations

import itertools
import threading
import time
import weakref
from collections import deque
from collections.abc import Sequence
from typing import Any

import can
from can import BusABC, BusState, CanProtocol

from canbench.busdrivers.cyclic import VirtualCyclicSendTask
from canbench.busdrivers.registry import active_world
from canbench.plant.can.controller import CanController, acceptance_filters
from canbench.plant.can.fault_confinement import ErrorState
from canbench.plant.can.message import Frame, as_message
from canbench.plant.faultable import FaultOption
from canbench.plant.kernel import MAX_TIME_NS, NS_PER_S
from canbench.plant.realtime import SPIN_S, spin_until
from canbench.plant.world import World

DEFAULT_RX_QUEUE_SIZE = 65_536
#: virtual time run at once by a lockstep recv beside other threads (see the module docstring)
THREADED_SLICE_NS = 1_000_000
_node_numbers = itertools.count(1)
#: buses made and not yet shut down: python-can style leak checks (the pytest plugin) read it
_open_buses: weakref.WeakSet[CanbenchBus] = weakref.WeakSet()


def open_buses() -> list[CanbenchBus]:
    """Every CanbenchBus made in this process and not shut down yet."""
    return list(_open_buses)


BUS_STATES = {
    ErrorState.ERROR_ACTIVE: BusState.ACTIVE,
    ErrorState.ERROR_PASSIVE: BusState.PASSIVE,
    ErrorState.BUS_OFF: BusState.ERROR,
}


class InvalidFrameError(can.CanOperationError, ValueError):
    """A frame that no CAN controller would transmit (bad id, length, FD remote frame...)."""


class CanbenchBus(BusABC):
    """A python-can bus attached to a simulated `CanWire`; with a `WIRE@ADDRESS` channel, a
    `ServedBus` on a wire that `canbench serve` runs in another process."""

    def __new__(cls, channel: str = "can0", *args: Any, **kwargs: Any) -> Any:
        if "@" in str(channel):
            from canbench.busdrivers.served_bus import open_served_bus

            return open_served_bus(str(channel), *args, **kwargs)
        return super().__new__(cls)

    def __init__(
        self,
        channel: str = "can0",
        can_filters: can.typechecking.CanFilters | None = None,
        *,
        bitrate: int | None = None,
        data_bitrate: int | None = None,
        fd: bool = False,
        receive_own_messages: bool = False,
        rx_queue_size: int = DEFAULT_RX_QUEUE_SIZE,
        world: World | None = None,
        node_name: str | None = None,
        mailboxes: int = 3,
        tx_queue_len: int = 1024,
        **kwargs: Any,
    ) -> None:
        if rx_queue_size < 0:
            raise can.CanInitializationError("rx_queue_size must not be negative")
        self.world = world if world is not None else active_world()
        self.kernel = self.world.kernel
        try:
            self.wire = self.world.wire(str(channel), bitrate, data_bitrate)
            self.controller = CanController(
                node_name or f"{channel}-bus{next(_node_numbers)}",
                mailboxes=mailboxes,
                tx_queue_len=tx_queue_len,
                loopback=receive_own_messages,
            )
        except ValueError as exc:
            raise can.CanInitializationError(str(exc)) from exc
        self.channel = str(channel)
        self.channel_info = f"canbench wire {self.channel} ({self.wire.bitrate_bps} bit/s)"
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self._rx: deque[can.Message] = deque()
        #: per frame in _rx: the wall instant of its end of frame while paced, else 0.0
        self._due: deque[float] = deque()
        self._rx_limit = rx_queue_size
        self.rx_overruns = 0
        self._arrived = threading.Condition()
        self._waiters = 0
        #: a thread has waited on the wall clock for this bus's frames (paced, outside the
        #: kernel): the pacer is told when each frame is released
        self._read_outside = False
        self.controller.add_rx_handler(self._on_frame)
        with self.kernel.lock:
            self.wire.attach(self.controller)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        _open_buses.add(self)

    # -- receive ------------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Wait up to `timeout` seconds of virtual time for a frame.

        `BusABC.recv` re-measures the timeout on the wall clock between attempts, which would
        run virtual time far past the timeout; filtering happens in the controller, so one call
        of `_recv_internal` is the whole answer here. A poll with timeout 0 (a periodic task's,
        mostly on an empty queue) and a waiting frame return at once.
        """
        if not self._is_shutdown:
            if self._rx and self._ready():
                return self._pop()
            if timeout is not None and timeout <= 0:
                return None
        msg, _ = self._recv_internal(timeout)
        return msg

    def _on_frame(self, frame: Frame) -> None:
        if self._rx_limit and len(self._rx) >= self._rx_limit:
            self.rx_overruns += 1  # SocketCAN drops on a full receive buffer and counts it
            return
        pacer = self.world.pacer
        due = 0.0
        if pacer is not None and pacer.pacing:
            due = pacer.wall_of(self.kernel.now_ns)
            if self._read_outside:
                pacer.note_release(due)
        # _due first: a reader on another thread that sees a frame in _rx finds its due time
        self._due.append(due)
        self._rx.append(as_message(frame))  # each bus its own Message: its user may change it
        if self._waiters:
            with self._arrived:
                self._arrived.notify_all()

    def _ready(self) -> bool:
        """The oldest frame may be read now: at once in virtual time (lockstep, or inside a
        kernel event), and on the wall clock (paced, read from another thread) once the wall
        has reached its end-of-frame instant: the pacer runs a slice ahead of the wall."""
        due = self._due[0]
        return not due or self.kernel.in_event or time.perf_counter() >= due

    def _pop(self) -> can.Message:
        self._due.popleft()
        return self._rx.popleft()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_open()
        if self._rx and self._ready():
            return self._pop(), True
        if timeout is not None and timeout <= 0:
            return None, True
        if self.kernel.in_event:
            return None, True  # firmware polling its FIFO inside a tick
        if self.world.paced:
            return self._wait_wall(timeout), True
        self._note_thread()
        if self._threaded():
            return self._advance_beside_threads(timeout), True
        return self._advance(timeout), True

    def _note_thread(self) -> None:
        """The calling thread uses this world's buses (the set is shared: under the lock)."""
        if not self.kernel.in_event:
            with self.kernel.lock:
                self.world.bus_threads.add(threading.current_thread())

    def _threaded(self) -> bool:
        """More than one live thread uses this world's buses (a Notifier beside a sender)."""
        with self.kernel.lock:
            return sum(1 for thread in self.world.bus_threads if thread.is_alive()) > 1

    def _advance(self, timeout: float | None) -> can.Message | None:
        """Lockstep: run virtual time until a frame arrives or the timeout passes."""
        kernel = self.kernel
        with kernel.lock:
            if timeout is None:
                # Block "forever": until a frame comes or nothing is left that could send one.
                while not self._rx and (next_ns := kernel.next_event_ns()) is not None:
                    kernel.run_until_ns(next_ns, lambda: bool(self._rx))
            else:
                end_ns = kernel.now_ns + round(timeout * NS_PER_S)
                kernel.run_until_ns(end_ns, lambda: bool(self._rx))
        return self._pop() if self._rx else None

    def _advance_beside_threads(self, timeout: float | None) -> can.Message | None:
        """Lockstep beside other threads: `_advance`, paced to at most the threaded rate."""
        kernel = self.kernel
        rate = self.world.threaded_lockstep_rate
        start_ns, start_wall = kernel.now_ns, time.perf_counter()
        end_ns = MAX_TIME_NS if timeout is None else start_ns + round(timeout * NS_PER_S)
        # a pacer that starts meanwhile drives the kernel from then on: one driver at a time
        while not self._rx and kernel.now_ns < end_ns and not self.world.paced:
            with kernel.lock:
                if timeout is None and kernel.next_event_ns() is None:
                    break  # nothing is left that could send a frame
                slice_end_ns = min(kernel.now_ns + THREADED_SLICE_NS, end_ns)
                kernel.run_until_ns(slice_end_ns, lambda: bool(self._rx))
            due_wall = start_wall + (kernel.now_ns - start_ns) / NS_PER_S / rate
            ahead_s = due_wall - time.perf_counter()
            time.sleep(max(ahead_s, 0.0))  # at least a yield: the other threads get the GIL
        return self._pop() if self._rx else None

    def _wait_wall(self, timeout: float | None) -> can.Message | None:
        """Real time: another thread paces the kernel; wait for the frame on the wall clock,
        asleep until `SPIN_S` before its end-of-frame instant, spinning the rest."""
        pacer = self.world.pacer
        self._read_outside = True
        wall_timeout = None if timeout is None or pacer is None else timeout / pacer.rate
        deadline = None if wall_timeout is None else time.perf_counter() + wall_timeout
        with self._arrived:
            self._waiters += 1
            try:
                while not (self._rx and self._ready()):
                    now = time.perf_counter()
                    if deadline is not None and now >= deadline:
                        break
                    # wake SPIN_S before the oldest frame's end of frame, at a new frame, or
                    # at the deadline
                    wait = self._due[0] - SPIN_S - now if self._rx else None
                    if wait is not None and wait <= 0.0:
                        break  # spin the rest, outside the lock (the pacer's frames use it)
                    if deadline is not None:
                        wait = deadline - now if wait is None else min(wait, deadline - now)
                    self._arrived.wait(wait)
            finally:
                self._waiters -= 1
        if self._rx and not self._ready():
            due = self._due[0]
            if deadline is None or due <= deadline:
                spin_until(due)
        return self._pop() if self._rx and self._ready() else None

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        self.controller.set_filters(acceptance_filters(filters))

    # -- transmit -----------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_open()
        self._note_thread()
        if msg.is_error_frame:
            raise InvalidFrameError("error frames are produced by the wire, they cannot be sent")
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise InvalidFrameError(f"{self.channel}: CAN FD frame on a bus opened without fd=True")
        with self.kernel.lock:
            try:
                self.controller.send(msg)
            except (ValueError, TypeError) as exc:  # TypeError: a field of the wrong type
                raise InvalidFrameError(f"{self.channel}: {exc}") from exc

    def _send_periodic_internal(
        self,
        msgs: Sequence[can.Message] | can.Message,
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Any = None,
    ) -> VirtualCyclicSendTask:
        task = VirtualCyclicSendTask(self, msgs, period, duration, modifier_callback)
        if autostart:
            task.start()
        return task

    def flush_tx_buffer(self) -> None:
        with self.kernel.lock:
            self.controller.flush_tx()

    # -- state --------------------------------------------------------------------------------
    @property
    def state(self) -> BusState:
        return BUS_STATES[self.controller.state]

    @state.setter
    def state(self, new_state: BusState) -> None:
        raise NotImplementedError("canbench buses are always active participants on the wire")

    def _check_open(self) -> None:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel}: the bus has been shut down")

    # -- faults: the host adapter's own CAN controller fails (`Faultable`) ------------------
    def check_fault(self, kind: str, **options: FaultOption) -> None:
        self.controller.check_fault(kind, **options)

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        return self.controller.inject_fault(kind, **options)

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        return self.controller.remove_fault(kind, **options)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        _open_buses.discard(self)
        with self.kernel.lock:
            self.wire.detach(self.controller)

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return [
            {"interface": "canbench", "channel": channel}
            for channel in sorted(active_world().wires)
        ]

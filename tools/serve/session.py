"""One client of `canbench serve`: its socket, its node on the wire, what waits to be sent to it.

The node is a `CanController` like any in-process bus's: the client's filters, TX mailboxes and
queue, error counters, listen-only or acknowledging. Frames it receives are packed into the
outbox from inside the kernel's events and written by the server after each run of the kernel,
never while the kernel's lock is held (a client slow to read cannot stall a reader thread that
waits for the lock). A reader thread takes the client's messages.
"""

from __future__ import annotations

import contextlib
import itertools
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from canbench.busdrivers.serve_protocol import (
    FLAG_BRS,
    FLAG_ESI,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    FRAME,
    MessageReader,
    frame_flags,
    pack,
)
from canbench.plant.can.controller import AcceptanceFilter, CanController
from canbench.plant.can.message import Frame
from canbench.plant.can.tx_queue_full import TxQueueFull
from canbench.plant.can.wire import CanWire
from canbench.plant.kernel import NS_PER_S, PeriodicTask


def frame_from_wire(item: list[Any]) -> Frame:
    """A SEND message's frame; ValueError (or TypeError) if its fields are not a frame's."""
    _, arbitration_id, data, dlc, flags = item
    if not isinstance(data, bytes) or not isinstance(arbitration_id, int):
        raise ValueError("a frame's id is an int and its data bytes")
    return Frame(
        arbitration_id,
        data,
        dlc,
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=bool(flags & FLAG_REMOTE),
        is_fd=bool(flags & FLAG_FD),
        bitrate_switch=bool(flags & FLAG_BRS),
        error_state_indicator=bool(flags & FLAG_ESI),
    )


def filters_from_wire(items: Any) -> list[AcceptanceFilter]:
    if not isinstance(items, list):
        raise ValueError("filters are a list of [id, mask, extended]")
    filters = []
    for item in items:
        can_id, can_mask, extended = item
        if not (isinstance(can_id, int) and isinstance(can_mask, int)):
            raise ValueError("a filter's id and mask are ints")
        filters.append(
            AcceptanceFilter(can_id, can_mask, None if extended is None else bool(extended))
        )
    return filters


class Session:
    """A connected client and its node."""

    def __init__(
        self,
        number: int,
        sock: socket.socket,
        reader: MessageReader,
        wire: CanWire,
        controller: CanController,
        role: str,
    ) -> None:
        self.number = number
        self.sock = sock
        self.reader = reader
        self.wire = wire
        self.controller = controller
        self.role = role
        self.lockstep = role == "lockstep"
        self.capacity = controller.mailbox_count + controller.tx_queue_len
        self.sends_seen = 0
        #: wall instant (time.monotonic) since when this lockstep client holds time, or None
        self.holding_since: float | None = time.monotonic()
        #: wall instant (time.monotonic) of its goodbye: it leaves once its frames are sent
        self.leaving_since: float | None = None
        self._outbox: list[bytes] = []
        self._out_lock = threading.Lock()
        self.closed = False
        self._periodic: dict[int, PeriodicTask] = {}
        #: real time: the wall instant of a virtual one (see `start_timed_sender`)
        self.due_of: Callable[[int], float] | None = None
        self._timed: deque[tuple[float, bytes]] = deque()
        self._timed_ready = threading.Condition()
        self._on_broken: Callable[[Session, str], None] | None = None
        #: called with each received frame from inside the kernel's event (the server's wake)
        self.on_receive: Callable[[Session], None] | None = None
        controller.add_rx_handler(self._on_frame)

    @property
    def label(self) -> str:
        return f"client {self.number} ({self.controller.name} on {self.wire.name}, {self.role})"

    def _on_frame(self, frame: Frame) -> None:
        end_ns = self.wire.kernel.now_ns
        flags = frame_flags(
            frame.is_extended_id,
            frame.is_remote_frame,
            frame.is_fd,
            frame.bitrate_switch,
            frame.error_state_indicator,
        )
        data = pack([FRAME, end_ns, frame.arbitration_id, frame.data, frame.dlc, flags])
        if self.due_of is not None:
            self.queue_timed(self.due_of(end_ns), data)
        else:
            self.queue(data)
        if self.on_receive is not None:
            self.on_receive(self)

    def queue(self, data: bytes) -> None:
        with self._out_lock:
            self._outbox.append(data)

    # -- real time: each frame written when the wall clock reaches its end of frame ------------
    def start_timed_sender(self, on_broken: Callable[[Session, str], None]) -> None:
        """Frames go out from a thread of their own at `due_of(end_ns)` (a `perf_counter`
        instant: the pacer runs a slice ahead of the wall clock), from the moment it is set."""
        self._on_broken = on_broken
        self._sender = threading.Thread(
            target=self._send_due, name=f"canbench-serve-out-{self.number}", daemon=True
        )
        self._sender.start()

    def queue_timed(self, due: float, data: bytes, *, first: bool = False) -> None:
        """Write `data` at the `perf_counter` instant `due` (`first`: now, before the rest)."""
        with self._timed_ready:
            if first:
                self._timed.appendleft((0.0, data))
            else:
                self._timed.append((due, data))
            self._timed_ready.notify()

    def _send_due(self) -> None:
        while not self.closed:
            with self._timed_ready:
                if not self._timed:
                    self._timed_ready.wait(0.1)
                    continue
                due, data = self._timed[0]
                wait = due - time.perf_counter()
                if wait > 0:
                    self._timed_ready.wait(wait)
                    continue
                self._timed.popleft()
            try:
                self.sock.sendall(data)
            except OSError as exc:
                if not self.closed and self._on_broken is not None:
                    self._on_broken(self, f"does not read what it is sent ({exc.strerror or exc})")
                return

    def flush(self) -> None:
        """Write what is queued; OSError (a timeout included) if the client does not take it."""
        with self._out_lock:
            if not self._outbox or self.closed:
                return
            data = b"".join(self._outbox)
            self._outbox.clear()
        self.sock.sendall(data)

    # -- cyclic tasks (send_periodic), on the virtual clock ------------------------------------
    def start_periodic(
        self, number: int, period_ns: int, duration_ns: int, frames: list[Frame]
    ) -> None:
        """Send `frames` in turn, one every `period_ns` (for `duration_ns`, -1: without end),
        replacing task `number` if it runs (kernel lock held)."""
        if period_ns <= 0 or not frames:
            raise ValueError("a cyclic task needs a positive period and a frame")
        self.stop_periodic(number)
        kernel = self.wire.kernel
        end_ns = None if duration_ns < 0 else kernel.now_ns + duration_ns
        turn = itertools.count()

        def tick() -> None:
            if end_ns is not None and kernel.now_ns > end_ns:
                self.stop_periodic(number)
                return
            with contextlib.suppress(TxQueueFull):  # a full queue drops the cycle (SocketCAN)
                self.controller.send(frames[next(turn) % len(frames)])

        self._periodic[number] = kernel.every(
            period_ns / NS_PER_S, tick, name=f"served:{self.controller.name}:{number}"
        )

    def stop_periodic(self, number: int) -> None:
        task = self._periodic.pop(number, None)
        if task is not None:
            task.stop()

    def stop_all_periodic(self) -> None:
        for number in list(self._periodic):
            self.stop_periodic(number)

    def has_room(self) -> bool:
        return self.controller.pending < self.capacity

    def now_s(self) -> float:
        return self.wire.kernel.now_ns / NS_PER_S

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        with self._timed_ready:
            self._timed_ready.notify()
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()

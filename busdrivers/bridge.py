"""A bridge between a simulated wire and any other python-can bus (virtual, udp_multicast,
socketcan vcan0 where the kernel has CAN sockets), both directions, in real-time mode.

Frames completed on the wire are sent to the external bus from the wire tap; frames received
from the external bus are queued, from a reader thread, in the bridge's own CAN controller, so
they arbitrate and take their exact time on the simulated wire like any node's frames. Frames
the bridge itself put on the wire are not sent back out, so nothing loops. Interfaces that hear
their own transmissions (python-can's udp_multicast always does, through multicast loopback)
get echo suppression: a received frame identical to one the bridge sent and has not yet seen
come back is taken as that echo and dropped.

Paced in real time, the kernel runs a slice ahead of the wall clock; a frame for the external bus
then waits in a sender thread until the wall reaches its end-of-frame instant
(`RealtimePacer.wall_of`; the last `SPIN_S` spun, the pacer told the instant so that it does
not hold the interpreter then), so the outside sees frames at their own times, not per slice.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from typing import Any

import can

from canbench.plant.can.controller import CanController
from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind
from canbench.plant.realtime import SPIN_S, spin_until

READ_TIMEOUT_S = 0.05
#: python-can buses that receive their own transmissions
ECHOING_BUSES = ("UdpMulticastBus",)


def _fingerprint(msg: can.Message) -> tuple[object, ...]:
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_fd, bytes(msg.data))


class WireBridge:
    def __init__(
        self,
        wire: CanWire,
        external: can.BusABC,
        *,
        node_name: str = "bridge",
        suppress_echo: bool | None = None,
        world: Any = None,
    ) -> None:
        self.wire = wire
        self.external = external
        self.world = world  # its pacer, once paced, times the frames sent out
        if suppress_echo is None:
            suppress_echo = type(external).__name__ in ECHOING_BUSES
        self.suppress_echo = suppress_echo
        self._echoes: Counter[tuple[object, ...]] = Counter()
        self._echo_lock = threading.Lock()
        self.controller = CanController(node_name)
        self.to_external = 0
        self.from_external = 0
        self.send_errors = 0
        self.rejected = 0
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._outbox: deque[tuple[float, can.Message]] = deque()
        self._outbox_ready = threading.Condition()
        self._sender: threading.Thread | None = None

    def start(self) -> None:
        if self._reader is not None:
            raise RuntimeError("bridge already started")
        with self.wire.kernel.lock:
            self.wire.attach(self.controller)
            self.wire.add_tap(self._on_wire_event)
        self._reader = threading.Thread(target=self._read, name="canbench-bridge", daemon=True)
        self._reader.start()
        self._sender = threading.Thread(target=self._send_due, name="canbench-out", daemon=True)
        self._sender.start()

    def _on_wire_event(self, event: WireEvent) -> None:
        if event.kind is not WireEventKind.FRAME or event.sender == self.controller.name:
            return
        if self.suppress_echo:
            with self._echo_lock:
                self._echoes[_fingerprint(event.msg)] += 1
        pacer = getattr(self.world, "pacer", None)
        due = 0.0
        if pacer is not None and pacer.pacing:
            due = pacer.wall_of(event.end_ns)
            pacer.note_release(due)
        with self._outbox_ready:
            if not self._outbox and due <= time.perf_counter():
                self._send(event.msg)  # due already (or not paced): now, in order
                return
            self._outbox.append((due, event.msg))
            self._outbox_ready.notify()

    def _send(self, msg: can.Message) -> None:
        try:
            self.external.send(msg)
            self.to_external += 1
        except can.CanError:
            self.send_errors += 1  # the external side is gone or full: count, keep the bench up

    def _send_due(self) -> None:
        """Send each queued frame when the wall clock reaches its end of frame, in order:
        asleep until `SPIN_S` before it, the rest spun outside the lock (the tap needs it)."""
        while True:
            with self._outbox_ready:
                if not self._outbox:
                    if self._stop.is_set():
                        return
                    self._outbox_ready.wait(READ_TIMEOUT_S)
                    continue
                due = self._outbox[0][0]
                wait = due - SPIN_S - time.perf_counter()
                if wait > 0 and not self._stop.is_set():
                    self._outbox_ready.wait(wait)
                    continue
            if not self._stop.is_set():
                spin_until(due)
            with self._outbox_ready:  # the head is still ours: only this thread pops
                self._send(self._outbox.popleft()[1])

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.external.recv(READ_TIMEOUT_S)
            except can.CanError:
                self.send_errors += 1
                continue
            if msg is None or msg.is_error_frame or self._is_own_echo(msg):
                continue
            with self.wire.kernel.lock:
                try:
                    self.controller.send(msg)
                    self.from_external += 1
                except ValueError:
                    self.rejected += 1  # malformed external frame: refused, counted
                except can.CanOperationError:
                    self.rejected += 1  # TX queue full: the external side floods the wire

    def _is_own_echo(self, msg: can.Message) -> bool:
        if not self.suppress_echo:
            return False
        key = _fingerprint(msg)
        with self._echo_lock:
            if self._echoes[key] > 0:
                self._echoes[key] -= 1
                if not self._echoes[key]:
                    del self._echoes[key]
                return True
        return False

    def stop(self) -> None:
        self._stop.set()
        if self._sender is not None:
            with self._outbox_ready:
                self._outbox_ready.notify()
            self._sender.join()  # what is queued goes out first
            self._sender = None
        if self._reader is not None:
            self._reader.join()
            self._reader = None
            with self.wire.kernel.lock:
                self.wire.remove_tap(self._on_wire_event)
                self.wire.detach(self.controller)

    def __enter__(self) -> WireBridge:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

"""`canbench serve`: a simulated world's wires, joined by python-can clients in other processes.

Threads: an accept thread takes connections and runs each handshake (`serve_protocol`); one
reader thread per client queues its frames in its node's controller and records its grants; the
thread that calls `run` drives the kernel. In lockstep mode it runs virtual time to the least of
the lockstep clients' grants (`time_grants`), stopping early where a frame wakes a client; with
only observers connected time runs freely, in short runs, each written out before the next. It
never runs before `wait_for` clients have joined, and never while no client is connected.

A client whose connection closes, breaks the protocol or does not read what it is sent for
`stall_timeout_s` is dropped with one log line; so is a lockstep client that holds time for
`stall_timeout_s` of wall time without granting any. Its node leaves the wire; time goes on.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO

from canbench.busdrivers.serve_protocol import (
    BYE,
    FILTERS,
    FLUSH,
    GRANT,
    GRANTED,
    HANDSHAKE_TIMEOUT_S,
    PERIODIC,
    PERIODIC_STOP,
    PROTOCOL_VERSION,
    SEND,
    TIME_MAP,
    WAKE_FRAME,
    WAKE_ROOM,
    Address,
    MessageReader,
    ProtocolError,
    bound_address,
    check_hello,
    listen,
    pack,
    refusal,
)
from canbench.plant.can.controller import CanController
from canbench.plant.can.tx_queue_full import TxQueueFull
from canbench.plant.kernel import MAX_TIME_NS, NS_PER_S
from canbench.plant.realtime import RealtimePacer
from canbench.plant.world import World
from canbench.tools.serve.session import Session, filters_from_wire, frame_from_wire
from canbench.tools.serve.time_grants import UNBOUNDED, TimeGrants

DEFAULT_STALL_TIMEOUT_S = 10.0
#: virtual time of one free run (observers only) before what it produced is written out
FREE_RUN_NS = 20_000_000
_WAIT_POLL_S = 0.1
MAX_FILTERS = 4096
RUNNER_SLICE_NS = 50_000_000  # tools.runner.SLICE_S
#: real time: the pacer's slice (a frame still goes out at its own instant, see Session)
REALTIME_SLICE_S = 0.001


class ServeError(ValueError):
    """A server that cannot start (address in use, a remote address without a token)."""


class Server:
    """Serves the wires of `world` on `address`."""

    def __init__(
        self,
        world: World,
        address: Address,
        *,
        token: str | None = None,
        wait_for: int = 1,
        stall_timeout_s: float = DEFAULT_STALL_TIMEOUT_S,
        realtime_rate: float | None = None,
        log: TextIO | None = None,
    ) -> None:
        if not address.local and not token:
            raise ServeError(
                f"{address} is reachable from other hosts: give a token (--token or "
                "CANBENCH_TOKEN) that every client must present"
            )
        self.world = world
        self.kernel = world.kernel
        self.token = token or None
        self.wait_for = wait_for
        self.stall_timeout_s = stall_timeout_s
        self.realtime_rate = realtime_rate
        self.mode = "lockstep" if realtime_rate is None else "realtime"
        self._log_stream = log or sys.stderr
        self._grants = TimeGrants()
        self._cond = threading.Condition()
        self._sessions: dict[int, Session] = {}
        self._numbers = itertools.count(1)
        self._joined = 0
        self._woken = False
        self._room_waiters: set[Session] = set()
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._stopped: Callable[[], bool] = lambda: False
        self._detach_later: list[Session] = []
        #: real time, once paced: (virtual ns, its Unix time, rate), sent to every client
        self._time_map: tuple[int, float, float] | None = None
        try:
            self._listener = listen(address)
        except OSError as exc:
            raise ServeError(f"cannot listen on {address}: {exc.strerror or exc}") from None
        self.address = bound_address(self._listener, address)
        self._accept_thread = threading.Thread(
            target=self._accept, name="canbench-serve-accept", daemon=True
        )

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        self._accept_thread.start()
        pace = "" if self.realtime_rate is None else f" at {self.realtime_rate:g}x"
        self.log(f"listening on {self.address} ({self.mode}{pace}, protocol {PROTOCOL_VERSION})")

    def close(self, reason: str = "the served bench ended") -> None:
        """Tell every client the bench ended, close every connection and the listener."""
        from canbench.busdrivers.serve_protocol import END

        self._stopping.set()
        with self._cond:
            self._cond.notify_all()
        self._listener.close()
        if self.address.kind == "unix":
            with contextlib.suppress(OSError):
                os.unlink(self.address.path)
        for session in list(self._sessions.values()):
            session.queue(pack([END, self.kernel.now_ns, reason]))
            with contextlib.suppress(OSError):
                session.flush()
            self._drop(session, None)
        for thread in self._threads:
            thread.join(timeout=1.0)

    def log(self, line: str) -> None:
        self._log_stream.write(f"canbench serve: {line}\n")
        self._log_stream.flush()

    @property
    def clients(self) -> int:
        return len(self._sessions)

    # -- connections --------------------------------------------------------------------------
    def _accept(self) -> None:
        while not self._stopping.is_set():
            try:
                sock, _ = self._listener.accept()
            except OSError:
                return  # the listener was closed
            thread = threading.Thread(
                target=self._handshake, args=(sock,), name="canbench-serve-client", daemon=True
            )
            self._threads.append(thread)
            thread.start()

    def _handshake(self, sock: socket.socket) -> None:
        reader = MessageReader(sock)
        sock.settimeout(HANDSHAKE_TIMEOUT_S)
        try:
            hello = check_hello(reader.read(), self.token)
            session = self._join(sock, reader, hello)
        except (ProtocolError, ValueError, TypeError, OSError) as exc:
            reason = str(exc) or type(exc).__name__
            self.log(f"refused a client: {reason}")
            with contextlib.suppress(OSError):
                sock.sendall(pack(refusal(reason)))
            sock.close()
            return
        self._serve_client(session)

    def _join(self, sock: socket.socket, reader: MessageReader, hello: dict[str, Any]) -> Session:
        wire_name = hello["wire"]
        wire = self.world.wires.get(wire_name)
        if wire is None:
            known = ", ".join(sorted(self.world.wires))
            raise ValueError(f"no wire {wire_name!r} here (wires: {known})")
        bitrate = hello.get("bitrate")
        if bitrate is not None and bitrate != wire.bitrate_bps:
            raise ValueError(f"wire {wire_name!r} runs at {wire.bitrate_bps} bit/s, not {bitrate}")
        number = next(self._numbers)
        controller = CanController(
            str(hello.get("node_name") or f"{wire_name}-client{number}"),
            mailboxes=int(hello.get("mailboxes", 3)),
            tx_queue_len=int(hello.get("tx_queue_len", 1024)),
            loopback=bool(hello.get("receive_own_messages", False)),
            listen_only=bool(hello.get("listen_only", False)),
        )
        filters = hello.get("filters") or []
        if len(filters) > MAX_FILTERS:
            raise ValueError(f"at most {MAX_FILTERS} filters")
        controller.set_filters(filters_from_wire(filters))
        role = hello.get("role", "lockstep") if self.realtime_rate is None else "realtime"
        session = Session(number, sock, reader, wire, controller, role)
        session.on_receive = self._on_receive
        if self.realtime_rate is not None:
            session.due_of = self._wall_of
        sock.settimeout(self.stall_timeout_s)  # a send the client does not take in time fails
        with self.kernel.lock:  # the welcome goes first, before any frame of the wire's
            wire.attach(controller)  # ValueError for a node name taken
            now_ns = self.kernel.now_ns
            sock.sendall(pack(self._welcome(session, now_ns)))  # small: the buffer takes it
            with self._cond:
                self._sessions[number] = session
                if session.lockstep:
                    self._grants.join(number)
                self._joined += 1
                self._cond.notify_all()
        if self.realtime_rate is not None:
            if self._time_map is not None:
                session.queue_timed(0.0, pack([TIME_MAP, *self._time_map]), first=True)
            session.start_timed_sender(self._drop)
        self.log(f"{session.label} joined at {now_ns / NS_PER_S:.6f} s")
        return session

    def _welcome(self, session: Session, now_ns: int) -> dict[str, Any]:
        return {
            "ok": True,
            "version": PROTOCOL_VERSION,
            "wire": session.wire.name,
            "node": session.controller.name,
            "bitrate": session.wire.bitrate_bps,
            "now_ns": now_ns,
            "mode": self.mode,
            "rate": self.realtime_rate,
            "capacity": session.capacity,
        }

    def _serve_client(self, session: Session) -> None:
        """The reader thread of one client, until it leaves or breaks the protocol."""
        reason = "the connection was closed"
        try:
            while not session.closed:
                try:  # the socket keeps the stall timeout, for the server's writes
                    message = session.reader.read()
                except TimeoutError:
                    continue  # an idle client is no fault
                self._handle(session, message)
        except ProtocolError as exc:
            reason = str(exc)
        except (ValueError, TypeError, IndexError) as exc:
            reason = f"bad message: {exc}"
        except OSError as exc:
            reason = f"connection error: {exc.strerror or exc}"
        if session.leaving_since is None:
            self._drop(session, reason)

    def _handle(self, session: Session, message: Any) -> None:
        if not isinstance(message, list) or not message:
            raise ProtocolError("a message is a non-empty array")
        kind = message[0]
        if kind == SEND:
            frame = frame_from_wire(message)
            with self.kernel.lock:
                session.sends_seen += 1
                try:
                    session.controller.send(frame)  # ValueError: a broken client
                except TxQueueFull:  # its own periodic tasks filled the queue meanwhile
                    self.log(f"{session.label}: TX queue full, a frame was dropped")
        elif kind == GRANT:
            _, duration_ns, wake = message
            if not (
                isinstance(duration_ns, int) and (duration_ns >= 0 or duration_ns == UNBOUNDED)
            ):
                raise ValueError("a grant's duration is a non-negative int of ns, or -1")
            with self._cond:
                self._grants.grant(session.number, self.kernel.now_ns, duration_ns, int(wake))
                session.holding_since = None
                if wake & WAKE_ROOM and session.lockstep:
                    self._room_waiters.add(session)
                self._cond.notify_all()
        elif kind == FILTERS:
            filters = filters_from_wire(message[1])
            with self.kernel.lock:
                session.controller.set_filters(filters)
        elif kind == FLUSH:
            with self.kernel.lock:
                session.controller.flush_tx()
        elif kind == BYE:
            self._leave(session)
        elif kind == PERIODIC:
            _, number, period_ns, duration_ns, frames = message
            cyclic = [frame_from_wire([SEND, *item]) for item in frames]
            with self.kernel.lock:
                session.start_periodic(number, period_ns, duration_ns, cyclic)
        elif kind == PERIODIC_STOP:
            with self.kernel.lock:
                session.stop_periodic(message[1])
        else:
            raise ProtocolError(f"unknown message kind {kind!r}")

    def _leave(self, session: Session) -> None:
        """A client says goodbye: it no longer holds time; its node stays on the wire until
        what it queued is sent (SocketCAN sends a closed socket's queued frames too), at most
        `stall_timeout_s` of wall time."""
        with self._cond:
            self._grants.leave(session.number)
            self._room_waiters.discard(session)
            session.leaving_since = time.monotonic()
            session.holding_since = None
            self._cond.notify_all()

    def _drop(self, session: Session, reason: str | None) -> None:
        """Take `session` off the wire and out of the grants (reason None: a closing server)."""
        with self._cond:
            if self._sessions.pop(session.number, None) is None:
                return
            self._grants.leave(session.number)
            self._room_waiters.discard(session)
            self._cond.notify_all()
        with self.kernel.lock:
            session.stop_all_periodic()
            session.wire.detach(session.controller)
        session.close()
        if reason is not None:
            self.log(f"dropped {session.label} at {session.now_s():.6f} s: {reason}")

    # -- time ---------------------------------------------------------------------------------
    def _on_receive(self, session: Session) -> None:
        """Inside a kernel event: a frame reached `session`'s node."""
        if session.lockstep:
            with self._cond:
                if self._grants.wake(session.number, WAKE_FRAME):
                    self._woken = True

    def _stop_run(self) -> bool:
        """The kernel's predicate after each event: a grant was woken (a frame, or room)."""
        if self._room_waiters:
            for session in tuple(self._room_waiters):  # a drop may change it meanwhile
                if session.has_room() and self._grants.wake(session.number, WAKE_ROOM):
                    self._woken = True
        return self._woken

    def run(
        self,
        end_ns: int = MAX_TIME_NS,
        after_slice: Callable[[], bool] | None = None,
        *,
        slice_ns: int = RUNNER_SLICE_NS,
        stopped: Callable[[], bool] | None = None,
    ) -> None:
        """Drive the kernel to `end_ns` as the clients allow. `after_slice()` is asked at every
        `slice_ns` boundary of virtual time (the runner's, so a served bench ends where `canbench
        run` ends it) and ends the run when it says True; so does `stopped()` (a signal)."""
        kernel = self.kernel
        self._stopped = stopped or (lambda: False)
        if self.realtime_rate is not None:
            self._run_realtime(end_ns, after_slice, slice_ns)
            return
        next_check = kernel.now_ns + slice_ns if after_slice is not None else MAX_TIME_NS
        while kernel.now_ns < end_ns and not self._stopped():
            horizon = self._wait_horizon()
            if horizon is None:
                return  # closing
            target = min(horizon, end_ns, next_check)
            with kernel.lock:
                self._woken = False
                kernel.run_until_ns(max(target, kernel.now_ns), self._stop_run)
            self._after_run()
            if kernel.now_ns >= next_check:
                next_check += slice_ns
                assert after_slice is not None
                if after_slice():
                    return

    # -- real time ----------------------------------------------------------------------------
    def _run_realtime(
        self, end_ns: int, after_slice: Callable[[], bool] | None, slice_ns: int
    ) -> None:
        """Pace the kernel to the wall clock once `wait_for` clients joined; clients send
        and receive at will, each frame written at its end-of-frame instant."""
        kernel = self.kernel
        while True:
            with self._cond:
                if self._stopping.is_set() or self._stopped():
                    return
                if self._joined >= self.wait_for:
                    break
                self._cond.wait(_WAIT_POLL_S)
        assert self.realtime_rate is not None
        pacer = self.world.pacer = RealtimePacer(kernel, self.realtime_rate, REALTIME_SLICE_S)
        checks = {"next": kernel.now_ns + slice_ns, "slices": 0}

        def on_slice() -> None:
            checks["slices"] += 1
            if checks["slices"] == 1:  # the pacer anchors its mapping after the first slice
                self._publish_time_map(pacer)
            with self._cond:
                self._drain_leavers()
            self._detach_left()
            if self._stopping.is_set() or self._stopped():
                pacer.stop()
            elif after_slice is not None and kernel.now_ns >= checks["next"]:
                checks["next"] += slice_ns
                if after_slice():
                    pacer.stop()

        pacer.on_slice = on_slice
        pacer.run_for((end_ns - kernel.now_ns) / NS_PER_S)

    def _wall_of(self, time_ns: int) -> float:
        pacer = self.world.pacer
        return pacer.wall_of(time_ns) if pacer is not None and pacer.pacing else 0.0

    def _publish_time_map(self, pacer: RealtimePacer) -> None:
        """Tell every client which Unix instant a virtual one stands for (and the rate)."""
        now_ns = self.kernel.now_ns
        unix_s = pacer.wall_of(now_ns) + (time.time() - time.perf_counter())
        self._time_map = (now_ns, unix_s, pacer.rate)
        for session in list(self._sessions.values()):
            session.queue_timed(0.0, pack([TIME_MAP, *self._time_map]), first=True)

    # -- lockstep -----------------------------------------------------------------------------
    def _wait_horizon(self) -> int | None:
        """Block until time may run; how far (None when the server is closing)."""
        while True:
            with self._cond:
                if self._stopping.is_set() or self._stopped():
                    return None
                self._drain_leavers()
                horizon = self._horizon()
                stalled = self._stalled() if horizon is None else []
                if horizon is None and not stalled and not self._detach_later:
                    self._cond.wait(_WAIT_POLL_S)
            for session in stalled:
                self._drop(session, f"held time {self.stall_timeout_s:g} s without a grant")
            self._detach_left()
            if horizon is not None:
                return horizon

    def _horizon(self) -> int | None:
        """How far time may run now (cond held); None: not at all."""
        if self._joined < self.wait_for or not self._sessions:
            return None
        if self._grants.lockstep_clients == 0:
            return self.kernel.now_ns + FREE_RUN_NS  # observers and leaving clients only
        return self._grants.horizon_ns()

    def _detach_left(self) -> None:
        while self._detach_later:
            session = self._detach_later.pop()
            with self.kernel.lock:
                session.stop_all_periodic()
                session.wire.detach(session.controller)
            session.close()
            self.log(f"{session.label} left at {session.now_s():.6f} s")

    def _drain_leavers(self) -> None:
        """Leaving clients whose frames are sent (or who waited too long) go (cond held)."""
        now = time.monotonic()
        for session in list(self._sessions.values()):
            since = session.leaving_since
            if since is not None and (
                not session.controller.pending or now - since > self.stall_timeout_s
            ):
                self._sessions.pop(session.number)
                self._detach_later.append(session)

    def _stalled(self) -> list[Session]:
        now = time.monotonic()
        return [
            session
            for session in self._sessions.values()
            if session.lockstep
            and session.holding_since is not None
            and now - session.holding_since > self.stall_timeout_s
        ]

    def _after_run(self) -> None:
        """End the grants the run used up and write out what each client is due."""
        now_ns = self.kernel.now_ns
        with self.kernel.lock, self._cond:  # pending and sends_seen move together (a SEND)
            ended = self._grants.end_due(now_ns)
            sessions = list(self._sessions.values())
            for number in ended:
                session = self._sessions[number]
                self._room_waiters.discard(session)
                session.holding_since = time.monotonic()
                controller = session.controller
                session.queue(
                    pack([GRANTED, now_ns, controller.pending, session.sends_seen,
                          controller.state.value])
                )  # fmt: skip
        for session in sessions:
            try:
                session.flush()
            except OSError as exc:
                self._drop(session, f"does not read what it is sent ({exc.strerror or exc})")

"""A python-can bus on a wire served by `canbench serve` in another process.

`can.Bus(interface="canbench", channel="can0@unix:/path/bench.sock")` (or `...@tcp:HOST:PORT`)
makes one of these (`CanbenchBus` hands a `WIRE@ADDRESS` channel over). The node lives in the
server, with a controller like an in-process bus's: the filters given here, its TX mailboxes
and queue, error counters, acknowledging unless `listen_only`.

Time, as a lockstep client (the default): virtual time runs only as far as every lockstep client
grants (`tools.serve.time_grants`). `recv(timeout)` grants `timeout` of virtual time, ending at
the first frame for this node; `advance(seconds)` grants outright; a `send` finding the TX queue
full grants until it has room (so `can.player` paces itself); between those the client holds
time, and what it sends goes out at the held instant. A bus that more than one thread uses (a
`can.Notifier` beside the thread that sends, as in the `canopen` library) grants in slices of
`THREADED_SLICE_NS` at most `world.THREADED_LOCKSTEP_RATE` times the wall clock, the in-process
rule (`busdrivers.interface`): the other thread's answer goes out within a slice of when it acts.
An observer (`observer=True`: loggers, viewers) grants nothing and holds nothing: frames stream
to it and `recv(timeout)` waits `timeout` seconds of wall time. A paced lockstep client
(`pace=RATE`) also lets virtual time follow its own wall clock at RATE: before each send it
grants what its wall clock ran since it joined, times RATE, beyond what it already granted, so
a client that paces itself by wall-clock sleeps (`can.player`, by its log's timestamps) sends
at the virtual instants those sleeps stand for.

In real time (`canbench serve --realtime`) the server paces and every client simply sends and
receives: `recv(timeout)` waits `timeout / rate` of wall time, frames arrive at their
end-of-frame instant on the wall clock, stamped in virtual time; `unix_time(stamp)` maps a stamp
to the Unix time it stands for, from the mapping the server publishes (`time_map`).
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import time
import weakref
from collections import deque
from collections.abc import Sequence
from typing import Any

import can
from can import BusABC, BusState, CanProtocol

from canbench.busdrivers.serve_protocol import (
    BYE,
    END,
    FILTERS,
    FLUSH,
    FRAME,
    GRANT,
    GRANTED,
    HANDSHAKE_TIMEOUT_S,
    SEND,
    TIME_MAP,
    TOKEN_ENV,
    WAKE_FRAME,
    WAKE_ROOM,
    Address,
    AddressError,
    MessageReader,
    ProtocolError,
    connect,
    frame_flags,
    hello,
    pack,
)
from canbench.busdrivers.served_cyclic import ServedCyclicSendTask
from canbench.plant.can.controller import frame_bits_of
from canbench.plant.can.message import frame_of
from canbench.plant.can.tx_queue_full import TxQueueFull
from canbench.plant.kernel import NS_PER_S
from canbench.plant.world import THREADED_LOCKSTEP_RATE

THREADED_SLICE_NS = 1_000_000  # as busdrivers.interface's
UNBOUNDED = -1
MAX_HELD_MESSAGES = 256
STATES = {"error-active": BusState.ACTIVE, "error-passive": BusState.PASSIVE,
          "bus-off": BusState.ERROR}  # fmt: skip


class ServedBusError(can.CanInitializationError):
    """The served wire cannot be joined (no server, refused, wrong token): one line."""


class ServedBus(BusABC):
    """One node on a served wire (see the module docstring)."""

    def __init__(
        self,
        wire: str,
        address: Address,
        can_filters: can.typechecking.CanFilters | None = None,
        *,
        bitrate: int | None = None,
        fd: bool = False,
        receive_own_messages: bool = False,
        listen_only: bool = False,
        observer: bool = False,
        pace: float | None = None,
        token: str | None = None,
        node_name: str | None = None,
        mailboxes: int = 3,
        tx_queue_len: int = 1024,
        connect_timeout: float = HANDSHAKE_TIMEOUT_S,
        **kwargs: Any,
    ) -> None:
        self.address = address
        self.observer = bool(observer)
        self.pace = _pace(pace, self.observer)
        self._pace_anchor: tuple[float, int] | None = None  # (wall s, virtual ns) at the start
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self._rx: deque[can.Message] = deque()
        self._read_lock = threading.Lock()
        self._grant_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._held: list[bytes] = []  # lockstep SENDs not yet written (see `_write`)
        self._sock_timeout: float | None = None
        self._threads: weakref.WeakSet[threading.Thread] = weakref.WeakSet()
        self._threads_lock = threading.Lock()
        self._last_thread: threading.Thread | None = None
        self._ended: str | None = None
        self._granted = False  # a GRANTED arrived for the grant in flight
        self.now_ns = 0
        self._tx_pending = 0
        self._sends = 0
        self._sends_seen = 0
        self._state = BusState.ACTIVE
        #: real time: (virtual ns, unix s, rate) of the server's virtual-to-wall mapping
        self.time_map: tuple[int, float, float] | None = None
        options = {
            "bitrate": bitrate,
            "node_name": node_name,
            "listen_only": bool(listen_only),
            "receive_own_messages": bool(receive_own_messages),
            "mailboxes": int(mailboxes),
            "tx_queue_len": int(tx_queue_len),
            "filters": _filters(can_filters),
        }
        token = token if token is not None else os.environ.get(TOKEN_ENV)
        role = "observer" if self.observer else "lockstep"
        welcome = self._open(hello(wire, role, token, options), float(connect_timeout))
        self.wire = welcome["wire"]
        self.node_name = welcome["node"]
        self.bitrate = welcome["bitrate"]
        self.now_ns = welcome["now_ns"]
        self.mode = welcome["mode"]
        self.capacity = welcome["capacity"]
        self.realtime = self.mode == "realtime"
        self._lockstep = not (self.realtime or self.observer)
        self.rate = float(welcome.get("rate") or 1.0)
        self.channel = f"{self.wire}@{address}"
        self.channel_info = f"canbench wire {self.wire} served at {address} ({self.bitrate} bit/s)"
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    def _open(self, first: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        where = str(self.address)
        try:
            self._sock = connect(self.address, timeout_s)
        except OSError as exc:
            raise ServedBusError(f"canbench serve at {where}: {exc.strerror or exc}") from None
        self._reader = MessageReader(self._sock)
        try:
            self._sock.sendall(pack(first))
            welcome = self._reader.read()
        except (OSError, ProtocolError) as exc:
            self._sock.close()
            raise ServedBusError(f"canbench serve at {where}: no welcome ({exc})") from None
        if not isinstance(welcome, dict) or not welcome.get("ok"):
            self._sock.close()
            reason = welcome.get("error") if isinstance(welcome, dict) else "a broken answer"
            raise ServedBusError(f"canbench serve at {where} refused this client: {reason}")
        self._sock.settimeout(None)
        return welcome

    # -- reading the server -------------------------------------------------------------------
    def _read_one(self, wall_timeout: float | None) -> bool:
        """Take one message off the socket (waiting up to `wall_timeout`); False if none came."""
        if self._ended is not None:
            return False
        with self._read_lock:
            if not self._reader.buffered() and wall_timeout != self._sock_timeout:
                self._sock.settimeout(wall_timeout)  # a syscall: only when it changes
                self._sock_timeout = wall_timeout
            try:
                message = self._reader.read()
            except (TimeoutError, BlockingIOError):
                return False
            except (OSError, ProtocolError) as exc:
                self._ended = f"the connection to {self.address} was lost ({exc})"
                return False
        self._dispatch(message)
        return True

    def _dispatch(self, message: list[Any]) -> None:
        kind = message[0]
        if kind == FRAME:
            _, end_ns, arbitration_id, data, dlc, flags = message
            self.now_ns = max(self.now_ns, end_ns)
            self._rx.append(_message(end_ns, arbitration_id, data, dlc, flags, self.wire))
        elif kind == GRANTED:
            _, now_ns, pending, seen, state = message
            self.now_ns, self._tx_pending, self._sends_seen = now_ns, pending, seen
            self._state = STATES.get(state, BusState.ACTIVE)
            self._granted = True
        elif kind == TIME_MAP:
            _, virtual_ns, unix_s, rate = message
            self.time_map = (virtual_ns, unix_s, rate)
        elif kind == END:
            _, now_ns, reason = message
            self.now_ns = now_ns
            self._ended = f"{reason} (at {now_ns / NS_PER_S:.6f} s)"

    def _grant(self, duration_ns: int, wake: int) -> None:
        """Grant time and wait until the server says the grant is used up (or woken)."""
        with self._grant_lock:
            self._granted = False
            self._write(pack([GRANT, duration_ns, wake]))
            while not self._granted and self._ended is None:
                self._read_one(None)

    def _write(self, data: bytes, *, hold: bool = False) -> None:
        """Send `data`, after whatever is held. `hold` (a lockstep SEND) keeps it back until
        the next message: the client holds time until it grants, so the server queues the
        frame at the same instant either way, and a frame and its grant cost one write."""
        if self._ended is not None:
            raise can.CanOperationError(f"{self.channel}: {self._ended}")
        try:
            with self._write_lock:
                self._held.append(data)
                if hold and len(self._held) < MAX_HELD_MESSAGES:
                    return
                data = b"".join(self._held)
                self._held.clear()
                self._sock.sendall(data)
        except OSError as exc:
            self._ended = f"the connection to {self.address} was lost ({exc.strerror or exc})"
            raise can.CanOperationError(f"{self.channel}: {self._ended}") from None

    # -- receive ------------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Wait up to `timeout` seconds of virtual time (an observer: of wall time) for a frame;
        one `_recv_internal` is the whole answer (filtering happens in the server's node)."""
        msg, _ = self._recv_internal(timeout)
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_open()
        self._note_thread()
        while not self._rx and (self._reader.buffered() or self.observer) and self._read_one(0):
            pass
        if self._rx:
            return self._rx.popleft(), True
        if timeout is not None and timeout <= 0:
            return None, True
        if self._ended is not None:
            time.sleep(timeout if timeout is not None else 1.0)  # the wire is gone: idle
        elif self.observer:
            self._wait_wall(timeout)
        elif self.realtime:
            self._wait_wall(None if timeout is None else timeout / self.rate)
        elif self._threaded():
            self._grant_in_slices(timeout)
        else:
            self._grant(UNBOUNDED if timeout is None else round(timeout * NS_PER_S), WAKE_FRAME)
        return (self._rx.popleft() if self._rx else None), True

    def _wait_wall(self, timeout: float | None) -> None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._rx and self._ended is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return
            self._read_one(left)

    def _note_thread(self) -> None:
        current = threading.current_thread()
        if current is self._last_thread:
            return  # the usual case, a call per frame: no lock
        with self._threads_lock:  # a WeakSet changed while another thread iterates it raises
            self._threads.add(current)
            self._last_thread = current

    def _threaded(self) -> bool:
        if len(self._threads) < 2:
            return False
        with self._threads_lock:
            return sum(1 for thread in self._threads if thread.is_alive()) > 1

    def _grant_in_slices(self, timeout: float | None) -> None:
        """Beside other threads: grant a slice at a time, at most THREADED_LOCKSTEP_RATE times
        the wall clock (the in-process rule of `busdrivers.interface`)."""
        start_ns, start_wall = self.now_ns, time.perf_counter()
        end_ns = None if timeout is None else start_ns + round(timeout * NS_PER_S)
        while not self._rx and self._ended is None:
            left = (
                THREADED_SLICE_NS
                if end_ns is None
                else min(THREADED_SLICE_NS, end_ns - self.now_ns)
            )
            if left <= 0:
                return
            self._grant(left, WAKE_FRAME)
            due = start_wall + (self.now_ns - start_ns) / NS_PER_S / THREADED_LOCKSTEP_RATE
            time.sleep(max(due - time.perf_counter(), 0.0))  # at least a yield

    def advance(self, seconds: float) -> None:
        """Grant `seconds` of virtual time outright (frames that arrive meanwhile are kept)."""
        self._check_open()
        if self.observer or self.realtime:
            raise can.CanOperationError(f"{self.channel}: only a lockstep client grants time")
        if not seconds >= 0:
            raise ValueError(f"advance needs a non-negative duration, got {seconds}")
        self._grant(round(seconds * NS_PER_S), 0)

    # -- transmit -----------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue a frame at the held instant; with the TX queue full, grant time until it has
        room (lockstep) or up to `timeout` of virtual time, then raise TxQueueFull."""
        self._check_open()
        self._note_thread()
        frame = _checked_frame(msg, self._can_protocol, self.channel)
        if self.pace is not None and self._lockstep:
            self._follow_wall_clock(self.pace)
        if not self.realtime and self._pending() >= self.capacity:
            self._wait_room(timeout)
        self._write(pack([SEND, *self.wire_frame(msg, frame)]), hold=self._lockstep)
        self._sends += 1

    def _follow_wall_clock(self, rate: float) -> None:
        """Grant the virtual time this client's wall clock has run since its first send, times
        `rate`, that it has not granted yet (none on the first send: it anchors the clocks)."""
        wall = time.perf_counter()
        if self._pace_anchor is None:
            self._pace_anchor = (wall, self.now_ns)
            return
        start_wall, start_ns = self._pace_anchor
        behind_ns = start_ns + round((wall - start_wall) * rate * NS_PER_S) - self.now_ns
        if behind_ns > 0:
            self._grant(behind_ns, 0)

    def wire_frame(self, msg: can.Message, frame: Any = None) -> list[Any]:
        """[id, data, dlc, flags] of a checked frame, as SEND and PERIODIC carry it."""
        if frame is None:
            frame = _checked_frame(msg, self._can_protocol, self.channel)
        flags = frame_flags(frame.is_extended_id, frame.is_remote_frame, frame.is_fd,
                            frame.bitrate_switch, frame.error_state_indicator)  # fmt: skip
        return [frame.arbitration_id, frame.data, frame.dlc, flags]

    def write(self, data: bytes) -> None:
        """A message to the server (CanOperationError once the served wire is gone)."""
        self._write(data)

    def _send_periodic_internal(
        self,
        msgs: Sequence[can.Message] | can.Message,
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Any = None,
    ) -> Any:
        """On the server's virtual clock; a `modifier_callback` runs here, so such a task is
        python-can's own thread (on the wall clock)."""
        if modifier_callback is not None:
            return super()._send_periodic_internal(
                msgs, period, duration, autostart, modifier_callback
            )
        task = ServedCyclicSendTask(self, msgs, period, duration)
        if autostart:
            task.start()
        return task

    def _pending(self) -> int:
        """Frames of this node in the server's controller, at most: those it last reported,
        and every one sent since that it had not seen then."""
        return self._tx_pending + self._sends - self._sends_seen

    def _wait_room(self, timeout: float | None) -> None:
        full = TxQueueFull(f"{self.channel}: TX queue full ({self.capacity} frames)")
        if self.observer or (timeout is not None and timeout <= 0):
            raise full
        end_ns = None if timeout is None else self.now_ns + round(timeout * NS_PER_S)
        while self._pending() >= self.capacity:
            if self._ended is not None:
                raise can.CanOperationError(f"{self.channel}: {self._ended}")
            left = UNBOUNDED if end_ns is None else end_ns - self.now_ns
            if end_ns is not None and left <= 0:
                raise full
            self._grant(left, WAKE_ROOM)

    def flush_tx_buffer(self) -> None:
        self._write(pack([FLUSH]))

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        if hasattr(self, "_sock"):
            self._write(pack([FILTERS, _filters(filters)]))

    # -- state --------------------------------------------------------------------------------
    @property
    def state(self) -> BusState:
        return self._state

    @state.setter
    def state(self, new_state: BusState) -> None:
        raise NotImplementedError("canbench buses are always active participants on the wire")

    def unix_time(self, timestamp: float) -> float | None:
        """Real time: the Unix time a virtual timestamp stands for (the server's mapping)."""
        if self.time_map is None:
            return None
        virtual_ns, unix_s, rate = self.time_map
        return unix_s + (timestamp - virtual_ns / NS_PER_S) / rate

    @property
    def ended(self) -> str | None:
        """Why the served wire is gone (the bench ended, the connection broke), or None."""
        return self._ended

    def _check_open(self) -> None:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel}: the bus has been shut down")

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        with contextlib.suppress(can.CanOperationError):
            self._write(pack([BYE]))  # the node sends what it has queued, as SocketCAN's would
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        self._sock.close()


def _pace(pace: float | str | None, observer: bool) -> float | None:
    """The speed factor of a paced lockstep client, checked (python-can's command-line tools
    pass `--bus-kwargs pace=1` as a number, a Python caller may pass anything)."""
    if pace is None:
        return None
    try:
        rate = float(pace)
    except (TypeError, ValueError):
        raise ValueError(f"pace must be a number, got {pace!r}") from None
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"pace must be a finite speed factor > 0, got {pace!r}")
    if observer:
        raise ValueError("an observer grants no time: pace is for lockstep clients")
    return rate


def _filters(filters: can.typechecking.CanFilters | None) -> list[list[Any]]:
    return [[f["can_id"], f["can_mask"], f.get("extended")] for f in filters or ()]


def _checked_frame(msg: can.Message, protocol: CanProtocol, channel: str) -> Any:
    """The frame `msg` describes, checked as the server's controller would check it."""
    from canbench.busdrivers.interface import InvalidFrameError

    if msg.is_error_frame:
        raise InvalidFrameError("error frames are produced by the wire, they cannot be sent")
    if msg.is_fd and protocol is not CanProtocol.CAN_FD:
        raise InvalidFrameError(f"{channel}: CAN FD frame on a bus opened without fd=True")
    try:
        frame = frame_of(msg)
        frame_bits_of(frame)
    except (ValueError, TypeError) as exc:
        raise InvalidFrameError(f"{channel}: {exc}") from exc
    return frame


def _message(end_ns: int, arbitration_id: int, data: bytes, dlc: int, flags: int,
             channel: str) -> can.Message:  # fmt: skip
    from canbench.busdrivers.serve_protocol import (
        FLAG_BRS,
        FLAG_ESI,
        FLAG_EXTENDED,
        FLAG_FD,
        FLAG_REMOTE,
    )

    return can.Message(
        timestamp=end_ns / NS_PER_S,
        arbitration_id=arbitration_id,
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=bool(flags & FLAG_REMOTE),
        is_fd=bool(flags & FLAG_FD),
        bitrate_switch=bool(flags & FLAG_BRS),
        error_state_indicator=bool(flags & FLAG_ESI),
        dlc=dlc,
        data=data,
        channel=channel,
        is_rx=True,
        check=False,
    )


def open_served_bus(channel: str, *args: Any, **kwargs: Any) -> ServedBus:
    """The bus for a `WIRE@ADDRESS` channel; a bad address is one line (ServedBusError)."""
    from canbench.busdrivers.serve_protocol import split_channel

    try:
        parts = split_channel(channel)
    except AddressError as exc:
        raise ServedBusError(str(exc)) from None
    assert parts is not None
    kwargs.pop("world", None)  # an in-process bus's world: the server has its own
    return ServedBus(parts[0], parts[1], *args, **kwargs)

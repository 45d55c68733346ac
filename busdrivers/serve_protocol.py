"""The wire protocol between `canbench serve` and its clients: addresses, framing, handshake.

Every message is a 4-byte big-endian length, then that many bytes of msgpack (never pickle:
a peer's bytes are data, not code). A length above `MAX_MESSAGE_BYTES` ends the connection.

The handshake: the client's first message is a `hello` map (`version`, `token`, `wire`, `role`
and its controller's options); the server answers with a `welcome` map (`ok` true, the wire,
the node's name, the mode, the virtual instant and the virtual-to-wall mapping) or a refusal
(`ok` false and one line saying why), then closes. Nothing is read before the hello, and
nothing of the hello is acted on before its version and token are checked.

After it, messages are msgpack arrays whose first item says what they are:

    client -> server  [SEND, id, data, dlc, flags]      queue a frame in the node's controller
                      [GRANT, duration_ns, wake]         lockstep: time may run this far (-1:
                                                         without end) unless `wake` ends it first
                      [FILTERS, [[id, mask, ext], ...]]  acceptance filters ([] accepts all)
                      [FLUSH]                            abort the node's queued frames
                      [BYE]                              leaving: send what is queued, then go
                      [PERIODIC, n, period_ns, duration_ns, [[id, data, dlc, flags], ...]]
                                                         cyclic task n (replaced if running)
                      [PERIODIC_STOP, n]
    server -> client  [FRAME, end_ns, id, data, dlc, flags]
                      [GRANTED, now_ns, tx_pending, sends_seen, error_state]
                                                         the grant is used up (or woken)
                      [TIME_MAP, virtual_ns, unix_s, rate]  real time: virtual_ns is unix_s
                      [END, now_ns, reason]              the served bench has ended
"""

from __future__ import annotations

import hmac
import os
import socket
import struct
from dataclasses import dataclass
from typing import Any

import msgpack

PROTOCOL_VERSION = 1
#: the largest message either side accepts (a frame is under 100 bytes, a hello under 2 KiB
#: unless it carries thousands of filters)
MAX_MESSAGE_BYTES = 1 << 20
HANDSHAKE_TIMEOUT_S = 5.0
TOKEN_ENV = "CANBENCH_TOKEN"
DEFAULT_ADDRESS = "tcp:127.0.0.1:29536"
_LENGTH = struct.Struct(">I")

# message kinds (small ints: one byte each in msgpack)
SEND, GRANT, FILTERS, FLUSH, BYE, PERIODIC, PERIODIC_STOP = 1, 2, 3, 4, 5, 6, 7
FRAME, GRANTED, TIME_MAP, END = 11, 12, 13, 14
# what ends a grant before its duration
WAKE_FRAME = 1  # a frame reached the node
WAKE_ROOM = 2  # the node's TX queue has room again
ROLES = ("lockstep", "observer")
# frame flags
FLAG_EXTENDED, FLAG_REMOTE, FLAG_FD, FLAG_BRS, FLAG_ESI = 1, 2, 4, 8, 16


class ProtocolError(ValueError):
    """A peer broke the protocol (oversized or malformed message, closed mid-message)."""


class AddressError(ValueError):
    """An address that is not `unix:/ABSOLUTE/PATH` or `tcp:HOST:PORT`."""


@dataclass(frozen=True)
class Address:
    """Where a server listens and clients connect: a Unix socket path or a TCP host and port."""

    kind: str  # "unix" or "tcp"
    path: str = ""
    host: str = ""
    port: int = 0

    def __str__(self) -> str:
        return f"unix:{self.path}" if self.kind == "unix" else f"tcp:{self.host}:{self.port}"

    @property
    def local(self) -> bool:
        """A Unix socket or a loopback host: no other machine reaches it."""
        return self.kind == "unix" or self.host in ("localhost", "::1") or self.host[:4] == "127."


def parse_address(text: str) -> Address:
    kind, sep, rest = text.partition(":")
    if kind == "unix" and sep:
        if not os.path.isabs(rest):
            raise AddressError(f"a unix address needs an absolute path, got {text!r}")
        return Address("unix", path=rest)
    if kind == "tcp" and sep:
        host, colon, port = rest.rpartition(":")
        host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
        if colon and host and port.isascii() and port.isdigit() and int(port) <= 65535:
            return Address("tcp", host=host, port=int(port))
    raise AddressError(f"expected unix:/ABSOLUTE/PATH or tcp:HOST:PORT, got {text!r}")


def split_channel(channel: str) -> tuple[str, Address] | None:
    """`WIRE@ADDRESS` as (wire, address); None for a plain in-process channel name."""
    wire, at, address = channel.partition("@")
    if not at:
        return None
    if not wire:
        raise AddressError(f"expected WIRE@ADDRESS, got {channel!r}")
    return wire, parse_address(address)


def connect(address: Address, timeout_s: float) -> socket.socket:
    if address.kind == "unix":
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        target: Any = address.path
    else:
        info = socket.getaddrinfo(address.host, address.port, type=socket.SOCK_STREAM)[0]
        sock = socket.socket(info[0], socket.SOCK_STREAM)
        target = info[4]
    sock.settimeout(timeout_s)
    try:
        sock.connect(target)
    except OSError:
        sock.close()
        raise
    if address.kind == "tcp":
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def listen(address: Address) -> socket.socket:
    """A listening socket on `address` (a stale Unix socket file is replaced)."""
    if address.kind == "unix":
        if os.path.exists(address.path) and _is_socket(address.path):
            os.unlink(address.path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        target: Any = address.path
    else:
        info = socket.getaddrinfo(address.host, address.port, type=socket.SOCK_STREAM)[0]
        sock = socket.socket(info[0], socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        target = info[4]
    try:
        sock.bind(target)
        sock.listen()
    except OSError:
        sock.close()
        raise
    return sock


def bound_address(sock: socket.socket, address: Address) -> Address:
    """The address actually bound (a TCP port 0 becomes the port the system chose)."""
    if address.kind == "unix":
        return address
    return Address("tcp", host=address.host, port=sock.getsockname()[1])


def _is_socket(path: str) -> bool:
    import stat

    return stat.S_ISSOCK(os.stat(path).st_mode)


def pack(message: Any) -> bytes:
    body = msgpack.packb(message, use_bin_type=True)
    return _LENGTH.pack(len(body)) + body


class MessageReader:
    """Reads whole messages off a socket, buffering what arrives past the current one."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._buffer = bytearray()

    def buffered(self) -> bool:
        """A whole message is waiting already (no socket read needed to return it)."""
        if len(self._buffer) < _LENGTH.size:
            return False
        (length,) = _LENGTH.unpack_from(self._buffer)
        return len(self._buffer) >= _LENGTH.size + length

    def read(self) -> Any:
        """The next message; ProtocolError if the peer closed or broke the framing, and the
        socket's own timeout (TimeoutError) if nothing whole arrived in time."""
        while True:
            if len(self._buffer) >= _LENGTH.size:
                (length,) = _LENGTH.unpack_from(self._buffer)
                if length > MAX_MESSAGE_BYTES:
                    raise ProtocolError(f"message of {length} bytes (at most {MAX_MESSAGE_BYTES})")
                end = _LENGTH.size + length
                if len(self._buffer) >= end:
                    body = bytes(self._buffer[_LENGTH.size : end])
                    del self._buffer[:end]
                    return _unpack(body)
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ProtocolError("the connection was closed")
            self._buffer += chunk


def _unpack(body: bytes) -> Any:
    try:
        return msgpack.unpackb(body, raw=False, strict_map_key=True)
    except (ValueError, msgpack.UnpackException) as exc:
        raise ProtocolError(f"malformed message: {exc}") from None


# -- handshake ---------------------------------------------------------------------------------
def hello(wire: str, role: str, token: str | None, options: dict[str, Any]) -> dict[str, Any]:
    return {"version": PROTOCOL_VERSION, "token": token, "wire": wire, "role": role, **options}


def check_hello(message: Any, token: str | None) -> dict[str, Any]:
    """The hello's fields once its version and token are right; ProtocolError saying why not."""
    if not isinstance(message, dict):
        raise ProtocolError("the first message must be a hello map")
    version = message.get("version")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {version!r}, this server speaks {PROTOCOL_VERSION}")
    if token is not None:
        given = message.get("token")
        if not isinstance(given, str) or not hmac.compare_digest(given.encode(), token.encode()):
            raise ProtocolError("wrong or missing token")
    if message.get("role", "lockstep") not in ROLES:
        raise ProtocolError(f"role must be one of {', '.join(ROLES)}")
    if not isinstance(message.get("wire"), str):
        raise ProtocolError("the hello names no wire")
    return message


def refusal(reason: str) -> dict[str, Any]:
    return {"ok": False, "error": reason}


def frame_flags(
    extended: bool, remote: bool, fd: bool, brs: bool = False, esi: bool = False
) -> int:
    return (
        FLAG_EXTENDED * extended + FLAG_REMOTE * remote + FLAG_FD * fd + FLAG_BRS * brs
        + FLAG_ESI * esi
    )  # fmt: skip

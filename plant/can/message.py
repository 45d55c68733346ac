"""The CAN frame the simulated hardware holds, and python-can Messages made from it fast.

`Frame` is a frame inside the simulation: what firmware builds and sends (`data_frame`), what
the wire carries (a python-can Message is read into one once, when it is sent: `frame_of`), and
what a controller receives (`received`: the same fields with the end-of-frame timestamp). It has
the fields of a python-can Message with the same names, so code that reads a frame reads either
(`CanFrame`), but it is a compiled class: building and reading one costs a few native stores
and loads where a Message costs an attribute lookup each. A Frame is never changed once built:
the wire hands one received Frame to every firmware node that accepts it, and a sender that
changes its Message after `send` changes nothing on the bus (SocketCAN copies a frame when it
is written, too).

python-can code gets Messages: `as_message` builds one per receiving bus and per tap event.
`can.Message.__init__` takes thirteen keyword arguments and is the largest single cost of a
frame; when python-can's Message has exactly the slots below, `as_message` fills a new instance
directly, with the values its constructor would set (hil_tests/test_message.py compares them);
any other python-can version goes through the constructor.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import Any, Final, Protocol

import can

MESSAGE_FIELDS: Final = frozenset(
    (
        "timestamp",
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_error_frame",
        "channel",
        "dlc",
        "data",
        "is_fd",
        "is_rx",
        "bitrate_switch",
        "error_state_indicator",
    )
)
FILL_DIRECTLY: Final = (
    set(getattr(can.Message, "__slots__", ())) - {"__weakref__"} == MESSAGE_FIELDS
)
_new_message = object.__new__


class CanFrame(Protocol):
    """What frame handlers read: a `Frame` from the HAL, or a python-can Message."""

    @property
    def timestamp(self) -> float: ...
    @property
    def arbitration_id(self) -> int: ...
    @property
    def is_extended_id(self) -> bool: ...
    @property
    def is_remote_frame(self) -> bool: ...
    @property
    def is_error_frame(self) -> bool: ...
    @property
    def is_fd(self) -> bool: ...
    @property
    def dlc(self) -> int: ...
    @property
    def data(self) -> bytes | bytearray: ...


class Frame:
    """One CAN data or remote frame (no payload if remote), as python-can names its fields."""

    def __init__(
        self,
        arbitration_id: int,
        data: bytes,
        dlc: int,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_fd: bool = False,
        bitrate_switch: bool = False,
        error_state_indicator: bool = False,
        timestamp: float = 0.0,
        channel: str | None = None,
        is_rx: bool = True,
    ) -> None:
        self.arbitration_id = arbitration_id
        self.data = data
        self.dlc = dlc
        self.is_extended_id = is_extended_id
        self.is_remote_frame = is_remote_frame
        self.is_error_frame = False  # error frames are the wire's own events, never a Frame
        self.is_fd = is_fd
        self.bitrate_switch = bitrate_switch
        self.error_state_indicator = error_state_indicator
        self.timestamp = timestamp
        self.channel = channel
        self.is_rx = is_rx

    def __repr__(self) -> str:
        return (
            f"Frame(0x{self.arbitration_id:X}, {self.data.hex()!r}, dlc={self.dlc}, "
            f"t={self.timestamp})"
        )


def data_frame(arbitration_id: int, data: bytes | bytearray) -> Frame:
    """A classic data frame with an 11-bit identifier, as firmware sends them (the controller
    validates it)."""
    return Frame(arbitration_id, bytes(data), len(data))


def frame_of(msg: can.Message) -> Frame:
    """The frame a python-can Message describes, copied (TypeError for fields of the wrong
    type, as a Message built with `check=False` may hold)."""
    # read untyped: compiled against python-can's annotations, reading a declared int field
    # that holds a str would raise mypyc's own TypeError before the check below
    fields: Any = msg
    arbitration_id, dlc = fields.arbitration_id, fields.dlc
    if not (isinstance(arbitration_id, int) and isinstance(dlc, int)):
        raise TypeError(f"identifier and DLC must be ints, got {arbitration_id!r}, {dlc!r}")
    remote = bool(msg.is_remote_frame)
    return Frame(
        arbitration_id,
        b"" if remote else bytes(msg.data),
        dlc,
        is_extended_id=bool(msg.is_extended_id),
        is_remote_frame=remote,
        is_fd=bool(msg.is_fd),
        bitrate_switch=bool(msg.bitrate_switch),
        error_state_indicator=bool(msg.error_state_indicator),
    )


def received(frame: Frame, timestamp: float, channel: str, is_rx: bool) -> Frame:
    """`frame` as a controller receives it at `timestamp` on `channel` (its payload shared)."""
    return Frame(
        frame.arbitration_id,
        frame.data,
        frame.dlc,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_fd=frame.is_fd,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
        timestamp=timestamp,
        channel=channel,
        is_rx=is_rx,
    )


def as_message(frame: Frame) -> can.Message:
    """What `can.Message(timestamp=..., ..., check=False)` builds for `frame`: a new Message
    with its own payload, which its python-can receiver may change."""
    if not FILL_DIRECTLY:
        return _constructed(frame)
    msg = _new_message(can.Message)
    msg.timestamp = frame.timestamp
    msg.arbitration_id = frame.arbitration_id
    msg.is_extended_id = frame.is_extended_id
    msg.is_remote_frame = frame.is_remote_frame
    msg.is_error_frame = False
    msg.channel = frame.channel
    msg.is_fd = frame.is_fd
    msg.is_rx = frame.is_rx
    msg.bitrate_switch = frame.bitrate_switch
    msg.error_state_indicator = frame.error_state_indicator
    msg.data = bytearray(frame.data)
    msg.dlc = frame.dlc
    return msg


def _constructed(frame: Frame) -> can.Message:
    return can.Message(
        timestamp=frame.timestamp,
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=False,
        channel=frame.channel,
        dlc=frame.dlc,
        data=frame.data,
        is_fd=frame.is_fd,
        is_rx=frame.is_rx,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
        check=False,
    )

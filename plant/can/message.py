"""python-can Messages built fast, and the fields of a frame in flight.

`FrameFields` is what the wire carries: a queued frame's fields read out of its python-can
Message once, when it is sent. The controller, the arbitration and the fault rules then read
native fields, and a sender that changes its Message afterwards changes nothing on the bus
(SocketCAN copies a frame when it is written, too).

`can.Message.__init__` takes thirteen keyword arguments and is the largest single cost of a
frame (about 2 us per receiver, and again per frame sent). When python-can's Message has exactly
the slots below, these functions fill a new instance directly, with the values its constructor
would set (hil_tests/test_message.py compares them); any other python-can version goes through
the constructor.
"""

from __future__ import annotations

import can

MESSAGE_FIELDS = frozenset(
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
FILL_DIRECTLY = set(getattr(can.Message, "__slots__", ())) - {"__weakref__"} == MESSAGE_FIELDS
_new_message = object.__new__


def data_frame(arbitration_id: int, data: bytes | bytearray) -> can.Message:
    """`can.Message(arbitration_id=..., data=..., is_extended_id=False, check=False)`: a classic
    data frame with an 11-bit identifier, as firmware sends them. The controller validates it."""
    if not FILL_DIRECTLY:
        return can.Message(
            arbitration_id=arbitration_id, data=data, is_extended_id=False, check=False
        )
    msg = _new_message(can.Message)
    msg.timestamp = 0.0
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = False
    msg.is_remote_frame = False
    msg.is_error_frame = False
    msg.channel = None
    msg.is_fd = False
    msg.is_rx = True
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.data = bytearray(data)
    msg.dlc = len(data)
    return msg


class FrameFields:
    """The fields of a frame sent on the wire, copied from its Message (no payload if remote)."""

    def __init__(self, msg: can.Message) -> None:
        arbitration_id, dlc = msg.arbitration_id, msg.dlc
        if not (isinstance(arbitration_id, int) and isinstance(dlc, int)):
            raise TypeError(f"identifier and DLC must be ints, got {arbitration_id!r}, {dlc!r}")
        self.arbitration_id: int = arbitration_id
        self.is_extended_id = bool(msg.is_extended_id)
        self.is_remote_frame = remote = bool(msg.is_remote_frame)
        self.is_fd = bool(msg.is_fd)
        self.bitrate_switch = bool(msg.bitrate_switch)
        self.error_state_indicator = bool(msg.error_state_indicator)
        self.dlc: int = dlc
        self.data = b"" if remote else bytes(msg.data)


def received_copy(frame: FrameFields, timestamp: float, channel: str, is_rx: bool) -> can.Message:
    """What `can.Message(timestamp=..., ..., check=False)` builds for a receiver of `frame`."""
    if not FILL_DIRECTLY:
        return _constructed_copy(frame, timestamp, channel, is_rx)
    copy = _new_message(can.Message)
    copy.timestamp = timestamp
    copy.arbitration_id = frame.arbitration_id
    copy.is_extended_id = frame.is_extended_id
    copy.is_remote_frame = frame.is_remote_frame
    copy.is_error_frame = False
    copy.channel = channel
    copy.is_fd = frame.is_fd
    copy.is_rx = is_rx
    copy.bitrate_switch = frame.bitrate_switch
    copy.error_state_indicator = frame.error_state_indicator
    copy.data = bytearray(frame.data)
    copy.dlc = frame.dlc
    return copy


def _constructed_copy(
    frame: FrameFields, timestamp: float, channel: str, is_rx: bool
) -> can.Message:
    return can.Message(
        timestamp=timestamp,
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=False,
        channel=channel,
        dlc=frame.dlc,
        data=frame.data,
        is_fd=frame.is_fd,
        is_rx=is_rx,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
        check=False,
    )

"""python-can Messages built fast: the wire's received copies and firmware's plain data frames.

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


def received_copy(
    msg: can.Message, payload: bytes, timestamp: float, channel: str, is_rx: bool
) -> can.Message:
    """What `can.Message(timestamp=..., ..., check=False)` builds for a receiver of `msg`."""
    if not FILL_DIRECTLY:
        return _constructed_copy(msg, payload, timestamp, channel, is_rx)
    copy = _new_message(can.Message)
    copy.timestamp = timestamp
    copy.arbitration_id = msg.arbitration_id
    copy.is_extended_id = msg.is_extended_id
    copy.is_remote_frame = remote = msg.is_remote_frame
    copy.is_error_frame = False
    copy.channel = channel
    copy.is_fd = msg.is_fd
    copy.is_rx = is_rx
    copy.bitrate_switch = msg.bitrate_switch
    copy.error_state_indicator = msg.error_state_indicator
    copy.data = bytearray() if remote else bytearray(payload)
    copy.dlc = msg.dlc
    return copy


def _constructed_copy(
    msg: can.Message, payload: bytes, timestamp: float, channel: str, is_rx: bool
) -> can.Message:
    return can.Message(
        timestamp=timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=False,
        channel=channel,
        dlc=msg.dlc,
        data=payload,
        is_fd=msg.is_fd,
        is_rx=is_rx,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        check=False,
    )

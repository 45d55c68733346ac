"""Frames and the Messages made from them: the same fields python-can's constructor sets."""

import can
import pytest

from canbench.plant.can.message import (
    FILL_DIRECTLY,
    MESSAGE_FIELDS,
    as_message,
    data_frame,
    frame_of,
    received,
)

SENT = [
    {"arbitration_id": 0x701, "data": b"\x05", "is_extended_id": False},
    {"arbitration_id": 0x1ABCDE, "data": bytes(8), "is_extended_id": True},
    {"arbitration_id": 0x123, "is_remote_frame": True, "dlc": 4, "is_extended_id": False},
    {"arbitration_id": 0x10, "data": bytes(12), "is_fd": True, "bitrate_switch": True},
]


def fields(msg) -> dict:
    return {name: getattr(msg, name) for name in MESSAGE_FIELDS}


def test_this_python_can_is_filled_directly():
    # if python-can changes its slots the builders fall back to the constructor; say so here
    assert FILL_DIRECTLY


@pytest.mark.parametrize("data", [b"", b"\x01", bytes(range(8)), bytearray(b"\xff\x00")])
def test_a_data_frame_has_the_fields_of_the_message_python_can_would_build(data):
    built = data_frame(0x181, data)
    expected = can.Message(arbitration_id=0x181, data=data, is_extended_id=False, check=False)
    assert fields(built) == fields(expected)
    assert as_message(built).equals(expected, timestamp_delta=None)


@pytest.mark.parametrize("kwargs", SENT)
@pytest.mark.parametrize("is_rx", [True, False])
def test_a_received_frame_as_a_message_matches_the_constructor(kwargs, is_rx):
    sent = can.Message(**kwargs)
    payload = bytes(sent.data)
    frame = frame_of(sent)
    sent.data[:] = bytes(len(sent.data))  # the sender reuses its Message: the frame keeps its own
    sent.arbitration_id += 1
    copy = as_message(received(frame, 1.25, "can0", is_rx))
    expected = can.Message(
        timestamp=1.25,
        arbitration_id=sent.arbitration_id - 1,
        is_extended_id=sent.is_extended_id,
        is_remote_frame=sent.is_remote_frame,
        channel="can0",
        dlc=sent.dlc,
        data=payload,
        is_fd=sent.is_fd,
        is_rx=is_rx,
        bitrate_switch=sent.bitrate_switch,
        error_state_indicator=sent.error_state_indicator,
    )
    assert fields(copy) == fields(expected)
    assert type(copy.data) is bytearray and copy.data is not sent.data  # the receiver's own


def test_every_receiving_bus_gets_a_message_of_its_own():
    frame = received(data_frame(0x181, b"\x01\x02"), 0.5, "can0", True)
    first, second = as_message(frame), as_message(frame)
    first.data[0] = 0xFF
    assert second.data == bytearray(b"\x01\x02") and frame.data == b"\x01\x02"


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id="0x10", is_extended_id=False, check=False),
        can.Message(arbitration_id=0x10, dlc=1.0, is_extended_id=False, check=False),
    ],
    ids=["id", "float dlc"],
)
def test_a_message_with_fields_of_the_wrong_type_is_no_frame(msg):
    with pytest.raises(TypeError, match="must be ints"):
        frame_of(msg)

"""The fast Message builders set exactly what python-can's constructor sets."""

import can
import pytest

from canbench.plant.can.message import (
    FILL_DIRECTLY,
    MESSAGE_FIELDS,
    FrameFields,
    data_frame,
    received_copy,
)


def fields(msg: can.Message) -> dict:
    return {name: getattr(msg, name) for name in MESSAGE_FIELDS}


def test_this_python_can_is_filled_directly():
    # if python-can changes its slots the builders fall back to the constructor; say so here
    assert FILL_DIRECTLY


@pytest.mark.parametrize("data", [b"", b"\x01", bytes(range(8)), bytearray(b"\xff\x00")])
def test_data_frame_matches_the_constructor(data):
    built = data_frame(0x181, data)
    expected = can.Message(arbitration_id=0x181, data=data, is_extended_id=False, check=False)
    assert fields(built) == fields(expected)
    assert type(built.data) is bytearray
    assert built.equals(expected, timestamp_delta=None)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"arbitration_id": 0x701, "data": b"\x05", "is_extended_id": False},
        {"arbitration_id": 0x1ABCDE, "data": bytes(8), "is_extended_id": True},
        {"arbitration_id": 0x123, "is_remote_frame": True, "dlc": 4, "is_extended_id": False},
        {"arbitration_id": 0x10, "data": bytes(12), "is_fd": True, "bitrate_switch": True},
    ],
)
@pytest.mark.parametrize("is_rx", [True, False])
def test_received_copy_matches_the_constructor(kwargs, is_rx):
    sent = can.Message(**kwargs)
    payload = bytes(sent.data)
    frame = FrameFields(sent)
    sent.data[:] = bytes(len(sent.data))  # the sender reuses its Message: the frame keeps its own
    sent.arbitration_id += 1
    copy = received_copy(frame, 1.25, "can0", is_rx)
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
    assert copy.data is not sent.data  # a receiver may change its copy

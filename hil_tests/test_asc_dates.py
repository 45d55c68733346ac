"""python-can's private ASC methods that `canbench.tools.asc_dates` relies on still behave as
it assumes: an upgrade that changes them fails here, by name, not as shifted log stamps."""

from __future__ import annotations

import io
import time

import can
import pytest

from canbench.tools.asc_dates import EpochAscWriter, asc_start_s

EPOCH_S = 1_767_225_600.0  # 2026-01-01T00:00:00Z


def test_python_can_still_has_the_private_methods_canbench_overrides():
    assert callable(can.ASCWriter._format_header_datetime)
    assert callable(can.ASCReader._datetime_to_timestamp)


def written(epoch_s: float) -> str:
    stream = io.StringIO()
    writer = EpochAscWriter(stream, epoch_s=epoch_s)
    writer.on_message_received(can.Message(timestamp=epoch_s + 0.5, arbitration_id=0x10, data=b"x"))
    text = stream.getvalue()
    writer.stop()
    return text


def test_the_header_is_dated_from_the_epoch_in_utc():
    text = written(EPOCH_S)
    assert text.splitlines()[0].startswith("date Thu Jan 01 ")
    assert "Begin Triggerblock Thu Jan 01" in text


@pytest.mark.parametrize("zone", ["UTC", "America/New_York", "Asia/Kolkata"])
def test_the_start_reads_back_as_the_epoch_in_every_time_zone(zone, monkeypatch):
    if not hasattr(time, "tzset"):
        pytest.skip("time.tzset is POSIX only")
    monkeypatch.setenv("TZ", zone)
    time.tzset()
    try:
        reader = can.ASCReader(io.StringIO(written(EPOCH_S)))
        (msg,) = list(reader)
        assert asc_start_s(reader) == EPOCH_S
        assert msg.timestamp == pytest.approx(0.5)
    finally:
        monkeypatch.undo()
        time.tzset()

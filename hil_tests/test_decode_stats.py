"""Decoding logs with the DBC, and what a log's statistics say about the bus that made it."""

import io

import can
import pytest

from canbench.plant.can.bitstream import frame_bits
from canbench.tools.cli import main
from canbench.tools.decode import decode_log, load_dbc
from canbench.tools.log_stats import compute_stats, log_stats
from canbench.tools.plots.bus_load import plot_bus_load
from canbench.tools.replay import read_log
from canbench.tools.runner import RunOptions, run_scenario

BITRATE_BPS = 500_000
EPOCH_S = 1_767_225_600.0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    path = tmp_path_factory.mktemp("decode") / "demo.log"
    summary = run_scenario(
        RunOptions("demo", duration_s=1.0, params={"rate_hz": 100.0}, log_path=path)
    )
    return path, summary


def _frame(t_s, can_id, data, extended=False):
    return can.Message(
        timestamp=EPOCH_S + t_s,
        arbitration_id=can_id,
        data=data,
        is_extended_id=extended,
        channel="can0",
    )


def _write(path, messages):
    with can.Logger(path) as writer:
        for msg in messages:
            writer.on_message_received(msg)
    return path


def test_decoded_demo_frames_count_up_and_echo_their_sample(demo):
    path, _ = demo
    frames = list(decode_log(path))
    sensor = [f for f in frames if f.message_name == "DemoSensor"]
    echo = [f for f in frames if f.message_name == "DemoEcho"]
    assert [f.signals["counter"] for f in sensor] == list(range(100))
    assert [f.signals for f in echo] == [f.signals for f in sensor]
    assert max(abs(f.signals["sample"]) for f in sensor) <= 1000
    assert "DemoSensor(counter=3, sample=" in sensor[3].format()


def test_unknown_and_malformed_frames_are_shown_raw(tmp_path):
    path = _write(
        tmp_path / "odd.log",
        [_frame(0.0, 0x7FF, b"\x11\x22"), _frame(0.001, 0x020, b"\x01"), _frame(0.002, 0x020, b"")],
    )
    unknown, short, empty = decode_log(path)
    assert unknown.message_name is None and unknown.signals is None
    assert unknown.format().endswith("7FF  [2] 11 22")
    assert short.message_name == "DemoSensor" and short.signals is None
    assert "DemoSensor:" in short.problem and "(DemoSensor:" in short.format()
    assert empty.signals is None


def test_an_extended_id_is_not_taken_for_the_standard_one(tmp_path):
    path = _write(tmp_path / "ext.log", [_frame(0.0, 0x020, b"\x01\x00\x02\x00", extended=True)])
    (frame,) = decode_log(path)
    assert frame.message_name is None and frame.id_text() == "00000020"


def test_stats_recount_the_wires_exact_bits(demo):
    path, summary = demo
    stats = log_stats(path, bitrate_bps=BITRATE_BPS)
    assert stats.frames == summary["bus"]["frames"] == 200
    assert stats.bits == summary["bus"]["bits"]  # same bitstream, stuff bits included
    for can_id in (0x020, 0x021):
        per_id = stats.per_id[(can_id, False)]
        assert per_id.rate_hz == pytest.approx(100.0, rel=1e-3)
        assert per_id.mean_period_s == pytest.approx(0.01, rel=1e-3)
    # the busy time over the logged span: the summary's mean load, rescaled to that span
    busy_s = summary["bus"]["bus_load"] * summary["sim_s"]
    assert stats.busy_s == pytest.approx(busy_s, rel=1e-3)


def test_echo_latency_is_exactly_the_echo_frame_time(demo):
    """The responder queues its echo at the sensor frame's end of frame; the echo then waits the
    3-bit intermission and takes its own frame time (which includes the next intermission)."""
    path, _ = demo
    stats = log_stats(path, bitrate_bps=BITRATE_BPS, pairs=[(0x020, 0x021)])
    pair = stats.latency[(0x020, 0x021)]
    assert pair.count == 100 and pair.unanswered == 0
    echoes = [msg for msg in read_log(path) if msg.arbitration_id == 0x021]
    for latency, echo in zip(pair.latencies_s, echoes, strict=True):
        echo_s = frame_bits(0x021, bytes(echo.data)).total_bits / BITRATE_BPS
        assert latency == pytest.approx(echo_s, abs=2e-6)  # candump stamps: 1 us resolution


def test_sdo_requests_and_answers_are_paired_automatically():
    frames = [
        _frame(0.000, 0x601, bytes(8)),
        _frame(0.002, 0x581, bytes(8)),  # 2 ms
        _frame(0.010, 0x601, bytes(8)),  # never answered
        _frame(0.020, 0x601, bytes(8)),
        _frame(0.025, 0x581, bytes(8)),  # 5 ms
    ]
    stats = compute_stats(frames, bitrate_bps=BITRATE_BPS)
    pair = stats.latency[(0x601, 0x581)]
    assert pair.latencies_s == pytest.approx([0.002, 0.005], abs=1e-6)  # float epoch stamps
    assert pair.unanswered == 1


def test_a_back_to_back_burst_loads_its_window_fully():
    """Frames end to end for 0.1 s, then silence: the busy window reads ~100 %, the rest 0."""
    frame_s = frame_bits(0x100, bytes(8)).total_bits / BITRATE_BPS
    count = round(0.1 / frame_s)
    burst = [_frame(0.1 + (i + 1) * frame_s, 0x100, bytes(8)) for i in range(count)]
    tail = [_frame(0.4, 0x7E0, b"\x00")]
    stats = compute_stats(burst + tail, bitrate_bps=BITRATE_BPS, window_s=0.1)
    loads = [load for _, load, _ in stats.load_series()]
    assert loads[0] == pytest.approx(1.0, abs=0.01)
    assert max(loads[1:]) < 0.01
    assert stats.peak_load == pytest.approx(1.0, abs=0.01)
    assert stats.mean_load == pytest.approx(0.1 / stats.duration_s, rel=0.02)


def test_error_frames_are_counted(tmp_path):
    error = can.Message(timestamp=EPOCH_S + 0.001, is_error_frame=True, channel="can0")
    stats = compute_stats([_frame(0.0, 0x10, b""), error], bitrate_bps=BITRATE_BPS)
    assert (stats.frames, stats.error_frames) == (1, 1)


def test_the_bus_load_plot_is_written(demo, tmp_path):
    path, _ = demo
    names = {(m.frame_id, m.is_extended_frame): m.name for m in load_dbc().messages}
    out = plot_bus_load(log_stats(path), tmp_path / "load.png", names=names)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_decode_shows_raw_bytes_units_and_hex_where_the_dbc_says(tmp_path):
    sdo = _frame(0.0, 0x602, bytes([0x2F, 0x60, 0x60, 0x00, 0x0A, 0, 0, 0]))
    emcy = _frame(0.001, 0x082, bytes([0x10, 0x73, 0x81, 0x01, 0x00, 0x00, 0x10, 0x00]))
    path = _write(tmp_path / "sdo.log", [sdo, emcy])
    request, fault = decode_log(path)
    text = request.format()
    assert "602  [8] 2f 60 60 00 0a 00 00 00" in text and "Index=0x6060, Subindex=0" in text
    assert "ErrorCode=0x7310, ErrorRegister=0x81" in fault.format()
    assert "TimeMs=16 ms" in fault.format()
    assert fault.as_json()["signals"]["ErrorCode"] == 0x7310
    assert fault.as_json()["units"] == {"TimeMs": "ms"}


def test_decode_names_numbered_channels_after_the_runs_wire(tmp_path):
    log = tmp_path / "run.blf"
    run_scenario(RunOptions("demo", 0.05, log_path=log))
    out = io.StringIO()
    assert main(["decode", str(log)], out=out) == 0
    assert {line.split()[1] for line in out.getvalue().splitlines()} == {"can0"}

"""stats, replay and decode know a log's bitrate without flags, say where it came from, say so
in one line when nothing tells; replay keeps the log's timing at its bitrate and reports every
late frame at one it does not fit."""

import json

import can
import pytest

from canbench.tools.bitrate import infer_bitrate, read_sidecar, sidecar_path
from canbench.tools.cli import main
from canbench.tools.replay import read_log
from canbench.tools.runner import RunOptions, run_scenario

GRIPPER_S = 1.0


@pytest.fixture(scope="module")
def gripper(tmp_path_factory):
    """A gripper run (1 Mbit/s wire) with its log, metadata and summary."""
    folder = tmp_path_factory.mktemp("gripper")
    log = folder / "gripper.log"
    summary = run_scenario(RunOptions("gripper", GRIPPER_S, log_path=log))
    return log, summary


def cli(capsys, *argv):
    code = main([str(arg) for arg in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err.strip().splitlines()


def value(out, key):
    line = next(line for line in out.splitlines() if line.startswith(key))
    return line[len(key) :].strip()


def test_the_run_writes_the_wires_bitrate_beside_its_log(gripper):
    log, summary = gripper
    meta = read_sidecar(log)
    assert meta["bitrate_bps"] == summary["bus"]["bitrate_bps"] == 1_000_000
    assert meta["channel"] == "can0" and meta["log_bytes"] == log.stat().st_size


def test_stats_without_flags_gives_the_summarys_bus_load(gripper, capsys):
    log, summary = gripper
    code, out, _ = cli(capsys, "stats", log)
    assert code == 0
    assert value(out, "bitrate") == "1000000 bit/s from the log's metadata (gripper.log.meta.json)"
    mean_percent = float(value(out, "bus load").split()[0])
    assert mean_percent == pytest.approx(summary["bus"]["bus_load"] * 100, abs=0.1)


def test_without_metadata_the_bitrate_is_inferred_exactly(gripper, tmp_path, capsys):
    log, summary = gripper
    bare = tmp_path / "bare.log"
    bare.write_bytes(log.read_bytes())  # no sidecar beside it
    code, out, _ = cli(capsys, "stats", bare)
    assert code == 0 and value(out, "bitrate").startswith("1000000 bit/s inferred from")
    mean_percent = float(value(out, "bus load").split()[0])
    assert mean_percent == pytest.approx(summary["bus"]["bus_load"] * 100, abs=0.1)


@pytest.mark.parametrize("bitrate", [125_000, 250_000, 500_000, 1_000_000])
def test_inference_names_the_wires_bitrate(tmp_path, bitrate):
    log = tmp_path / "demo.log"
    run_scenario(RunOptions("demo", 0.3, log_path=log, params={"bitrate_bps": bitrate}))
    rate, exact = infer_bitrate(list(read_log(log)))
    assert rate == bitrate and exact >= 3


def spaced_log(path, period_s=0.001, count=20):
    """Frames 1 ms apart: nothing back to back, so nothing to infer the bitrate from."""
    with can.Logger(path) as writer:
        for i in range(count):
            writer.on_message_received(
                can.Message(timestamp=100 + i * period_s, arbitration_id=0x123, data=[i])
            )
    return path


def test_a_log_that_cannot_tell_asks_for_bitrate_in_one_line(tmp_path, capsys):
    log = spaced_log(tmp_path / "spaced.log")
    for command in ("stats", "replay"):
        code, _, err = cli(capsys, command, log)
        assert code == 2 and len(err) == 1
        assert err[0].startswith(f"canbench: error: cannot tell the bitrate of {log}")
        assert err[0].endswith("give --bitrate")
    code, out, err = cli(capsys, "decode", log)  # decoding needs no bitrate: a note, exit 0
    assert code == 0 and len(out.splitlines()) == 20
    assert err == [f"canbench: note: {err[0][len('canbench: note: ') :]}"] and "--bitrate" in err[0]
    code, out, _ = cli(capsys, "stats", log, "--bitrate", 250_000)
    assert code == 0 and value(out, "bitrate") == "250000 bit/s from --bitrate"


def test_the_dbcs_baudrate_is_used_when_the_log_has_no_metadata(tmp_path, capsys):
    log = spaced_log(tmp_path / "spaced.log")
    dbc = tmp_path / "bus.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_:\n\n'
        'BA_DEF_  "Baudrate" INT 1 1000000;\nBA_DEF_DEF_  "Baudrate" 500000;\n'
        'BA_ "Baudrate" 250000;\n'
    )
    code, out, _ = cli(capsys, "stats", log, "--dbc", dbc)
    assert code == 0 and value(out, "bitrate") == f"250000 bit/s from the Baudrate of {dbc}"


def test_metadata_of_another_file_is_not_trusted(gripper, tmp_path, capsys):
    log, _ = gripper
    copy = tmp_path / "edited.log"
    copy.write_bytes(log.read_bytes()[:-200])  # cut: the sidecar's size no longer matches
    sidecar_path(copy).write_text(sidecar_path(log).read_text())
    assert read_sidecar(copy) is None
    meta = json.loads(sidecar_path(log).read_text())
    sidecar_path(copy).write_text(json.dumps({**meta, "log_bytes": copy.stat().st_size}))
    assert read_sidecar(copy)["bitrate_bps"] == 1_000_000


def test_the_sidecar_is_an_output_the_collision_checks_cover(tmp_path, capsys):
    log = tmp_path / "x.log"
    code, _, err = cli(capsys, "run", "demo", "--log", log, "--summary", f"{log}.meta.json")
    assert code == 2 and len(err) == 1 and "is the same file as the summary" in err[0]


def test_replay_at_the_logs_bitrate_keeps_every_frames_end(gripper, tmp_path, capsys):
    log, _ = gripper
    again = tmp_path / "again.log"
    code, out, _ = cli(capsys, "replay", log, "--log", again)
    assert code == 0 and value(out, "late frames").startswith("none")
    original, replayed = list(read_log(log)), list(read_log(again))
    assert [m.arbitration_id for m in replayed] == [m.arbitration_id for m in original]
    offsets = [m.timestamp - original[0].timestamp for m in original]
    again_offsets = [m.timestamp - replayed[0].timestamp for m in replayed]
    assert max(abs(a - b) for a, b in zip(offsets, again_offsets, strict=True)) <= 1.5e-6


def test_replay_at_a_bitrate_the_log_does_not_fit_reports_each_late_frame(gripper, capsys):
    log, summary = gripper
    code, out, err = cli(capsys, "replay", log, "--bitrate", 125_000)
    assert code == 0 and not [line for line in err if "error" in line]
    frames = summary["bus"]["frames"]
    assert value(out, "replayed") == f"{frames} frames ({frames} on the wire)"
    late = [line.split() for line in out.splitlines() if line.startswith("late  ")]
    count = int(value(out, "late frames").split()[0])
    assert len(late) == count > frames / 2  # 8x slower than the wire it was recorded on
    lateness_ms = [float(row[-2].lstrip("+")) for row in late]
    assert all(ms > 0 for ms in lateness_ms)
    assert max(lateness_ms) > 100  # 20 % load at 1 Mbit/s is 160 % at 125 kbit/s: a backlog

"""Outputs lose nothing: inputs are never clobbered, bad output paths fail before the run, every
format holds the summary's frame count, a second signal cannot cut the shutdown short, and the
bytes do not depend on the time zone."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import can
import pytest

from canbench.tools.output_files import atomic_output
from canbench.tools.runner import RunOptions, run_scenario
from hil_tests.test_log_integrity import start_long_run

CLI = [sys.executable, "-m", "canbench.tools.cli"]
WAIT_S = 60.0  # wall-clock bound on each subprocess step (never a measured timing)
#: formats python-can reads back (".txt" and ".mf4" have no reader here)
READABLE_FORMATS = [".log", ".asc", ".blf", ".trc", ".csv", ".db", ".log.gz", ".asc.gz"]

#: python-can's TRC writer leaves error frames out (PCAN-View's format has them, python-can not)
FORMATS_WITHOUT_ERROR_FRAMES = (".trc",)


def run_cli(*args, **kwargs):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=WAIT_S, **kwargs)


def assert_one_line(result, *words):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("canbench: error: "), result.stderr
    for word in words:
        assert word in lines[0]


def demo_log(tmp_path, name="victim.log", duration="0.2"):
    path = tmp_path / name
    result = run_cli("run", "demo", "--duration", duration, "--log", str(path), "--no-progress")
    assert result.returncode == 0, result.stderr
    return path


# -- inputs are never clobbered --------------------------------------------------------------------
def test_replay_onto_its_own_input_is_refused_and_the_input_kept(tmp_path):
    victim = demo_log(tmp_path)
    before = victim.read_bytes()
    result = run_cli("replay", str(victim), "--fast", "--log", str(victim))
    assert_one_line(result, "same file as the input log")
    assert victim.read_bytes() == before
    link = tmp_path / "link.log"  # the same file under another name
    link.symlink_to(victim)
    assert_one_line(run_cli("replay", str(victim), "--log", str(link)), "same file")
    assert victim.read_bytes() == before


def test_two_outputs_on_one_path_are_refused_before_the_run(tmp_path):
    same = tmp_path / "same.log"
    result = run_cli("run", "demo", "--log", str(same), "--summary", str(same))
    assert_one_line(result, "same file as the log")
    assert not same.exists()


def test_a_failed_write_leaves_the_previous_file(tmp_path):
    target = tmp_path / "summary.json"
    target.write_text("previous")
    with pytest.raises(RuntimeError), atomic_output(target) as partial:
        partial.write_text("half")
        raise RuntimeError("the writer died")
    assert target.read_text() == "previous"
    assert list(tmp_path.iterdir()) == [target]  # no partial file left behind


# -- bad output paths: one line, before any simulated time ----------------------------------------
@pytest.mark.parametrize(
    ("option", "name", "words"),
    [
        ("--plot", "x.nosuch", ("unknown plot format", "nosuch")),
        ("--log", "x.nosuch", ("unknown log format", ".nosuch")),
        ("--log", "x.blf.gz", ("gzip works on",)),
        ("--log", "nofolder/x.log", ("no folder",)),
        ("--summary", ".", ("it is a folder",)),
    ],
)
def test_a_bad_output_path_is_one_line_before_the_run(tmp_path, option, name, words):
    summary = tmp_path / "summary.json"
    args = ["run", "gripper", "--summary", str(summary), option, str(tmp_path / name)]
    if option == "--summary":
        args = ["run", "gripper", option, str(tmp_path / name)]
    assert_one_line(run_cli(*args, cwd=tmp_path), *words)
    assert not summary.exists()  # the run never started, so nothing was written


def test_an_mf4_log_without_asammdf_is_one_line(tmp_path):
    try:
        import asammdf  # noqa: F401
    except ImportError:
        result = run_cli("run", "demo", "--log", str(tmp_path / "x.mf4"))
        assert_one_line(result, "needs the asammdf package")
    else:
        pytest.skip("asammdf is installed: .mf4 is written")


def test_stats_refuses_a_plot_over_its_input(tmp_path):
    log = demo_log(tmp_path, "in.log")
    before = log.read_bytes()
    assert_one_line(run_cli("stats", str(log), "--plot", str(log)), "unknown plot format")
    png = tmp_path / "in.png"
    png.write_bytes(before)  # a log that happens to end in .png
    assert_one_line(run_cli("stats", str(png), "--plot", str(png)), "same file as the input")
    assert png.read_bytes() == before


# -- every format holds every frame -------------------------------------------------------------
@pytest.mark.parametrize("suffix", READABLE_FORMATS)
def test_the_log_holds_the_summarys_frame_count_in_every_format(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    options = RunOptions(
        "demo", 0.5, log_path=path, params={"rate_hz": 2000.0}, faults=("corrupt:can0:p=0.02",)
    )
    bus = run_scenario(options)["bus"]
    messages = list(can.LogReader(path))
    frames = [m for m in messages if not m.is_error_frame]
    assert len(frames) == bus["frames"] == bus["logged_frames"] == bus["wire_frames"] > 1500
    if suffix in FORMATS_WITHOUT_ERROR_FRAMES:
        assert len(messages) == len(frames)
    else:
        assert len(messages) - len(frames) == bus["error_frames"] > 0


def test_a_db_log_keeps_every_frame_every_time(tmp_path):
    counts = []
    for attempt in range(2):
        path = tmp_path / f"run{attempt}.db"
        bus = run_scenario(RunOptions("demo", 1.0, log_path=path, params={"rate_hz": 1000.0}))[
            "bus"
        ]
        with sqlite3.connect(path) as db:
            (rows,) = db.execute("SELECT COUNT(*) FROM messages").fetchone()
        assert rows == bus["frames"] + bus["error_frames"] == bus["logged_frames"]
        counts.append(rows)
    assert counts[0] == counts[1] > 1000


# -- signals during shutdown ----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("first", "second", "code"),
    [
        (signal.SIGTERM, signal.SIGTERM, 143),
        (signal.SIGINT, signal.SIGINT, 130),
        (signal.SIGINT, signal.SIGTERM, 130),
    ],
)
def test_a_second_signal_does_not_cut_the_shutdown_short(tmp_path, first, second, code):
    process, log, summary_path = start_long_run(
        tmp_path, ".blf", ("--fault", "corrupt:can0:p=0.01")
    )
    process.send_signal(first)
    time.sleep(0.005)  # while the first one's shutdown is under way
    process.send_signal(second)
    _, stderr = process.communicate(timeout=WAIT_S)
    assert process.returncode == code, stderr.decode()
    assert b"Traceback" not in stderr
    summary = json.loads(summary_path.read_text())
    assert summary["interrupted"] is True and summary["signal"] == first.name
    frames = [m for m in can.BLFReader(log) if not m.is_error_frame]  # the container is closed
    assert len(frames) == summary["bus"]["logged_frames"] == summary["bus"]["wire_frames"]


# -- bytes --------------------------------------------------------------------------------------
def test_asc_bytes_do_not_depend_on_the_time_zone(tmp_path):
    logs = []
    for zone in ("UTC", "Asia/Tokyo", "America/Los_Angeles"):
        path = tmp_path / f"{zone.replace('/', '_')}.asc"
        env = {**os.environ, "TZ": zone}
        result = run_cli("run", "demo", "--duration", "0.1", "--log", str(path), env=env)
        assert result.returncode == 0, result.stderr
        logs.append(path.read_bytes())
    assert logs[0] == logs[1] == logs[2]
    assert logs[0].startswith(b"date Thu Jan 01 00:00:00.0 2026\n")  # the virtual epoch, UTC


@pytest.mark.parametrize("suffix", [".log.gz", ".asc.gz", ".csv.gz"])
def test_gzip_logs_are_byte_identical_for_a_seed(tmp_path, suffix):
    blobs = []
    for name in ("a", "b"):
        path = tmp_path / f"{name}{suffix}"
        run_scenario(RunOptions("demo", 0.2, seed=3, log_path=path))
        blobs.append(path.read_bytes())
    assert blobs[0] == blobs[1]

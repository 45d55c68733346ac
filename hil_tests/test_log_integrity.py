"""Logs lose nothing: every frame under full load, a complete file after SIGINT or SIGTERM, and
one clear line (exit 2) instead of a silent loss on a full or read-only disk."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from canbench.plant.world import World
from canbench.tools.recorder import LogWriteError, WireRecorder
from canbench.tools.runner import RunOptions, run_scenario
from canbench.tools.scenarios.demo import DemoScenario

#: A bus at 100 % load: a babbler fills every idle bit, with 1 % corruption on top.
FULL_LOAD = ("babble:can0:id=0x7F0", "corrupt:can0:p=0.01")
SIGNAL_WAIT_S = 60.0  # wall-clock bound on each subprocess step (never a measured timing)
CLI = [sys.executable, "-m", "canbench.tools.cli"]


def read_all(path):
    return list(can.LogReader(path))


@pytest.mark.parametrize("ext", [".log", ".asc", ".blf"])
def test_every_frame_on_a_fully_loaded_bus_is_in_the_file(tmp_path, ext):
    path = tmp_path / f"full{ext}"
    summary = run_scenario(
        RunOptions("demo", 0.5, log_path=path, faults=FULL_LOAD, params={"rate_hz": 1000.0})
    )
    bus = summary["bus"]
    assert bus["bus_load"] > 0.97 and bus["peak_load"] > 0.99
    messages = read_all(path)
    frames = [m for m in messages if not m.is_error_frame]
    errors = [m for m in messages if m.is_error_frame]
    assert len(frames) == bus["wire_frames"] == bus["logged_frames"] == bus["frames"]
    assert len(errors) == bus["error_frames"] > 0
    assert bus["wire_frames"] > 1800  # ~3,800 frames/s at 500 kbit/s for 0.5 s


def test_the_log_holds_frames_in_wire_order_with_their_payloads(tmp_path):
    world = World(seed=4)
    scenario = DemoScenario(world, {"rate_hz": 500.0})
    seen = []
    scenario.primary_wire.add_tap(lambda e: seen.append(e))
    recorder = WireRecorder(scenario.primary_wire, tmp_path / "order.log")
    world.kernel.run_for(0.5)
    recorder.close()
    scenario.close()
    logged = read_all(tmp_path / "order.log")
    assert [(m.arbitration_id, bytes(m.data)) for m in logged] == [
        (e.msg.arbitration_id, bytes(e.msg.data)) for e in seen
    ]


# -- signals ----------------------------------------------------------------------------------
FULL_LOAD_ARGS = ("--seed", "9", *(word for spec in FULL_LOAD for word in ("--fault", spec)))


def start_long_run(tmp_path, ext, extra_args=FULL_LOAD_ARGS):
    """A demo run in a CLI subprocess that goes on for ever, once its log has 64 KiB written."""
    log, summary = tmp_path / f"run{ext}", tmp_path / "summary.json"
    args = ["run", "demo", "--duration", "100000", "--set", "rate_hz=2000", *extra_args]
    args += ["--log", str(log), "--summary", str(summary), "--no-progress"]
    process = subprocess.Popen(
        [*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path
    )
    deadline = time.monotonic() + SIGNAL_WAIT_S
    # the log is written beside its path and renamed onto it at the end (tools/output_files.py)
    while not any(p.stat().st_size > 64 * 1024 for p in tmp_path.glob(f".{log.name}.partial*")):
        assert process.poll() is None, process.stderr.read().decode()
        assert time.monotonic() < deadline, "the run never started writing its log"
        time.sleep(0.05)
    return process, log, summary


@pytest.mark.parametrize(
    ("signum", "exit_code", "ext"),
    [
        (signal.SIGINT, 130, ".log"),
        (signal.SIGTERM, 143, ".log"),
        (signal.SIGINT, 130, ".blf"),
        (signal.SIGTERM, 143, ".asc"),
    ],
)
def test_an_interrupted_run_leaves_a_complete_log_and_summary(tmp_path, signum, exit_code, ext):
    process, log, summary_path = start_long_run(tmp_path, ext)
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=SIGNAL_WAIT_S)
    assert process.returncode == exit_code, stderr.decode()
    assert b"Traceback" not in stderr
    summary = json.loads(summary_path.read_text())
    assert summary["interrupted"] is True
    assert summary["signal"] == signal.Signals(signum).name
    messages = read_all(log)  # parses to the end: no torn last line, BLF container closed
    frames = [m for m in messages if not m.is_error_frame]
    assert len(frames) == summary["bus"]["logged_frames"] == summary["bus"]["wire_frames"] > 1000
    assert len(messages) - len(frames) == summary["bus"]["error_frames"]
    if ext == ".log":  # the last line whole: a frame's (" R") or an error frame's (no " R")
        text = log.read_bytes()
        assert text.endswith(b"\n")
        assert re.fullmatch(rb"\(\d+\.\d{6}\) can0 \S+#\S*( R)?", text.splitlines()[-1])


# -- disks that refuse ------------------------------------------------------------------------
def run_cli(args, **kwargs):
    return subprocess.run(
        [*CLI, *args], capture_output=True, text=True, timeout=SIGNAL_WAIT_S, **kwargs
    )


def assert_one_clear_line(result, *words):
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("canbench: error: ")
    for word in words:
        assert word in lines[0]


@pytest.fixture
def full_disk_log(tmp_path):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system")
    link = tmp_path / "full.log"
    link.symlink_to("/dev/full")
    return link


def test_a_log_on_a_full_disk_is_an_error_not_a_silent_loss(full_disk_log):
    with pytest.raises(LogWriteError, match="No space left on device"):
        run_scenario(RunOptions("demo", 0.2, log_path=full_disk_log))
    with pytest.raises(LogWriteError, match="No space left on device"):  # mid-run, not at close
        run_scenario(RunOptions("demo", 60.0, log_path=full_disk_log, params={"rate_hz": 2000.0}))


@pytest.mark.parametrize("what", ["--log", "--summary"])
def test_the_cli_reports_a_full_disk_in_one_line(full_disk_log, what):
    result = run_cli(["run", "demo", "--duration", "0.2", what, str(full_disk_log)])
    assert_one_clear_line(result, "No space left on device", str(full_disk_log))


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder the CLI cannot write to, wherever the checkout lives: as root, a read-only tmpfs
    mounted on it (root ignores modes); otherwise mode 555. Yields it and the error to expect."""
    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        yield folder, "Permission denied"
        folder.chmod(0o755)
        return
    mount = ["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(folder)]
    if shutil.which("mount") is None or subprocess.run(mount, capture_output=True).returncode:
        pytest.skip("root without a read-only mount (no mount privilege): nothing is unwritable")
    try:
        yield folder, "Read-only file system"
    finally:
        subprocess.run(["umount", str(folder)], check=True)


@pytest.mark.parametrize("what", ["--log", "--summary"])
def test_the_cli_reports_a_read_only_folder_in_one_line(read_only_folder, what):
    folder, error = read_only_folder
    target = folder / ("x.log" if what == "--log" else "x.json")
    command = [*CLI, "run", "demo", "--duration", "0.2", what, str(target)]
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=SIGNAL_WAIT_S, cwd=folder.parent
    )
    assert_one_clear_line(result, error, str(target))
    assert not target.exists()


def test_a_log_in_a_missing_folder_or_of_unknown_format_is_one_line(tmp_path):
    missing = run_cli(["run", "demo", "--log", str(tmp_path / "nope" / "x.log")])
    assert_one_clear_line(missing, "no folder")
    unknown = run_cli(["run", "demo", "--log", str(tmp_path / "x.nosuch")])
    assert_one_clear_line(unknown, "unknown log format")

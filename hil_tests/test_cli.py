"""The `canbench` command line: in-process through `main(argv)`, and as a process for exit codes,
signals and the absence of tracebacks."""

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time

import can
import canopen
import pytest

from canbench.tools.cli import main
from canbench.tools.replay import read_log

CLI = [sys.executable, "-m", "canbench.tools.cli"]


def run(*argv):
    out = io.StringIO()
    code = main(list(argv), out=out)
    return code, out.getvalue()


def test_list_shows_each_scenario_with_its_parameters():
    code, text = run("list")
    assert code == 0
    assert text.startswith("demo  (default duration 2 s)")
    assert "--set rate_hz     = 100.0" in text and "sensor frame rate  [0.1..5000]" in text
    assert "--set bitrate_bps = 500000" in text


def test_dbc_prints_the_shipped_dbc():
    code, text = run("dbc")
    path = text.strip()
    assert code == 0 and path.endswith("canbench.dbc") and os.path.isfile(path)


def test_dbc_prints_a_benchs_own_dbc_and_refuses_an_unknown_bench(capsys):
    code, text = run("dbc", "edge-roll")
    path = text.strip()
    assert code == 0 and path.endswith("canbench_edge_roll.dbc") and os.path.isfile(path)
    code, _ = run("dbc", "no-such-bench")
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no bench 'no-such-bench'" in err[0]


@pytest.mark.parametrize(
    ("node", "name"), [("drive", "dd_drive.eds"), ("ckbot", "ckbot_module.eds")]
)
def test_eds_prints_each_node_kinds_eds_which_canopen_reads(node, name):
    code, text = run("eds", node)
    path = text.strip()
    assert code == 0 and path.endswith(name)
    assert canopen.import_od(path, 1)[0x1008].default  # the device name, for every node kind


def test_eds_of_an_unknown_node_kind_is_one_line_and_exit_2(capsys):
    assert run("eds", "toaster")[0] == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_run_writes_log_and_summary_and_prints_a_short_summary(tmp_path):
    log, summary = tmp_path / "demo.log", tmp_path / "demo.json"
    code, text = run(
        "run", "demo", "--duration", "0.5", "--seed", "4", "--set", "rate_hz=50",
        "--log", str(log), "--summary", str(summary),
    )  # fmt: skip
    assert code == 0
    data = json.loads(summary.read_text())
    assert data["params"]["rate_hz"] == 50.0 and data["seed"] == 4
    assert data["result"]["sensor_frames"] == 25 and data["result"]["echoes"] == 25
    assert data["result"]["tx_queue_full"] == {"sensor": 0, "responder": 0}
    assert len(list(read_log(log))) == data["bus"]["frames"] == 50
    lines = dict(line.split(None, 1) for line in text.splitlines() if line.split())
    assert lines["scenario"] == "demo (seed 4)"
    assert lines["frames"] == "50 (0 error frames)"
    assert lines["sensor_frames"] == "25"


def test_fault_specs_reach_the_run(tmp_path):
    summary = tmp_path / "s.json"
    code, _ = run(
        "run", "demo", "--duration", "0.2", "--fault", "corrupt:can0:id=0x020:count=2",
        "--summary", str(summary),
    )  # fmt: skip
    bus = json.loads(summary.read_text())["bus"]
    assert code == 0 and bus["error_frames"] == 2


def test_the_log_format_follows_the_extension(tmp_path):
    for suffix in (".asc", ".blf"):
        log = tmp_path / f"demo{suffix}"
        assert run("run", "demo", "--duration", "0.1", "--log", str(log))[0] == 0
        assert len(list(read_log(log))) == 20


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "nope"], "unknown scenario 'nope'"),
        (["run", "demo", "--set", "rate_hz=fast"], "parameter 'rate_hz' takes a float"),
        (["run", "demo", "--set", "rate_hz=1e6"], "must be <= 5000"),
        (["run", "demo", "--set", "volume=3"], "has no parameter 'volume'"),
        (["run", "demo", "--set", "rate_hz"], "expected KEY=VALUE"),
        (["run", "demo", "--duration", "-1"], "expected a positive number"),
        (["run", "demo", "--realtime", "0"], "expected a positive number"),
        (["run", "demo", "--log", "/no/such/dir/x.log"], "no folder"),
        (["run", "demo", "--log", "x.mp3"], "unknown log format"),
        (["run", "demo", "--fault", "explode:can0"], "unknown fault kind 'explode'"),
        (["run", "demo", "--bridge", "frobcan:0"], "unknown python-can interface 'frobcan'"),
        (["decode", "/no/such.log"], "no log file at /no/such.log"),
        (["stats", "/no/such.log"], "no log file"),
        (["stats", "x.log", "--bitrate", "2M"], "expected a bitrate"),
        (["stats", "x.log", "--pair", "0x601"], "REQUEST_ID:RESPONSE_ID"),
        (["replay", "/no/such.log"], "no log file"),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
        ([], "required: COMMAND"),
    ],
)
def test_errors_are_one_line_and_exit_2(capsys, argv, message):
    code, text = run(*argv)
    err = capsys.readouterr().err
    assert code == 2 and text == ""
    assert err.startswith("canbench: error: ") and err.count("\n") == 1
    assert message in err


def test_a_log_that_is_not_a_log_is_one_line(tmp_path, capsys):
    bad = tmp_path / "garbage.log"
    bad.write_text("this is not candump\n")
    assert run("decode", str(bad))[0] == 2
    assert capsys.readouterr().err.startswith("canbench: error: cannot read log")
    assert run("decode", str(bad), "--dbc", str(bad))[0] == 2
    assert "cannot parse DBC" in capsys.readouterr().err


def test_decode_and_stats_read_a_run_log(tmp_path):
    log, png = tmp_path / "demo.log", tmp_path / "load.png"
    run("run", "demo", "--duration", "0.3", "--log", str(log))
    code, text = run("decode", str(log))
    assert code == 0
    lines = text.splitlines()
    assert len(lines) == 60 and "DemoSensor(counter=0, sample=0)" in lines[0]
    assert lines[0].split()[0] == "0.000000"
    code, text = run("stats", str(log), "--pair", "0x020:0x021", "--plot", str(png))
    assert code == 0
    assert "frames        60" in text
    assert any(row.split()[:3] == ["0x020", "DemoSensor", "30"] for row in text.splitlines())
    assert any(row.startswith("0x020 -> 0x021") for row in text.splitlines())
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_replay_puts_the_same_frames_back_on_a_wire(tmp_path):
    original, again = tmp_path / "a.log", tmp_path / "b.log"
    run("run", "demo", "--duration", "0.3", "--log", str(original))
    code, text = run("replay", str(original), "--log", str(again))
    assert code == 0 and "replayed      60 frames" in text

    def frames(path):
        return [(m.arbitration_id, bytes(m.data)) for m in read_log(path)]

    assert frames(again) == frames(original)
    stamps = [m.timestamp for m in read_log(original)], [m.timestamp for m in read_log(again)]
    gaps = [[b - a for a, b in zip(s, s[1:], strict=False)] for s in stamps]
    # original spacing kept: frames are queued at their logged offsets; a frame's end moves
    # only by its own length (stuff bits) and by waiting for a frame still on the bus
    assert gaps[1] == pytest.approx(gaps[0], abs=40e-6)
    assert sum(gaps[1]) == pytest.approx(sum(gaps[0]), abs=40e-6)
    code, text = run("replay", str(original), "--fast")
    sim_s = float(text.split("sim time")[1].split()[0])
    assert code == 0 and sim_s < 0.02  # 60 frames back to back, ~175 us each


def test_bridge_lets_an_external_bus_hear_the_bench():
    channel = f"canbench-test-{os.getpid()}"
    heard = []
    with can.Bus(interface="virtual", channel=channel) as tool:

        def listen():
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and len(heard) < 4:
                msg = tool.recv(0.1)
                if msg is not None:
                    heard.append(msg)

        listener = threading.Thread(target=listen)
        listener.start()
        code, text = run("run", "demo", "--duration", "0.1", "--bridge", f"virtual:{channel}")
        listener.join()
    assert code == 0 and "real time" in text  # --bridge implies --realtime 1
    assert {m.arbitration_id for m in heard} >= {0x020, 0x021}


def test_a_channel_that_cannot_be_opened_is_one_line(capsys):
    try:
        can.Bus(interface="socketcan", channel="vcan0").shutdown()
    except Exception:
        pass
    else:
        pytest.skip("this machine has a vcan0: the failure cannot be provoked here")
    code, _ = run("run", "demo", "--duration", "0.1", "--bridge", "socketcan:vcan0")
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("canbench: error: cannot open bus socketcan:vcan0:")


# -- as a process --------------------------------------------------------------------------------
def test_the_process_exits_2_without_a_traceback():
    result = subprocess.run(
        [*CLI, "run", "demo", "--set", "rate_hz=-5"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert result.stderr == "canbench: error: parameter 'rate_hz' must be >= 0.1, not -5.0\n"


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_the_run_with_log_and_summary_complete(tmp_path, signum, code):
    log, summary = tmp_path / "long.log", tmp_path / "long.json"
    process = subprocess.Popen(
        [*CLI, "run", "demo", "--duration", "100000", "--log", str(log),
         "--summary", str(summary), "--progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert process.stderr.read(1) == b"\r"  # the first progress line: the run is under way
    process.send_signal(signum)
    out, err = (stream.decode() for stream in process.communicate(timeout=60))
    assert process.returncode == code
    assert "Traceback" not in err
    data = json.loads(summary.read_text())
    assert data["interrupted"] and data["signal"] == signal.Signals(signum).name
    frames = list(read_log(log))  # every line parses: nothing half-written
    assert len(frames) == data["bus"]["logged_frames"] > 0
    assert f"interrupted       by {signal.Signals(signum).name}" in out

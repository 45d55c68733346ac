"""One run in every log format, read back with python-can: the same frames and error frames in
each; pcapng through python-can's plugin entry points; `canbench convert` between any two."""

import shutil
import subprocess
import sys

import can
import pytest

from canbench.tools.cli import main
from canbench.tools.log_reader import read_log
from canbench.tools.pcapng import PcapngReader
from canbench.tools.runner import RunOptions, run_scenario

FORMATS = [".log", ".asc", ".blf", ".csv", ".trc", ".db", ".pcapng", ".log.gz", ".asc.gz"]
NO_ERROR_FRAMES = (".trc",)  # python-can's TRC writer has none
RUN = {"params": {"rate_hz": 1000.0}, "faults": ("corrupt:can0:p=0.05",), "seed": 5}
STAMP_RESOLUTION_S = 1.5e-6  # candump and ASC keep microseconds


def frame_key(msg):
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("formats")
    paths = {}
    for suffix in FORMATS:
        paths[suffix] = folder / f"run{suffix}"
        summary = run_scenario(RunOptions("demo", 0.3, log_path=paths[suffix], **RUN))
    return paths, summary["bus"]


@pytest.mark.parametrize("suffix", FORMATS)
def test_every_format_reads_back_with_python_can(logs, suffix):
    paths, bus = logs
    reference = list(can.LogReader(paths[".log"]))
    messages = list(can.LogReader(paths[suffix]))
    frames = [m for m in messages if not m.is_error_frame]
    expected = [m for m in reference if not m.is_error_frame]
    assert [frame_key(m) for m in frames] == [frame_key(m) for m in expected]
    assert len(frames) == bus["frames"] > 400
    errors = [m for m in messages if m.is_error_frame]
    assert bus["error_frames"] > 0
    assert len(errors) == (0 if suffix in NO_ERROR_FRAMES else bus["error_frames"])
    offsets = [m.timestamp - frames[0].timestamp for m in frames]
    expected_offsets = [m.timestamp - expected[0].timestamp for m in expected]
    assert max(abs(a - b) for a, b in zip(offsets, expected_offsets, strict=True)) < 2e-6


def test_pcapng_carries_the_runs_metadata_and_nanosecond_stamps(logs):
    paths, bus = logs
    reader = PcapngReader(paths[".pcapng"])
    messages = list(reader)
    assert '"bitrate_bps": 500000' in reader.comment and '"channel": "can0"' in reader.comment
    assert {m.channel for m in messages} == {"can0"}
    stamps = [m.timestamp for m in can.LogReader(paths[".log"])]
    assert [m.timestamp for m in messages] == pytest.approx(stamps, abs=STAMP_RESOLUTION_S)


def test_pcapng_round_trips_fd_remote_and_extended_frames(tmp_path):
    sent = [
        can.Message(timestamp=1.0, arbitration_id=0x1ABCDEF0, data=b"\x01\x02"),
        can.Message(timestamp=2.5, arbitration_id=0x7FF, is_extended_id=False, is_remote_frame=True,
                    dlc=3),
        can.Message(timestamp=3.0, arbitration_id=0x123, is_extended_id=False, is_fd=True,
                    bitrate_switch=True, data=bytes(range(48))),
        can.Message(timestamp=4.0, is_error_frame=True, channel="can1"),
    ]  # fmt: skip
    path = tmp_path / "kinds.pcapng"
    with can.Logger(path) as writer:  # python-can finds canbench's writer by its entry point
        for msg in sent:
            writer.on_message_received(msg)
    back = list(can.LogReader(path))
    for original, read in zip(sent[:3], back[:3], strict=True):
        assert read.equals(
            original, timestamp_delta=1e-9, check_channel=False, check_direction=False
        )
    assert back[3].is_error_frame and back[3].timestamp == 4.0  # SocketCAN's 8-byte error frame
    assert [m.channel for m in back] == [None, None, None, "can1"]


def test_any_python_can_program_opens_pcapng_once_canbench_is_installed(tmp_path):
    path = tmp_path / "other.pcapng"
    program = (
        "import can, sys\n"
        "with can.Logger(sys.argv[1]) as w:\n"
        "    w.on_message_received(can.Message(arbitration_id=0x42, data=b'hi'))\n"
        "print(len(list(can.LogReader(sys.argv[1]))))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", program, str(path)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0 and result.stdout.strip() == "1", result.stderr


def test_tshark_lists_every_frame_with_the_can_dissector(logs):
    if shutil.which("tshark") is None:
        pytest.skip("tshark is not installed (.ci/run installs it where apt-get works)")
    paths, bus = logs
    result = subprocess.run(
        ["tshark", "-r", str(paths[".pcapng"]), "-T", "fields", "-e", "frame.protocols"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    rows = [line.split("\t") for line in result.stdout.splitlines()]
    assert len(rows) == bus["frames"] + bus["error_frames"]
    assert all("can" in row[-1] for row in rows)


# -- canbench convert ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("source", "target"), [(".blf", ".pcapng"), (".pcapng", ".log"), (".db", ".asc")]
)
def test_convert_keeps_every_frame(logs, tmp_path, capsys, source, target):
    paths, bus = logs
    out = tmp_path / f"converted{target}"
    assert main(["convert", str(paths[source]), str(out)]) == 0
    assert capsys.readouterr().out.startswith(
        f"{out}  {bus['frames'] + bus['error_frames']} frames"
    )
    converted, original = list(can.LogReader(out)), list(can.LogReader(paths[source]))
    assert [frame_key(m) for m in converted if not m.is_error_frame] == [
        frame_key(m) for m in original if not m.is_error_frame
    ]

    def error_offsets(messages):  # ASC reads back relative to its start, the others absolute
        return [m.timestamp - messages[0].timestamp for m in messages if m.is_error_frame]

    assert error_offsets(converted) == pytest.approx(
        error_offsets(original), abs=STAMP_RESOLUTION_S
    )


def test_pcapng_to_candump_is_byte_identical(logs, tmp_path):
    paths, _ = logs
    out = tmp_path / "back.log"
    assert main(["convert", str(paths[".pcapng"]), str(out)]) == 0
    assert out.read_bytes() == paths[".log"].read_bytes()


@pytest.mark.parametrize(
    ("name", "words"), [("x.nosuch", "unknown log format"), (None, "same file")]
)
def test_convert_refuses_bad_targets_in_one_line(logs, tmp_path, capsys, name, words):
    paths, _ = logs
    target = tmp_path / name if name else paths[".log"]
    assert main(["convert", str(paths[".log"]), str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]


KEEPS_ERROR_CLASS = (".blf", ".csv", ".db", ".pcapng")  # python-can's .log/.asc keep the instant


@pytest.mark.parametrize("suffix", FORMATS)
def test_canbench_reads_the_same_absolute_instants_and_error_frames_from_every_format(logs, suffix):
    paths, _ = logs
    reference = list(read_log(paths[".blf"]))
    messages = list(read_log(paths[suffix]))
    if suffix in NO_ERROR_FRAMES:
        reference = [m for m in reference if not m.is_error_frame]
    assert [m.timestamp for m in messages] == pytest.approx(
        [m.timestamp for m in reference], abs=STAMP_RESOLUTION_S
    )
    errors = [m for m in messages if m.is_error_frame]
    if suffix in KEEPS_ERROR_CLASS:
        keys = [(e.arbitration_id, bytes(e.data)) for e in reference if e.is_error_frame]
        assert [(m.arbitration_id, bytes(m.data)) for m in errors] == keys


def test_mf4_through_the_extra_holds_the_same_run(tmp_path, logs):
    """`pip install 'canbench[mf4]'` (asammdf): the same frames, error frames and instants."""
    pytest.importorskip("asammdf", reason="the mf4 extra (asammdf) is not installed")
    paths, bus = logs
    path = tmp_path / "run.mf4"
    run_scenario(RunOptions("demo", 0.3, log_path=path, **RUN))
    reference = list(read_log(paths[".blf"]))
    messages = list(read_log(path))
    assert [frame_key(m) for m in messages] == [frame_key(m) for m in reference]
    assert sum(m.is_error_frame for m in messages) == bus["error_frames"]
    assert [m.timestamp for m in messages] == pytest.approx(
        [m.timestamp for m in reference], abs=STAMP_RESOLUTION_S
    )

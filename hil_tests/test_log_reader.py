"""Logs are untrusted input: what does not parse is counted and skipped, a file that ends early
says where, a file with nothing readable is one line, and resources stay bounded."""

import pytest

from canbench.tools.cli import main
from canbench.tools.log_reader import MAX_LINE_BYTES, LogReadError, ReadReport, read_log
from canbench.tools.runner import RunOptions, run_scenario

COMMANDS = [("decode",), ("stats",), ("replay", "--fast"), ("replay",)]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A 2 s demo run (about 2,000 frames, some error frames) in candump, ASC and BLF."""
    folder = tmp_path_factory.mktemp("logs")
    paths = {}
    for suffix in (".log", ".asc", ".blf"):
        paths[suffix] = folder / f"run{suffix}"
        options = RunOptions(
            "demo",
            2.0,
            log_path=paths[suffix],
            params={"rate_hz": 500.0},
            faults=("corrupt:can0:p=0.02",),
        )
        run_scenario(options)
    return paths


def cli(capsys, *argv):
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err.strip().splitlines()


def reads(path):
    report = ReadReport(path)
    return list(read_log(path, report)), report


# -- BLF ----------------------------------------------------------------------------------------
def test_a_3000_byte_prefix_of_a_blf_warns_where_it_stops(logs, tmp_path, capsys):
    data = logs[".blf"].read_bytes()
    prefix = tmp_path / "prefix.blf"
    prefix.write_bytes(data[:3000])
    frames, report = reads(prefix)
    whole, _ = reads(logs[".blf"])
    assert 0 < len(frames) < len(whole)
    assert report.truncated.startswith(f"truncated: 3000 of the {len(data)} bytes")
    for command in COMMANDS:
        code, _, err = cli(capsys, command[0], str(prefix), *command[1:])
        assert code == 0
        warnings = [line for line in err if line.startswith("canbench: warning:")]
        assert warnings == [f"canbench: warning: {prefix}: {report.truncated}"]


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"", "empty file"),
        (b"\x00\x01garbage" * 100, "not a BLF file"),
        (b"LOGG", "not a BLF file"),
        (b"LOGG" + (10).to_bytes(4, "little") + bytes(140), "header size 10"),
    ],
)
def test_an_empty_or_random_blf_is_one_line(tmp_path, capsys, content, words):
    path = tmp_path / "bad.blf"
    path.write_bytes(content)
    for command in COMMANDS:
        code, _, err = cli(capsys, command[0], str(path), *command[1:])
        assert code == 2 and len(err) == 1 and words in err[0], err


def test_a_blf_whose_writer_never_finished_says_so(logs, tmp_path):
    data = bytearray(logs[".blf"].read_bytes())
    data[16:24] = bytes(8)  # the header's file size, zero until the writer's stop()
    path = tmp_path / "unfinished.blf"
    path.write_bytes(bytes(data))
    frames, report = reads(path)
    assert frames and "never finished" in report.truncated


# -- text logs -------------------------------------------------------------------------------------
def test_a_1000_byte_classic_frame_in_a_candump_log_is_skipped_and_counted(logs, tmp_path, capsys):
    lines = logs[".log"].read_bytes().splitlines(keepends=True)
    lines.insert(5, b"(1767225600.000500) can0 123#" + b"AB" * 1000 + b" R\n")
    path = tmp_path / "huge.log"
    path.write_bytes(b"".join(lines))
    frames, report = reads(path)
    clean, _ = reads(logs[".log"])
    assert [(m.timestamp, bytes(m.data)) for m in frames] == [
        (m.timestamp, bytes(m.data)) for m in clean
    ]
    assert report.malformed == 1 and "got 1000" in report.problems[0]
    code, out, err = cli(capsys, "replay", str(path))
    assert code == 0 and "malformed     1 records skipped" in out
    assert [line for line in err if "warning" in line] == [
        f"canbench: warning: {path}: skipped 1 malformed (first: {report.problems[0]})"
    ]


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_a_malformed_line_is_skipped_and_the_rest_keeps_its_header(logs, tmp_path, suffix):
    lines = logs[suffix].read_bytes().splitlines(keepends=True)
    bad = [b"\xff\xfe\x00 not a frame #\n", b"1.0 1 zz Rx d 8 00\n", b"(x) can0 1#00\n"]
    broken = lines[:12] + bad + lines[12:]
    path = tmp_path / f"broken{suffix}"
    path.write_bytes(b"".join(broken))
    frames, report = reads(path)
    clean, _ = reads(logs[suffix])
    # the ASC reader ignores lines that are not events; candump rejects all three
    assert [(m.timestamp, m.arbitration_id) for m in frames] == [
        (m.timestamp, m.arbitration_id) for m in clean
    ]
    if suffix == ".log":
        assert report.malformed == 3


def test_an_overlong_line_is_skipped_without_reading_it_whole(logs, tmp_path):
    lines = logs[".log"].read_bytes().splitlines(keepends=True)
    path = tmp_path / "long.log"
    path.write_bytes(b"".join([*lines[:3], b"7" * (4 * 1024 * 1024) + b"\n", *lines[3:]]))
    frames, report = reads(path)
    assert len(frames) == len(lines)
    assert report.problems == [f"line 4: longer than {MAX_LINE_BYTES} bytes"]


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_a_text_log_cut_mid_line_says_where_it_ends(logs, tmp_path, suffix):
    data = logs[suffix].read_bytes()
    path = tmp_path / f"cut{suffix}"
    path.write_bytes(data[: len(data) // 2])
    frames, report = reads(path)
    line = data[: len(data) // 2].count(b"\n") + 1
    assert frames and f"ends inside line {line}" in report.truncated


def test_an_asc_without_its_end_is_reported(logs, tmp_path):
    lines = logs[".asc"].read_bytes().splitlines(keepends=True)
    path = tmp_path / "noend.asc"
    path.write_bytes(b"".join(lines[:-1]))
    frames, report = reads(path)
    assert frames and "no 'end triggerblock' line" in report.truncated


def test_a_text_file_with_nothing_readable_is_one_line(tmp_path, capsys):
    path = tmp_path / "noise.log"
    path.write_bytes(b"\x00\xff random bytes\n" * 50)
    with pytest.raises(LogReadError, match="nothing readable"):
        list(read_log(path))
    for command in COMMANDS:
        code, _, err = cli(capsys, command[0], str(path), *command[1:])
        assert code == 2 and len(err) == 1 and "nothing readable" in err[0]


# -- bounded resources ------------------------------------------------------------------------
def test_a_tiny_stats_window_is_refused_not_allocated(logs, capsys):
    code, _, err = cli(capsys, "stats", str(logs[".log"]), "--window", "1e-9")
    assert code == 2 and len(err) == 1
    assert "more than 100000" in err[0] and "use --window 2" in err[0]

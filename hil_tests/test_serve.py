"""`canbench serve` and its clients, across real processes: the lockstep exchange against two
in-process nodes, tokens, clients that die or stall; the protocol and the grants as units.

Every process a test starts is killed in a `finally`, whatever the test's outcome.
"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.busdrivers.serve_protocol import (
    MAX_MESSAGE_BYTES,
    WAKE_FRAME,
    AddressError,
    MessageReader,
    ProtocolError,
    check_hello,
    hello,
    parse_address,
    split_channel,
)
from canbench.plant.kernel import MAX_TIME_NS
from canbench.plant.world import World
from canbench.tools.benchmarks.serve import processes
from canbench.tools.cli import main
from canbench.tools.recorder import DEFAULT_EPOCH_S
from canbench.tools.replay import read_log
from canbench.tools.serve.time_grants import UNBOUNDED, TimeGrants
from hil_tests import serve_clients

HERE = Path(__file__).parent
CLIENTS = [sys.executable, str(HERE / "serve_clients.py")]
SERVE = [sys.executable, "-m", "canbench.tools.cli", "serve"]
START_TIMEOUT_S = 30.0
PROCESS_TIMEOUT_S = 120.0


def serve(started: list[subprocess.Popen], tmp_path: Path, *argv: str) -> tuple[str, Path]:
    """Start `canbench serve ... --listen unix:tmp_path/bench.sock`; the address and its log.
    The server finds the test benches (serve_benches.py) through PYTHONPATH."""
    sock = tmp_path / "bench.sock"
    err = tmp_path / "serve.err"
    path = os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")]))
    with open(err, "w") as stream:
        started.append(
            subprocess.Popen([*SERVE, *argv, "--listen", f"unix:{sock}"], stderr=stream,
                             stdout=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": path})
        )  # fmt: skip
    deadline = time.monotonic() + START_TIMEOUT_S
    while "listening on" not in err.read_text():
        assert started[-1].poll() is None, err.read_text()
        assert time.monotonic() < deadline, "the server did not start"
        time.sleep(0.05)
    return f"unix:{sock}", err


def client(started: list[subprocess.Popen], *argv: str, **kwargs) -> subprocess.Popen:
    process = subprocess.Popen([*CLIENTS, *argv], **kwargs)
    started.append(process)
    return process


def finish(process: subprocess.Popen) -> int:
    return process.wait(timeout=PROCESS_TIMEOUT_S)


# -- two processes in lockstep ------------------------------------------------------------------
def test_two_lockstep_clients_in_two_processes_exchange_frames_as_two_in_process_nodes(tmp_path):
    """5,000 rounds of ping and answer: 10,000 frames, each stamped at its end of frame in
    virtual time, the same order and the same instants as two buses in one process."""
    rounds = 5000
    world = World()
    with CanbenchBus("can0", world=world) as a, CanbenchBus("can0", world=world) as b:
        want_pings, want_pongs = serve_clients.exchange(a, b, rounds)
    with processes() as started:
        address, _ = serve(started, tmp_path, "--wait", "2")
        channel = f"can0@{address}"
        pong = client(started, "pong", channel, str(rounds), str(tmp_path / "pong.json"))
        ping = client(started, "ping", channel, str(rounds), str(tmp_path / "ping.json"))
        assert finish(ping) == 0 and finish(pong) == 0
    got_pings = json.loads((tmp_path / "ping.json").read_text())
    got_pongs = json.loads((tmp_path / "pong.json").read_text())
    assert len(got_pings) + len(got_pongs) == 10_000
    assert got_pongs == want_pongs
    assert got_pings == want_pings


def test_a_wrong_token_is_refused_with_one_clear_line(tmp_path):
    with processes() as started:
        address, log = serve(started, tmp_path, "--token", "right horse battery")
        wrong = client(started, "join", f"can0@{address}", stdout=subprocess.PIPE, text=True,
                       env={**os.environ, "CANBENCH_TOKEN": "wrong"})  # fmt: skip
        out, _ = wrong.communicate(timeout=PROCESS_TIMEOUT_S)
        assert wrong.returncode == 2
        assert out == (f"canbench serve at {address} refused this client: wrong or missing token\n")
        right = client(started, "join", f"can0@{address}", stdout=subprocess.PIPE, text=True,
                       env={**os.environ, "CANBENCH_TOKEN": "right horse battery"})  # fmt: skip
        assert right.communicate(timeout=PROCESS_TIMEOUT_S)[0] == "joined\n"
    assert "refused a client: wrong or missing token" in log.read_text()


@pytest.mark.parametrize("how", ["SIGKILL", "stall"])
def test_a_client_killed_or_stalled_does_not_stall_the_server(tmp_path, how):
    """A lockstep client holds time from the start; once it is killed (or stopped with SIGSTOP
    past the stall timeout) it is dropped with a log line and the other two exchange."""
    rounds = 200
    with processes() as started:
        address, log = serve(started, tmp_path, "--wait", "3", "--stall-timeout", "1")
        channel = f"can0@{address}"
        holder = client(started, "hold", channel, stdout=subprocess.PIPE, text=True)
        assert holder.stdout.readline() == "joined\n"
        pong = client(started, "pong", channel, str(rounds), str(tmp_path / "pong.json"))
        ping = client(started, "ping", channel, str(rounds), str(tmp_path / "ping.json"))
        if how == "SIGKILL":
            holder.send_signal(signal.SIGKILL)
        else:  # the client sleeps in time.sleep already; stopped, it does not even read
            holder.send_signal(signal.SIGSTOP)
        assert finish(ping) == 0 and finish(pong) == 0
    pings = json.loads((tmp_path / "ping.json").read_text())
    assert len(pings) == rounds and None not in pings
    reason = "the connection was closed" if how == "SIGKILL" else "held time 1 s without a grant"
    assert f"dropped client 1 (can0-client1 on can0, lockstep) at 0.000000 s: {reason}" in (
        log.read_text()
    )


def test_in_real_time_two_clients_exchange_with_virtual_stamps(tmp_path):
    """`--realtime`: the server paces, the same two scripts send and receive without any
    grant; every frame arrives, stamped in virtual time, in order."""
    rounds = 50
    with processes() as started:
        address, log = serve(started, tmp_path, "--realtime", "--wait", "2", "--duration", "20")
        channel = f"can0@{address}"
        pong = client(started, "pong", channel, str(rounds), str(tmp_path / "pong.json"))
        ping = client(started, "ping", channel, str(rounds), str(tmp_path / "ping.json"))
        assert finish(ping) == 0 and finish(pong) == 0
    pings = json.loads((tmp_path / "ping.json").read_text())
    pongs = json.loads((tmp_path / "pong.json").read_text())
    assert None not in pings and None not in pongs
    assert [p[1] for p in pings] == [0x200 + (0x100 + i % 7) % 16 for i in range(rounds)]
    stamps = sorted([p[0] for p in pings] + [p[0] for p in pongs])
    assert stamps == [t for pair in zip([p[0] for p in pongs], [p[0] for p in pings],
                                        strict=True) for t in pair]  # fmt: skip
    assert "listening on" in log.read_text() and "(realtime at 1x" in log.read_text()


def test_advance_grants_virtual_time_outright_and_keeps_what_arrives(tmp_path):
    """On the served demo bench (a 100 Hz sensor and its echo), `advance(0.1)` lets 0.1 s of
    virtual time pass: the frames of that stretch wait in the bus, stamped within it."""
    with processes() as started:
        address, _ = serve(started, tmp_path, "demo", "--duration", "5")
        with can.Bus(interface="canbench", channel=f"can0@{address}") as bus:
            bus.advance(0.1)
            frames = list(iter(lambda: bus.recv(0), None))
            assert bus.state is can.BusState.ACTIVE
            assert len(frames) >= 19  # ten sensor frames and their echoes, at least
            assert all(0 < m.timestamp <= 0.1 for m in frames)
            assert {m.arbitration_id for m in frames} == {0x020, 0x021}
            later = bus.recv(1.0)
            assert later is not None and later.timestamp > 0.1


def test_a_real_time_client_maps_virtual_stamps_to_unix_time(tmp_path):
    with processes() as started:
        address, _ = serve(started, tmp_path, "demo", "--realtime", "--duration", "20")
        with can.Bus(interface="canbench", channel=f"can0@{address}") as bus:
            for _ in range(20):  # the mapping is published once the pacer has anchored it
                msg = bus.recv(2.0)
                if bus.time_map is not None:
                    break
            assert msg is not None and msg.arbitration_id in (0x020, 0x021)
            assert msg.timestamp < 2.0  # virtual: seconds since the bench started
            unix = bus.unix_time(msg.timestamp)
            assert unix is not None and abs(unix - time.time()) < 5.0
            assert bus.time_map[2] == 1.0


# -- python-can's tools, unchanged ------------------------------------------------------------
def frames_of(path: Path, epoch_s: float) -> list[tuple]:
    """A log's frames with their timestamps in virtual microseconds from `epoch_s`."""
    return [
        (round((m.timestamp - epoch_s) * 1e6), m.arbitration_id, m.is_extended_id,
         m.is_remote_frame, m.dlc, bytes(m.data), m.channel)
        for m in read_log(path)
    ]  # fmt: skip


@pytest.mark.parametrize("role", ["observer", "lockstep"])
def test_a_can_logger_process_records_a_served_gripper_run_as_the_in_process_log(tmp_path, role):
    """`python -m can.logger` on the served wire writes, frame for frame and stamp for stamp,
    the log `canbench run` writes of the same seed (which dates virtual zero at its epoch)."""
    bench = ["gripper", "--seed", "3", "--duration", "0.4", "--set", "object=cube"]
    assert main(["run", *bench, "--log", str(tmp_path / "in.log")], out=io.StringIO()) == 0
    served = tmp_path / "served.log"
    with processes() as started:
        address, _ = serve(started, tmp_path, *bench)
        extra = ["--bus-kwargs", "observer=True"] if role == "observer" else []
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "canbench", "-c", f"can0@{address}",
             "-f", str(served), *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )  # fmt: skip
        started.append(logger)
        assert finish(started[0]) == 0  # the bench ran to its end
        logger.send_signal(signal.SIGINT)  # the logger waits on a wire that is gone
        assert finish(logger) == 0, logger.stderr.read()
    want = frames_of(tmp_path / "in.log", DEFAULT_EPOCH_S)
    assert len(want) > 500
    assert frames_of(served, 0.0) == want


def play_onto_a_served_wire(
    tmp_path: Path, frames: list[can.Message], bus_kwargs: tuple[str, ...] = ()
) -> tuple[list[can.Message], str]:
    """Write `frames` to a log, play it with `python -m can.player` onto a served bare wire
    while a `can.logger` observer records the wire: what the logger got, and the server's log."""
    source = tmp_path / "source.log"
    with can.Logger(str(source)) as log:
        for msg in frames:
            log(msg)
    played = tmp_path / "played.log"
    # bus keywords go before the file: after it the player takes every word as its own
    options = ["--bus-kwargs", *bus_kwargs] if bus_kwargs else []
    with processes() as started:
        address, log_lines = serve(started, tmp_path, "--wait", "2", "--duration", "30")
        channel = f"can0@{address}"
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "canbench", "-c", channel, "-f",
             str(played), "--bus-kwargs", "observer=True"], stdout=subprocess.DEVNULL,
        )  # fmt: skip
        started.append(logger)
        player = subprocess.Popen(
            [sys.executable, "-m", "can.player", "-i", "canbench", *options, "-c", channel,
             str(source)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        started.append(player)
        assert finish(player) == 0, player.stderr.read()
        assert finish(started[0]) == 0
        logger.send_signal(signal.SIGINT)
        assert finish(logger) == 0
    return list(read_log(played)), log_lines.read_text()


def test_can_player_replays_3600_frames_onto_a_served_wire_and_none_is_lost(tmp_path):
    """The player only sends: its frames go out at the held instant until its TX queue is
    full, and each send that then blocks grants time until the queue has room. On its way out
    its node sends what it still had queued; a logger (an observer, acknowledging) gets all."""
    sent = [
        can.Message(timestamp=DEFAULT_EPOCH_S + i * 0.0005, arbitration_id=0x100 + i % 50,
                    data=i.to_bytes(2, "little")[: i % 3], is_extended_id=False)
        for i in range(3600)
    ]  # fmt: skip
    got, server_log = play_onto_a_served_wire(tmp_path, sent)
    # every frame once; queued together, a node's three mailboxes send the lowest id first
    key = [(m.arbitration_id, bytes(m.data)) for m in sent]
    assert sorted((m.arbitration_id, bytes(m.data)) for m in got) == sorted(key)
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert re.search(r"client \d \(can0-client\d on can0, lockstep\) left", server_log)


def test_a_paced_can_player_sends_at_its_logs_instants_in_virtual_time(tmp_path):
    """`--bus-kwargs pace=1`: virtual time follows the player's wall clock, so its frames,
    10 ms apart in the log, keep that schedule on the served wire: frame k never sooner than
    k x 10 ms after the first (the player sleeps until each frame's time), later only by the
    player's own lateness."""
    gap_s, count = 0.01, 40
    sent = [
        can.Message(timestamp=DEFAULT_EPOCH_S + i * gap_s, arbitration_id=0x123,
                    data=bytes([i]), is_extended_id=False)
        for i in range(count)
    ]  # fmt: skip
    got, _ = play_onto_a_served_wire(tmp_path, sent, ("pace=1",))
    stamps = [m.timestamp for m in got]
    assert len(stamps) == count
    since_first = [t - stamps[0] for t in stamps]
    assert all(s >= k * gap_s - 2e-4 for k, s in enumerate(since_first))  # on its schedule
    assert since_first[-1] < (count - 1) * gap_s + 1.0  # late by its own sleeps only


def test_pace_is_for_lockstep_clients_and_must_be_a_speed_factor():
    from canbench.busdrivers.served_bus import _pace

    assert _pace(None, False) is None and _pace("2", False) == 2.0
    for bad in ("fast", 0, -1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="pace must be"):
            _pace(bad, False)
    with pytest.raises(ValueError, match="an observer grants no time"):
        _pace(1, True)


def test_a_canopen_master_in_another_process_enables_a_served_drive_in_virtual_milliseconds(
    tmp_path,
):
    """The `canopen` library, its Notifier thread included, drives a served DD drive to
    OPERATION ENABLED (SYNC and RPDO1 as cyclic tasks on the server's clock); its expedited SDO
    reads are answered within 5 virtual ms and follow each other within milliseconds: the
    Notifier's recv grants time in paced slices beside the thread that asks."""
    out = tmp_path / "master.json"
    with processes() as started:
        address, _ = serve(started, tmp_path, "serve_benches:DriveScenario")
        master = client(started, "canopen", f"can0@{address}", str(out))
        assert finish(master) == 0
    result = json.loads(out.read_text())
    assert result["state"] == "OPERATION ENABLED"
    assert result["device_types"] == [0x00020192] * serve_clients.SDO_READS
    requests = [t for t, can_id in result["frames"] if can_id == 0x600 + serve_clients.DRIVE_ID]
    answers = [t for t, can_id in result["frames"] if can_id == 0x580 + serve_clients.DRIVE_ID]
    assert len(requests) == len(answers) == serve_clients.SDO_READS
    assert max(a - r for r, a in zip(requests, answers, strict=True)) <= 0.005
    gaps = sorted(r - a for a, r in zip(answers[:-1], requests[1:], strict=True))
    assert gaps[len(gaps) // 2] <= 0.02


def test_an_observer_that_does_not_read_is_dropped_and_the_bench_goes_on(tmp_path):
    """An observer never holds time, but one that leaves its frames unread past the stall
    timeout is dropped (the server's writes to it time out); the logger beside it gets the
    whole run, which ends at its duration."""
    bench = ["demo", "--duration", "5", "--set", "rate_hz=5000"]
    served = tmp_path / "served.log"
    with processes() as started:
        address, log = serve(started, tmp_path, *bench, "--wait", "2", "--stall-timeout", "1")
        channel = f"can0@{address}"
        starer = client(started, "stare", channel, stdout=subprocess.PIPE, text=True)
        assert starer.stdout.readline() == "joined\n"
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "canbench", "-c", channel, "-f",
             str(served), "--bus-kwargs", "observer=True"], stdout=subprocess.DEVNULL,
        )  # fmt: skip
        started.append(logger)
        assert finish(started[0]) == 0  # the bench ran to its end
        logger.send_signal(signal.SIGINT)
        assert finish(logger) == 0
    text = log.read_text()
    assert "dropped client 1 (can0-client1 on can0, observer)" in text
    assert "does not read what it is sent" in text
    stamps = [m.timestamp for m in read_log(served)]
    assert len(stamps) > 20_000 and stamps[-1] > 4.9  # the 500 kbit/s wire kept full


# -- command line -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--listen", "tcp:0.0.0.0:0"],
            "tcp:0.0.0.0:0 is reachable from other hosts: give a token",
        ),
        (["--listen", "unix:relative.sock"], "a unix address needs an absolute path"),
        (["--listen", "udp:1.2.3.4:5"], "expected unix:/ABSOLUTE/PATH or tcp:HOST:PORT"),
        (["demo", "--wire", "can1"], "--wire is for bare wires"),
    ],
)
def test_bad_serve_options_are_one_line_and_exit_2(capsys, argv, message):
    assert main(["serve", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_a_channel_with_no_server_behind_it_is_one_line(tmp_path):
    with pytest.raises(can.CanInitializationError, match=r"^canbench serve at unix:.*nosuch"):
        can.Bus(interface="canbench", channel=f"can0@unix:{tmp_path}/nosuch.sock")
    with pytest.raises(can.CanInitializationError, match="expected unix:/ABSOLUTE/PATH"):
        can.Bus(interface="canbench", channel="can0@here")


# -- protocol and grants ------------------------------------------------------------------------
def test_addresses_and_channels_parse_as_documented():
    assert str(parse_address("unix:/tmp/b.sock")) == "unix:/tmp/b.sock"
    assert parse_address("tcp:127.0.0.1:5555").port == 5555
    assert parse_address("tcp:[::1]:5555").host == "::1"
    assert parse_address("tcp:127.0.0.1:5555").local and not parse_address("tcp:10.0.0.1:1").local
    assert split_channel("can0") is None
    assert split_channel("can0@unix:/x")[0] == "can0"
    for bad in ("tcp:host", "tcp::5", "tcp:h:99999", "unix:", "@unix:/x"):
        with pytest.raises(AddressError):
            split_channel(bad) if bad.startswith("@") else parse_address(bad)


def test_a_hello_is_checked_version_first_then_token():
    assert check_hello(hello("can0", "lockstep", "t", {}), "t")["wire"] == "can0"
    with pytest.raises(ProtocolError, match="protocol version 9"):
        check_hello({**hello("can0", "lockstep", "t", {}), "version": 9}, "t")
    with pytest.raises(ProtocolError, match="wrong or missing token"):
        check_hello(hello("can0", "lockstep", None, {}), "t")
    with pytest.raises(ProtocolError, match="role"):
        check_hello(hello("can0", "boss", None, {}), None)


def test_an_oversized_message_ends_the_connection_before_it_is_read():
    import socket
    import struct

    left, right = socket.socketpair()
    with left, right:
        left.sendall(struct.pack(">I", MAX_MESSAGE_BYTES + 1))
        with pytest.raises(ProtocolError, match="at most"):
            MessageReader(right).read()


def test_time_runs_to_the_least_grant_and_a_woken_grant_holds_it():
    grants = TimeGrants()
    assert grants.horizon_ns() == MAX_TIME_NS  # nobody in lockstep: no limit
    grants.join(1)
    grants.join(2)
    assert grants.horizon_ns() is None  # both hold time until they grant
    grants.grant(1, 0, 5_000, WAKE_FRAME)
    assert grants.horizon_ns() is None
    grants.grant(2, 0, UNBOUNDED, WAKE_FRAME)
    assert grants.horizon_ns() == 5_000
    assert grants.wake(2, WAKE_FRAME) and grants.horizon_ns() is None
    assert grants.end_due(3_000) == [2]  # 2 was woken; 1's grant runs to 5 us
    assert grants.holders() == [2]
    grants.leave(2)
    assert grants.horizon_ns() == 5_000 and grants.end_due(5_000) == [1]

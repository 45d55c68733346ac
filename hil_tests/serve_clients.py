"""Clients of `canbench serve` for the tests, run in their own processes:

    python serve_clients.py ping CHANNEL ROUNDS OUT.json   # sends, then waits for the answer
    python serve_clients.py pong CHANNEL ROUNDS OUT.json   # waits, then answers
    python serve_clients.py hold CHANNEL                   # joins, then holds time forever
    python serve_clients.py stare CHANNEL                  # joins as an observer, never reads
    python serve_clients.py join CHANNEL                   # joins; prints the refusal if any
    python serve_clients.py canopen CHANNEL OUT.json       # a CiA 402 master of drive 2

`ping` and `pong` write every frame they received as [timestamp, id, data hex]; `exchange` runs
the same two roles on two in-process buses, for the reference.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable

import can

PING_ID = 0x100
PONG_ID = 0x200
TIMEOUT_S = 1.0

Record = list[object]


def _record(msg: can.Message) -> Record:
    return [msg.timestamp, msg.arbitration_id, msg.data.hex()]


def ping_message(i: int) -> can.Message:
    """Varying ids and lengths, so frames differ in their bit counts (stuffing included)."""
    return can.Message(
        arbitration_id=PING_ID + i % 7, data=bytes((i * 37 + k) % 256 for k in range(i % 9)),
        is_extended_id=False,
    )  # fmt: skip


def pong_message(msg: can.Message) -> can.Message:
    return can.Message(
        arbitration_id=PONG_ID + msg.arbitration_id % 16, data=bytes(msg.data[::-1]),
        is_extended_id=False,
    )  # fmt: skip


def ping_round(bus: can.BusABC, i: int) -> Record | None:
    bus.send(ping_message(i))
    answer = bus.recv(TIMEOUT_S)
    return None if answer is None else _record(answer)


def pong_round(bus: can.BusABC) -> Record | None:
    msg = bus.recv(TIMEOUT_S)
    if msg is None:
        return None
    bus.send(pong_message(msg))
    return _record(msg)


def exchange(a: can.BusABC, b: can.BusABC, rounds: int) -> tuple[list[Record], list[Record]]:
    """The two roles on two in-process buses of one world, one after the other each round."""
    pings: list[Record] = []
    pongs: list[Record] = []
    for i in range(rounds):
        a.send(ping_message(i))
        got = pong_round(b)
        assert got is not None
        pongs.append(got)
        answer = a.recv(TIMEOUT_S)
        assert answer is not None
        pings.append(_record(answer))
    return pings, pongs


def _run(role: Callable[[can.BusABC, int], Record | None], channel: str, rounds: int) -> list:
    with can.Bus(interface="canbench", channel=channel) as bus:
        return [role(bus, i) for i in range(rounds)]  # what it queued last goes out after it


DRIVE_ID = 2
SDO_READS = 20
SYNC_PERIOD_S = 0.005


def canopen_master(channel: str) -> dict[str, object]:
    """The `canopen` library, unmodified, brings the drive to OPERATION ENABLED and reads its
    device type by expedited SDO; every frame on the wire is kept (its own by loopback)."""
    import canopen

    from canbench.firmware.drive.app import eds_path

    seen: list[tuple[float, int]] = []
    network = canopen.Network()
    network.connect(interface="canbench", channel=channel, receive_own_messages=True)
    network.listeners.append(_Recorder(seen))
    network.notifier.add_listener(network.listeners[-1])
    try:
        node = canopen.BaseNode402(DRIVE_ID, str(eds_path()))
        network.add_node(node)
        node.nmt.wait_for_heartbeat(2.0)
        node.setup_402_state_machine()
        node.nmt.state = "OPERATIONAL"
        network.sync.start(SYNC_PERIOD_S)  # both on the server's virtual clock
        node.rpdo[1].start(SYNC_PERIOD_S)
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        node.state = "OPERATION ENABLED"
        state = node.state
        start = len(seen)
        device_types = [node.sdo[0x1000].raw for _ in range(SDO_READS)]
    finally:
        network.sync.stop()
        for rpdo in node.rpdo.values():
            rpdo.stop()
        network.disconnect()
    return {"state": state, "device_types": device_types, "frames": seen[start:]}


class _Recorder(can.Listener):
    def __init__(self, seen: list[tuple[float, int]]) -> None:
        self.seen = seen

    def on_message_received(self, msg: can.Message) -> None:
        self.seen.append((msg.timestamp, msg.arbitration_id))


def main(argv: list[str]) -> int:
    command, channel = argv[0], argv[1]
    if command == "canopen":
        with open(argv[2], "w") as file:
            json.dump(canopen_master(channel), file)
        return 0
    if command in ("ping", "pong"):
        rounds, out = int(argv[2]), argv[3]
        role = ping_round if command == "ping" else (lambda bus, _i: pong_round(bus))
        records = _run(role, channel, rounds)
        with open(out, "w") as file:
            json.dump(records, file)
        return 0
    try:
        bus = can.Bus(interface="canbench", channel=channel, observer=command == "stare")
    except can.CanInitializationError as exc:
        print(exc)
        return 2
    print("joined", flush=True)
    if command in ("hold", "stare"):
        time.sleep(3600)
    bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

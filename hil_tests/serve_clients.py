"""Clients of `canbench serve` for the tests, run in their own processes:

    python serve_clients.py ping CHANNEL ROUNDS OUT.json   # sends, then waits for the answer
    python serve_clients.py pong CHANNEL ROUNDS OUT.json   # waits, then answers
    python serve_clients.py hold CHANNEL                   # joins, then holds time forever
    python serve_clients.py join CHANNEL                   # joins; prints the refusal if any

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


def main(argv: list[str]) -> int:
    command, channel = argv[0], argv[1]
    if command in ("ping", "pong"):
        rounds, out = int(argv[2]), argv[3]
        role = ping_round if command == "ping" else (lambda bus, _i: pong_round(bus))
        records = _run(role, channel, rounds)
        with open(out, "w") as file:
            json.dump(records, file)
        return 0
    try:
        bus = can.Bus(interface="canbench", channel=channel)
    except can.CanInitializationError as exc:
        print(exc)
        return 2
    print("joined", flush=True)
    if command == "hold":
        time.sleep(3600)
    bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""`canbench serve`, registered by tools/cli.py: a bench (or bare wires) that other processes join.

    canbench serve [SCENARIO] [--set KEY=VALUE]... [--seed N] [--duration S]
                   [--listen ADDRESS] [--token TOKEN] [--realtime [RATE]] [--wait N]
                   [--stall-timeout S]
                   [--wire NAME[:BITRATE]]... [--log FILE] [--summary FILE.json]

ADDRESS is `unix:/ABSOLUTE/PATH` or `tcp:HOST:PORT`, as clients name it in their channel
(`can0@unix:/tmp/bench.sock`). Virtual time starts once `--wait` clients have joined (1), and runs
in lockstep: as far as every lockstep client has granted; with `--realtime` the server paces it
to the wall clock and clients simply send and receive (timestamps stay virtual; every client is
told which Unix time a virtual instant stands for). A TCP address other than loopback
needs a token (`--token` or the CANBENCH_TOKEN environment variable), which every client must
present; over plain TCP anyone on the path can read it (use a Unix socket or an SSH tunnel).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from canbench.busdrivers.serve_protocol import (
    DEFAULT_ADDRESS,
    TOKEN_ENV,
    Address,
    AddressError,
    parse_address,
)
from canbench.plant.kernel import MAX_TIME_NS, NS_PER_S
from canbench.plant.world import DEFAULT_BITRATE_BPS, World
from canbench.tools.arg_types import positive_float, whole_number
from canbench.tools.serve.server import DEFAULT_STALL_TIMEOUT_S, ServeError, Server

SERVE_ERRORS = (AddressError, ServeError)


def _address(text: str) -> Address:
    try:
        return parse_address(text)
    except AddressError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _wire(text: str) -> tuple[str, int]:
    name, _, bitrate = text.partition(":")
    if not name or (bitrate and not (bitrate.isdigit() and 0 < int(bitrate) <= 1_000_000)):
        raise argparse.ArgumentTypeError(f"expected NAME[:BITRATE], bitrate 1..1000000: {text!r}")
    return name, int(bitrate) if bitrate else DEFAULT_BITRATE_BPS


def add_serve_command(commands: Any, key_value: Any, handler: Callable[..., int]) -> None:
    """The `serve` sub-command; `key_value` is the `--set` type, `handler` the CLI's entry."""
    serve = commands.add_parser(
        "serve",
        help="serve a bench's wires to python-can clients in other processes",
        description=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    serve.add_argument("scenario", nargs="?", metavar="SCENARIO", help="a bench (none: bare wires)")
    serve.add_argument("--duration", type=positive_float, metavar="S", help="virtual seconds")
    serve.add_argument("--seed", type=int, help="seed of every random source (0)")
    serve.add_argument(
        "--set", dest="params", type=key_value, action="append", default=[],
        metavar="KEY=VALUE", help="scenario parameter (repeatable)",
    )  # fmt: skip
    serve.add_argument(
        "--listen",
        type=_address,
        default=parse_address(DEFAULT_ADDRESS),
        metavar="ADDRESS",
        help=f"unix:/PATH or tcp:HOST:PORT ({DEFAULT_ADDRESS})",
    )
    serve.add_argument("--token", help=f"every client must present it (or ${TOKEN_ENV})")
    serve.add_argument(
        "--realtime", type=positive_float, nargs="?", const=1.0, metavar="RATE",
        help="pace virtual time to the wall clock (RATE times real time, default 1): clients "
        "send and receive without granting time",
    )  # fmt: skip
    serve.add_argument("--wait", type=whole_number(), default=1, metavar="N",
                       help="clients to wait for before time starts (1)")  # fmt: skip
    serve.add_argument(
        "--stall-timeout", type=positive_float, default=DEFAULT_STALL_TIMEOUT_S, metavar="S",
        help="drop a client that holds time or leaves frames unread this long, wall seconds "
        f"({DEFAULT_STALL_TIMEOUT_S:g})",
    )  # fmt: skip
    serve.add_argument(
        "--wire", dest="wires", type=_wire, action="append", default=[],
        metavar="NAME[:BITRATE]", help="bare wires to serve, without a scenario (can0:500000)",
    )  # fmt: skip
    serve.add_argument("--log", type=Path, metavar="FILE", help="record the primary wire")
    serve.add_argument("--summary", type=Path, metavar="FILE.json", help="the summary JSON")
    serve.set_defaults(handler=handler)


def make_server(world: World, args: argparse.Namespace, log: TextIO | None = None) -> Server:
    token = args.token or os.environ.get(TOKEN_ENV) or None
    return Server(
        world,
        args.listen,
        token=token,
        wait_for=args.wait,
        stall_timeout_s=args.stall_timeout,
        realtime_rate=args.realtime,
        log=log,
    )


def serving_driver(args: argparse.Namespace) -> Callable[..., None]:
    """The runner's `driver`: serve the world's wires and run time as the clients grant."""

    def drive(
        world: World, end_ns: int, after_slice: Callable[[], bool], stopped: Callable[[], bool]
    ) -> None:
        server = make_server(world, args)
        server.start()
        try:
            server.run(end_ns, after_slice, stopped=stopped)
        finally:
            server.close()

    return drive


def serve_bare_wires(args: argparse.Namespace, out: TextIO) -> int:
    """`canbench serve` without a scenario: empty wires, until the duration or a signal."""
    from canbench.tools.runner import stop_on_signals

    if args.params:
        raise ServeError("--set needs a scenario")
    world = World(seed=0 if args.seed is None else args.seed)
    for name, bitrate in args.wires or [("can0", DEFAULT_BITRATE_BPS)]:
        world.wire(name, bitrate)
    end_ns = MAX_TIME_NS if args.duration is None else round(args.duration * NS_PER_S)
    with stop_on_signals(world, then_ignore=True) as received:
        server = make_server(world, args)
        server.start()
        try:
            server.run(end_ns, stopped=lambda: bool(received))
        finally:
            server.close("the server stopped" if received else "the served wires ended")
    out.write(f"served {', '.join(sorted(world.wires))} to {world.kernel.now_s:.6f} s\n")
    return 130 if received.get("signal") == "SIGINT" else 143 if received else 0

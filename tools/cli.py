"""The `canbench` command line: run benches, list them, decode and summarise logs, replay them.

    canbench run SCENARIO [--duration S] [--seed N] [--set KEY=VALUE]... [--log FILE]
                 [--summary FILE.json] [--plot FILE.png] [--realtime [RATE]]
                 [--bridge INTERFACE[:CHANNEL]] [--fault SPEC]... [--progress]
    canbench sweep SCENARIO [--grid K=a,b] [--range K=A:B:N] [--seeds 0-9] --out FILE ...
    canbench run SCENARIO --from-sweep FILE --trial N [--log FILE] ...
    canbench list
    canbench dbc [BENCH]
    canbench decode LOG [--dbc FILE] [--absolute] [--format text|json]
    canbench check LOG [--dbc FILE | --bench BENCH] [--tolerance F]
    canbench stats LOG [--bitrate BPS] [--window S] [--pair REQ:RESP]... [--dbc FILE]
                 [--plot FILE.png]
    canbench convert IN OUT
    canbench firmware build SRC.c... -o DIR [-I DIR]... [-D NAME=VALUE]... [--asan|--coverage]
    canbench firmware run DIR [--config KEY=VALUE]... [--duration S] [--child]
    canbench firmware coverage DIR
    canbench replay LOG [--fast] [--channel NAME] [--bitrate BPS] [--realtime [RATE]]
                 [--bridge INTERFACE[:CHANNEL]] [--log FILE]
    canbench serve [SCENARIO] [--listen ADDRESS] [--token T] [--realtime [RATE]] [--wait N] ...

Every error a user can cause (unknown scenario, bad parameter or option, unreadable log,
unknown interface) is one line `canbench: error: ...` and exit code 2; a run ended by SIGINT
exits 130, by SIGTERM 143, with its log and summary complete.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TextIO

import can

from canbench.firmware.c.build import FirmwareBuildError
from canbench.firmware.c.child import FirmwareRunError
from canbench.firmware.c.loader import FirmwareLoadError
from canbench.plant.kernel import NS_PER_S
from canbench.plant.realtime import RealtimePacer
from canbench.plant.world import World
from canbench.tools.arg_types import bitrate, fraction, positive_float
from canbench.tools.bitrate import Bitrate, BitrateUnknown, learn_bitrate, read_sidecar
from canbench.tools.dbc_checks import DEFAULT_TOLERANCE
from canbench.tools.decode import DbcError, bench_dbc_path, load_dbc, shipped_dbc_path
from canbench.tools.firmware_cli import add_firmware_command
from canbench.tools.log_reader import ReadReport
from canbench.tools.log_stats import (
    DEFAULT_WINDOW_S,
    LogStatsError,
    compute_stats,
    format_stats,
    parse_pair,
)
from canbench.tools.output_files import atomic_output
from canbench.tools.output_paths import OutputPathError, check_outputs
from canbench.tools.planning.cli import PlanError, add_plan_command
from canbench.tools.recorder import LogWriteError, WireRecorder
from canbench.tools.replay import LogReadError, LogReplayer, ReplayReport, read_log
from canbench.tools.scenario import ScenarioError, check_duration, settings
from canbench.tools.scenarios import load_scenario, scenario_names
from canbench.tools.serve.command import SERVE_ERRORS, add_serve_command
from canbench.tools.sweep.command import (
    SWEEP_ERRORS,
    add_from_sweep_options,
    add_sweep_command,
    apply_from_sweep,
)

EXIT_OK = 0
CHECK_SHOWN = 20  # violations `canbench check` prints whole
EXIT_USAGE = 2  # argparse's code for bad usage; used for every error a user can cause
EXIT_VIOLATIONS = 1  # `canbench check`: the log breaks its DBC (a linter's convention)
EXIT_SIGINT = 128 + signal.SIGINT  # 130, the shell's convention
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143
SIGNAL_EXIT_CODES = {"SIGINT": EXIT_SIGINT, "SIGTERM": EXIT_SIGTERM}
BRIDGE_REALTIME_RATE = 1.0  # external tools see traffic at its true pace
PROGRESS_INTERVAL_S = 0.2  # wall seconds between progress-line updates
PROGRESS_WIDTH = 30
REPLAY_SLICE_S = 0.05


class CliError(ValueError):
    """A bad option value found after parsing: one line, exit 2."""


class BridgeError(ValueError):
    """An external bus that cannot be opened or bridged: one line, exit 2."""


USER_ERRORS = (
    CliError,
    BridgeError,
    ScenarioError,
    LogReadError,
    LogWriteError,
    LogStatsError,
    DbcError,
    *SWEEP_ERRORS,
    *SERVE_ERRORS,
    PlanError,
    OutputPathError,
    BitrateUnknown,
    FirmwareBuildError,
    FirmwareLoadError,
    FirmwareRunError,
)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `canbench: error: ...`, exit 2 (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        hint = f" (see {self.prog} --help)"
        self.exit(EXIT_USAGE, f"canbench: error: {message}{hint}\n")


# -- option types ------------------------------------------------------------------------------
def key_value(text: str) -> tuple[str, str]:
    """argparse type of a `--set KEY=VALUE` option (scenario parameters)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), value.strip()


def _pair(text: str) -> tuple[int, int]:
    try:
        return parse_pair(text)
    except LogStatsError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _bridge_spec(text: str) -> tuple[str, str | None]:
    interface, _, channel = text.partition(":")
    if not interface:
        raise argparse.ArgumentTypeError(f"expected INTERFACE[:CHANNEL], got {text!r}")
    return interface, channel or None


# -- the parser --------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="canbench",
        description="Simulated CAN benches: firmware nodes, a physics plant and the wire.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = commands.add_parser(
        "run",
        help="run a scenario",
        description=_run_description(),
        formatter_class=argparse.RawDescriptionHelpFormatter,  # keep the grammar's layout
    )
    run.add_argument("scenario", metavar="SCENARIO", help="one of: " + ", ".join(scenario_names()))
    run.add_argument("--duration", type=positive_float, metavar="S", help="virtual seconds")
    run.add_argument("--seed", type=int, help="seed of every random source (0)")
    run.add_argument(
        "--set", dest="params", type=key_value, action="append", default=[],
        metavar="KEY=VALUE", help="scenario parameter (repeatable; see `canbench list`)",
    )  # fmt: skip
    run.add_argument("--log", type=Path, metavar="FILE", help="record the bus: .log, .asc, .blf")
    run.add_argument("--summary", type=Path, metavar="FILE.json", help="write the summary JSON")
    run.add_argument("--plot", type=Path, metavar="FILE.png", help="the scenario's own plot")
    _realtime_options(run)
    run.add_argument(
        "--fault", dest="faults", action="append", default=[], metavar="SPEC",
        help="inject a fault (repeatable), e.g. corrupt:can0:p=0.01 or reset:NODE@2.0",
    )  # fmt: skip
    run.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, default=None,
        help="progress line on stderr (default: only when stderr is a terminal)",
    )  # fmt: skip
    add_from_sweep_options(run)
    run.set_defaults(handler=cmd_run)

    listing = commands.add_parser("list", help="scenarios and their parameters")
    listing.set_defaults(handler=cmd_list)

    dbc = commands.add_parser(
        "dbc", help="print the path of the catalogue DBC, or of one bench's (strict) DBC"
    )
    dbc.add_argument(
        "bench", nargs="?", metavar="BENCH", help="a bench: its wire's frames and bitrate only"
    )
    dbc.set_defaults(handler=cmd_dbc)

    eds = commands.add_parser("eds", help="print the path of a node's EDS (CiA 306)")
    eds.add_argument("node", choices=sorted(EDS_NODES), help="the node kind")
    eds.set_defaults(handler=cmd_eds)

    decode = commands.add_parser("decode", help="print a log's frames with DBC names")
    decode.add_argument("log", type=Path, metavar="LOG")
    decode.add_argument("--dbc", type=Path, metavar="FILE", help="another DBC than the shipped")
    decode.add_argument(
        "--absolute", action="store_true", help="log timestamps, not seconds from the first frame"
    )
    decode.add_argument(
        "--format", choices=("text", "json"), default="text",
        help="text: candump's columns and the decoded message; json: one object per line",
    )  # fmt: skip
    decode.set_defaults(handler=cmd_decode)

    check = commands.add_parser(
        "check", help="check a log against a DBC: cycle times, stopped messages, ids, ranges"
    )
    check.add_argument("log", type=Path, metavar="LOG")
    source = check.add_mutually_exclusive_group()
    source.add_argument("--dbc", type=Path, metavar="FILE", help="the DBC to check against")
    source.add_argument("--bench", metavar="BENCH", help="a bench's shipped DBC (cycle times)")
    check.add_argument(
        "--tolerance", type=fraction, default=DEFAULT_TOLERANCE, metavar="F",
        help=f"relative cycle-time tolerance ({DEFAULT_TOLERANCE})",
    )  # fmt: skip
    check.set_defaults(handler=cmd_check)

    stats = commands.add_parser("stats", help="bus load, rates and latency of a log")
    stats.add_argument("log", type=Path, metavar="LOG")
    stats.add_argument(
        "--bitrate", type=bitrate, metavar="BPS",
        help="bus bitrate (default: the log's metadata, the DBC's Baudrate, or inferred)",
    )  # fmt: skip
    stats.add_argument(
        "--window", type=positive_float, default=DEFAULT_WINDOW_S, metavar="S",
        help=f"bus-load window ({DEFAULT_WINDOW_S} s)",
    )  # fmt: skip
    stats.add_argument(
        "--pair", dest="pairs", type=_pair, action="append", default=[], metavar="REQ:RESP",
        help="request/response ids to time (repeatable; SDO pairs are found automatically)",
    )  # fmt: skip
    stats.add_argument("--dbc", type=Path, metavar="FILE", help="DBC for message names")
    stats.add_argument("--plot", type=Path, metavar="FILE.png", help="bus-load plot")
    stats.set_defaults(handler=cmd_stats)

    convert = commands.add_parser("convert", help="convert a log to another format")
    convert.add_argument("log", type=Path, metavar="IN")
    convert.add_argument("target", type=Path, metavar="OUT", help="format by extension")
    convert.set_defaults(handler=cmd_convert)

    replay = commands.add_parser("replay", help="replay a log onto a simulated wire")
    replay.add_argument("log", type=Path, metavar="LOG")
    replay.add_argument("--fast", action="store_true", help="back to back, not original spacing")
    replay.add_argument("--channel", default="can0", help="wire name (can0)")
    replay.add_argument(
        "--listen-only",
        action="store_true",
        help="do not acknowledge: frames need another node on the wire (ACK errors otherwise)",
    )
    replay.add_argument(
        "--bitrate", type=bitrate, metavar="BPS",
        help="wire bitrate (default: the log's metadata, the DBC's Baudrate, or inferred)",
    )  # fmt: skip
    replay.add_argument("--dbc", type=Path, metavar="FILE", help="DBC with the bus Baudrate")
    replay.add_argument("--log", dest="record", type=Path, metavar="FILE", help="re-record")
    _realtime_options(replay)
    replay.set_defaults(handler=cmd_replay)
    add_sweep_command(commands, key_value)
    add_plan_command(commands)
    add_serve_command(commands, key_value, cmd_serve)
    add_firmware_command(commands)
    return parser


def _realtime_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--realtime", type=positive_float, nargs="?", const=1.0, metavar="RATE",
        help="pace virtual time to the wall clock (RATE times real time, default 1)",
    )  # fmt: skip
    parser.add_argument(
        "--bridge", type=_bridge_spec, metavar="INTERFACE[:CHANNEL]",
        help="join an external python-can bus, e.g. udp_multicast, socketcan:vcan0, virtual:x"
        " (implies --realtime 1)",
    )  # fmt: skip


def _run_description() -> str:
    try:
        from canbench.tools.faults import FAULT_SPEC_HELP
    except ImportError:
        return "Run a scenario."
    return "Run a scenario.\n\n" + FAULT_SPEC_HELP


# -- run ---------------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace, out: TextIO) -> int:
    from canbench.tools.runner import RunOptions, run_scenario

    load_scenario(args.scenario)  # an unknown name fails before the sweep file is read
    apply_from_sweep(args)
    realtime = args.realtime
    attachments: tuple[Callable[[Any], Callable[[], None] | None], ...] = ()
    if args.bridge is not None:
        _check_bridge_available()
        realtime = realtime or BRIDGE_REALTIME_RATE
        interface, channel = args.bridge
        attachments = (lambda s: start_bridge(s.primary_wire, interface, channel, s.world),)
    options = RunOptions(
        **_scenario_run(args),
        plot_path=args.plot,
        realtime_rate=realtime,
        faults=tuple(args.faults),
        attachments=attachments,
    )
    show_progress = sys.stderr.isatty() if args.progress is None else args.progress
    progress = ProgressLine(sys.stderr) if show_progress else None
    try:
        summary = run_scenario(options, progress)
    finally:
        if progress is not None:
            progress.finish()
    out.write(format_summary(summary) + "\n")
    return SIGNAL_EXIT_CODES.get(summary.get("signal") or "", EXIT_OK)


def _scenario_run(args: argparse.Namespace) -> dict[str, Any]:
    """What `run` and `serve` give the runner alike: the scenario, its checked parameters and
    duration, the seed and the output files, all checked before anything opens."""
    load_scenario(args.scenario)
    params = settings(args.params)
    if args.duration is not None:
        check_duration(args.duration)
    return {
        "scenario": args.scenario,
        "duration_s": args.duration,
        "seed": 0 if args.seed is None else args.seed,
        "params": params,
        "log_path": args.log,
        "summary_path": args.summary,
        "signals_end_process": True,
    }


class ProgressLine:
    """`[#####.....]  1.20/ 2.00 s sim   0.31 s wall   RTF 3.9x` rewritten in place."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self._last_wall = -math.inf
        self._shown = False

    def __call__(self, sim_s: float, duration_s: float, wall_s: float) -> None:
        if wall_s - self._last_wall < PROGRESS_INTERVAL_S and sim_s < duration_s:
            return
        self._last_wall = wall_s
        fraction = min(1.0, sim_s / duration_s) if duration_s > 0 else 1.0
        filled = round(fraction * PROGRESS_WIDTH)
        bar = "#" * filled + "." * (PROGRESS_WIDTH - filled)
        rtf = f"{sim_s / wall_s:.1f}x" if wall_s > 0 else "-"
        self.stream.write(
            f"\r[{bar}] {sim_s:8.2f}/{duration_s:.2f} s sim  {wall_s:7.2f} s wall  RTF {rtf}"
        )
        self.stream.flush()
        self._shown = True

    def finish(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()


def format_summary(summary: dict[str, Any]) -> str:
    """A few aligned lines: what ran, how fast, what the bus carried, the scenario's result."""
    bus = summary["bus"]
    rtf = summary.get("real_time_factor")
    rows = [
        ("scenario", f"{summary['scenario']} (seed {summary['seed']})"),
        ("sim time", f"{summary['sim_s']:.3f} s"),
        ("wall time", f"{summary['wall_s']:.3f} s"),
        ("real-time factor", f"{rtf:g}x" if rtf is not None else "-"),
        ("frames", f"{bus['frames']} ({bus['error_frames']} error frames)"),
        ("bus load", f"{bus['bus_load']:.2%} mean, {bus['peak_load']:.2%} peak"),
    ]
    if "log" in bus:
        rows.append(("log", f"{bus['log']} ({bus.get('logged_frames', 0)} frames)"))
    if summary.get("realtime"):
        pacing = summary["realtime"]
        rows.append(
            ("real time", f"rate {pacing['achieved_rate']} of {pacing['target_rate']}, "
             f"{pacing['late_slices']} late slices")
        )  # fmt: skip
    if summary.get("interrupted"):
        rows.append(("interrupted", f"by {summary.get('signal')}"))
    for key, value in (summary.get("result") or {}).items():
        rows.append((key, _text(value)))
    width = max(len(key) for key, _ in rows)
    return "\n".join(f"{key:<{width}}  {value}" for key, value in rows)


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_text(v)}" for k, v in value.items())
    return str(value)


# -- serve -------------------------------------------------------------------------------------
def cmd_serve(args: argparse.Namespace, out: TextIO) -> int:
    """`canbench serve`: a scenario through the runner (its log, summary and signals), with the
    server driving virtual time; or bare wires."""
    from canbench.tools.runner import RunOptions, run_scenario
    from canbench.tools.serve.command import serve_bare_wires, serving_driver

    if args.scenario is None:
        return serve_bare_wires(args, out)
    if args.wires:
        raise CliError("--wire is for bare wires: a scenario brings its own")
    options = RunOptions(**_scenario_run(args), driver=serving_driver(args))
    summary = run_scenario(options)
    out.write(format_summary(summary) + "\n")
    return SIGNAL_EXIT_CODES.get(summary.get("signal") or "", EXIT_OK)


# -- bridge ------------------------------------------------------------------------------------
def _check_bridge_available() -> None:
    try:
        from canbench.busdrivers.bridge import WireBridge  # noqa: F401
    except ImportError as exc:
        raise BridgeError(
            f"--bridge needs canbench.busdrivers.bridge, not installed: {exc}"
        ) from None


def open_external_bus(interface: str, channel: str | None) -> can.BusABC:
    """`can.Bus(interface=..., channel=...)` with every failure turned into one line."""
    if interface == "canbench":
        raise BridgeError("--bridge joins an external bus; 'canbench' is the simulated one")
    if interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES - {"canbench"}))
        raise BridgeError(f"unknown python-can interface {interface!r} (known: {known})")
    if channel is None and interface == "udp_multicast":
        from can.interfaces.udp_multicast import UdpMulticastBus

        channel = UdpMulticastBus.DEFAULT_GROUP_IPv6  # python-can's default: its tools' group
    kwargs: dict[str, Any] = {"interface": interface}
    if channel is not None:
        kwargs["channel"] = channel
    try:
        return can.Bus(**kwargs)
    except Exception as exc:  # backends raise CanError, OSError, ImportError, ValueError...
        where = f"{interface}:{channel}" if channel else interface
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BridgeError(f"cannot open bus {where}: {reason}") from None


def bridge_target(interface: str, channel: str | None) -> str:
    """Where a bridge sends, as a python-can tool would name it (`-i ... -c ...`)."""
    if interface == "udp_multicast" and channel is None:
        from can.interfaces.udp_multicast import UdpMulticastBus

        channel = UdpMulticastBus.DEFAULT_GROUP_IPv6
    return f"{interface} channel {channel}" if channel else f"{interface} (its default channel)"


def start_bridge(
    wire: Any, interface: str, channel: str | None, world: World | None = None
) -> Callable[[], None]:
    """Open the external bus, bridge it to `wire` (timed by `world`'s pacer); returns the closer
    (stop, then shut down)."""
    from canbench.busdrivers.bridge import WireBridge

    external = open_external_bus(interface, channel)
    try:
        bridge = WireBridge(wire, external, world=world)
        bridge.start()
    except Exception:
        external.shutdown()
        raise
    sys.stderr.write(
        f"canbench: bridging wire {wire.name} to {bridge_target(interface, channel)}\n"
    )

    def close() -> None:
        try:
            bridge.stop()
        finally:
            external.shutdown()

    return close


# -- list, dbc ---------------------------------------------------------------------------------
def cmd_list(args: argparse.Namespace, out: TextIO) -> int:
    for name in scenario_names():
        try:
            scenario = load_scenario(name)
        except Exception as exc:  # a bench being built must not hide the others
            out.write(f"{name}\n    (cannot be loaded: {type(exc).__name__}: {exc})\n")
            continue
        out.write(
            f"{name}  (default duration {scenario.default_duration_s:g} s)\n"
            f"    {scenario.description}\n"
        )
        params = scenario.parameters
        width = max((len(p.name) for p in params), default=0)
        defaults = ["unset" if p.default is None else repr(p.default) for p in params]
        dwidth = max((len(d) for d in defaults), default=0)
        for parameter, default in zip(params, defaults, strict=True):
            out.write(
                f"    --set {parameter.name:<{width}} = {default:<{dwidth}}  {parameter.help}"
                f"{_limits(parameter)}\n"
            )
    return EXIT_OK


def _limits(parameter: Any) -> str:
    if parameter.choices is not None:
        return f"  [{' | '.join(map(str, parameter.choices))}]"
    low = "" if parameter.minimum is None else _number(parameter.minimum)
    high = "" if parameter.maximum is None else _number(parameter.maximum)
    return f"  [{low}..{high}]" if low or high else ""


def _number(value: float) -> str:
    """1000000 rather than 1e+06, 0.1 rather than 0.10000000000000001."""
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


def _shipped_dbc(bench: str | None) -> Path:
    """The catalogue DBC, or one bench's; a clear error for an unknown bench."""
    if bench is None:
        path = shipped_dbc_path()
    else:
        known = scenario_names()
        if bench not in known:
            raise DbcError(f"no bench {bench!r} (benches: {', '.join(known)})")
        path = bench_dbc_path(bench)
    if not path.is_file():
        raise DbcError(f"the shipped DBC is missing at {path}")
    return path


def cmd_dbc(args: argparse.Namespace, out: TextIO) -> int:
    out.write(f"{_shipped_dbc(args.bench)}\n")
    return EXIT_OK


def _drive_eds() -> Path:
    from canbench.firmware.drive.app import eds_path

    return eds_path()


def _ckbot_eds() -> Path:
    from canbench.firmware.ckbot.module_app import eds_path

    return eds_path()


#: node kind -> its EDS, parsed by the firmware's object dictionary with canopen's reader
EDS_NODES: dict[str, Callable[[], Path]] = {"drive": _drive_eds, "ckbot": _ckbot_eds}


def cmd_eds(args: argparse.Namespace, out: TextIO) -> int:
    out.write(f"{EDS_NODES[args.node]()}\n")
    return EXIT_OK


# -- decode, stats -----------------------------------------------------------------------------
def cmd_decode(args: argparse.Namespace, out: TextIO) -> int:
    from canbench.tools.decode import decode_messages

    t0: float | None = 0.0 if args.absolute else None
    report = ReadReport(args.log)
    db = load_dbc(args.dbc)
    messages = list(read_log(args.log, report))
    _name_channels(args.log, messages)
    for frame in decode_messages(db, messages):
        if args.format == "json":
            out.write(json.dumps(frame.as_json(), allow_nan=False) + "\n")
            continue
        if t0 is None:
            t0 = frame.timestamp_s
        out.write(frame.format(t0) + "\n")
    try:
        rate = _learn_bitrate(args, messages)
        sys.stderr.write(f"canbench: bitrate {rate.bitrate_bps} bit/s {rate.source}\n")
    except BitrateUnknown as exc:  # decoding needs no bitrate: say so, and go on
        sys.stderr.write(f"canbench: note: {exc}\n")
    _warn(report)
    return EXIT_OK


def cmd_check(args: argparse.Namespace, out: TextIO) -> int:
    """Exit 0 when the log keeps its DBC, 1 with the violations listed (first 20)."""
    from canbench.tools.dbc_checks import DbcChecks

    dbc = args.dbc if args.bench is None else _shipped_dbc(args.bench)
    report = ReadReport(args.log)
    checks = DbcChecks(load_dbc(dbc), tolerance=args.tolerance)
    end_s = 0.0
    for msg in read_log(args.log, report):
        checks.feed(msg)
        end_s = max(end_s, msg.timestamp)
    violations = checks.finish(end_s)
    for violation in violations[:CHECK_SHOWN]:
        out.write(violation.describe() + "\n")
    if checks.count > CHECK_SHOWN:
        out.write(f"... {checks.count - CHECK_SHOWN} more\n")
    out.write(f"{checks.frames} frames, {checks.count} violation(s)\n")
    _warn(report)
    return EXIT_VIOLATIONS if checks.count else EXIT_OK


def _name_channels(log: Path, messages: Sequence[can.Message]) -> None:
    """ASC and BLF number their channels: name them as the run's sidecar does (its wire)."""
    meta = read_sidecar(log)
    name = meta.get("channel") if meta else None
    if isinstance(name, str):
        for msg in messages:
            if not isinstance(msg.channel, str):
                msg.channel = name


def _learn_bitrate(args: argparse.Namespace, frames: Sequence[can.Message]) -> Bitrate:
    """The bitrate from --bitrate, the log's metadata, --dbc's (or the shipped DBC's)
    Baudrate, or the frames; BitrateUnknown when none tells."""
    db = load_dbc(args.dbc)
    name = str(args.dbc) if args.dbc is not None else "the shipped DBC"
    given = getattr(args, "bitrate", None)
    return learn_bitrate(args.log, frames, given_bps=given, db=db, dbc_name=name)


def _warn(report: ReadReport) -> None:
    """What a reader skipped or where a file stopped, one `canbench: warning:` line each."""
    for line in report.warnings():
        sys.stderr.write(f"canbench: warning: {line}\n")


def _names(dbc: Path | None) -> dict[tuple[int, bool], str]:
    db = load_dbc(dbc)
    return {(m.frame_id, m.is_extended_frame): m.name for m in db.messages}


def cmd_stats(args: argparse.Namespace, out: TextIO) -> int:
    check_outputs({"plot": args.plot}, inputs={"log": args.log})
    report = ReadReport(args.log)
    frames = list(read_log(args.log, report))
    rate = _learn_bitrate(args, frames)
    stats = compute_stats(
        frames, bitrate_bps=rate.bitrate_bps, window_s=args.window, pairs=args.pairs
    )
    names = _names(args.dbc)
    out.write(format_stats(stats, names, bitrate_source=rate.source) + "\n")
    if report.malformed:
        out.write(f"malformed     {report.malformed} records skipped\n")
    _warn(report)
    if args.plot is not None:
        from canbench.tools.plots.bus_load import plot_bus_load

        try:
            with atomic_output(args.plot) as partial:
                plot_bus_load(stats, partial, names=names)
        except (OSError, ValueError) as exc:
            raise CliError(f"cannot write plot {args.plot}: {exc}") from None
        out.write(f"plot          {args.plot}\n")
    return EXIT_OK


# -- convert -----------------------------------------------------------------------------------
def cmd_convert(args: argparse.Namespace, out: TextIO) -> int:
    from canbench.tools.convert import convert_log

    result = convert_log(args.log, args.target)
    out.write(f"{args.target}  {result.frames} frames from {args.log}\n")
    _warn(result.read)
    return EXIT_OK


# -- replay ------------------------------------------------------------------------------------
def cmd_replay(args: argparse.Namespace, out: TextIO) -> int:
    from canbench.tools.runner import stop_on_signals

    if not args.log.is_file():
        raise LogReadError(f"no log file at {args.log}")
    check_outputs({"log": args.record}, inputs={"log": args.log})
    if args.bridge is not None:
        _check_bridge_available()
    read_report = ReadReport(args.log)
    frames = list(read_log(args.log, read_report))
    bitrate = _learn_bitrate(args, frames)
    world = World()
    wire = world.wire(args.channel, bitrate.bitrate_bps)
    rate = args.realtime or (BRIDGE_REALTIME_RATE if args.bridge is not None else None)
    with stop_on_signals(world, then_ignore=True) as received:  # until the log is on disk
        replayer = LogReplayer(
            wire, frames, spacing="fast" if args.fast else "original", listen_only=args.listen_only
        )
        recorder = WireRecorder(wire, args.record) if args.record is not None else None
        close_bridge = start_bridge(wire, *args.bridge, world) if args.bridge is not None else None
        wall_start = time.perf_counter()
        try:
            report = replayer.start()
            _replay(world, replayer, report, rate, received)
        finally:
            if close_bridge is not None:
                close_bridge()
            if recorder is not None:
                recorder.close()
        wall_s = time.perf_counter() - wall_start
    interrupted = received.get("signal")
    rows = [
        ("bitrate", f"{bitrate.bitrate_bps} bit/s {bitrate.source}"),
        ("replayed", f"{report.frames_queued} frames ({wire.frames} on the wire)"),
        ("error frames", f"{report.error_frames_skipped} in the log, not sent"),
        ("sim time", f"{world.kernel.now_s:.6f} s"),
        ("wall time", f"{wall_s:.3f} s"),
    ]
    if not args.fast:
        rows.append(("late frames", _lateness(report)))
    if read_report.malformed:
        rows.append(("malformed", f"{read_report.malformed} records skipped"))
    if recorder is not None:
        rows.append(("log", f"{recorder.path} ({recorder.frames_written} frames)"))
    if interrupted:
        rows.append(("interrupted", f"by {interrupted}"))
    out.write("\n".join(f"{k:<12}  {v}" for k, v in rows) + "\n")
    for late in report.late:  # each one: the log does not fit this bitrate there
        can_id = f"{late.arbitration_id:08X}" if late.is_extended else f"{late.arbitration_id:03X}"
        out.write(f"late  {late.recorded_s:12.6f} s  {can_id:>8}  +{late.late_s * 1e3:.3f} ms\n")
    _warn(read_report)
    return SIGNAL_EXIT_CODES.get(interrupted or "", EXIT_OK)


def _lateness(report: ReplayReport) -> str:
    if not report.late:
        return f"none ({report.frames_on_time} frames ended at their recorded offsets)"
    worst = max(late.late_s for late in report.late)
    return f"{len(report.late)} of {report.frames_queued}, up to {worst * 1e3:.3f} ms (below)"


def _replay(
    world: World, replayer: LogReplayer, report: Any, rate: float | None, received: dict[str, str]
) -> None:
    """Run until every frame of the log has left the wire, or a signal arrives."""
    kernel = world.kernel

    def done() -> bool:
        # the last frame leaves its mailbox at its end of frame
        return bool(received) or replayer.done

    if rate is not None:
        pacer = world.pacer = RealtimePacer(kernel, rate, slice_s=REPLAY_SLICE_S / 10)
        pacer.on_slice = lambda: pacer.stop() if done() else None
        pacer.run_for(1e9)
    else:
        slice_ns = round(REPLAY_SLICE_S * NS_PER_S)
        while not done() and kernel.next_event_ns() is not None:
            kernel.run_until_ns(max(kernel.now_ns, kernel.next_event_ns()) + slice_ns, done)


# -- entry point -------------------------------------------------------------------------------
def main(argv: Sequence[str] | None = None, out: TextIO | None = None) -> int:
    """Run the command line; returns the exit code (0, 2 for user errors, 130/143 on signals)."""
    out = out or sys.stdout
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) and usage errors (2, already printed)
        return int(exc.code or 0)
    try:
        return args.handler(args, out)
    except USER_ERRORS as exc:
        return _fail(exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc))
    except BrokenPipeError:  # `canbench decode x.log | head`: stop quietly
        with contextlib.suppress(OSError):
            sys.stdout = None  # type: ignore[assignment]
        return EXIT_OK
    except OSError as exc:  # a folder that does not exist, a full disk: still one line
        return _fail(f"{str(exc.filename) + ': ' if exc.filename else ''}{exc.strerror or exc}")
    except KeyboardInterrupt:
        return EXIT_SIGINT


def _fail(message: str) -> int:
    first = message.strip().splitlines()[0] if message.strip() else "unknown error"
    sys.stderr.write(f"canbench: error: {first}\n")
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())

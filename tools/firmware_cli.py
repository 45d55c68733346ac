"""`canbench firmware`: build C firmware against the HAL header, run it, read its coverage.

    canbench firmware build SRC.c... -o DIR [-I DIR]... [-D NAME[=VALUE]]... [--asan | --coverage]
    canbench firmware run DIR [--config KEY=VALUE]... [--duration S] [--seed N] [--child]
                          [--hang-after S]
    canbench firmware coverage DIR
    canbench firmware header

A compile error is one line, the compiler's first error, exit 2; so is a machine without a C
compiler. Sanitizer and coverage builds run in a child process (`--child` asks for one for any
build): a sanitizer's report, a task that hangs, a crash end the run with one line, exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, TextIO

from canbench.firmware.c.build import BuildOptions, build_firmware, hal_include_dir
from canbench.firmware.c.loader import CHILD_ENV, ConfigValue, read_manifest
from canbench.tools.arg_types import bitrate, positive_float, whole_number
from canbench.tools.scenario import check_duration

DEFAULT_HANG_AFTER_S = 2.0


def add_firmware_command(commands: Any) -> None:
    """Add `firmware` and its sub-commands to the top-level sub-parsers of `canbench`."""
    firmware = commands.add_parser("firmware", help="build C firmware against canbench_hal.h")
    actions = firmware.add_subparsers(dest="action", metavar="ACTION", required=True)
    build = actions.add_parser("build", help="compile C sources into a loadable firmware")
    build.add_argument("sources", nargs="+", type=Path, metavar="SRC.c")
    build.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    build.add_argument(
        "-I", dest="include_dirs", action="append", default=[], metavar="DIR",
        help="include directory (repeatable)",
    )  # fmt: skip
    build.add_argument(
        "-D", dest="defines", action="append", default=[], metavar="NAME[=VALUE]",
        help="preprocessor definition (repeatable)",
    )  # fmt: skip
    kind = build.add_mutually_exclusive_group()
    kind.add_argument(
        "--asan", action="store_true",
        help="AddressSanitizer and UndefinedBehaviorSanitizer build (runs in a child process)",
    )  # fmt: skip
    kind.add_argument("--coverage", action="store_true", help="gcov counts of the firmware's lines")
    build.set_defaults(handler=cmd_firmware_build)
    header = actions.add_parser("header", help="print the folder holding canbench_hal.h")
    header.set_defaults(handler=cmd_firmware_header)
    _add_run(actions)
    coverage = actions.add_parser("coverage", help="gcov's per-line counts after --coverage runs")
    coverage.add_argument("build", type=Path, metavar="DIR")
    coverage.set_defaults(handler=cmd_firmware_coverage)


def _add_run(actions: Any) -> None:
    run = actions.add_parser("run", help="run a built firmware alone on a wire")
    run.add_argument("build", type=Path, metavar="DIR")
    run.add_argument(
        "--config", dest="config", action="append", default=[], metavar="KEY=VALUE",
        help="a cb_config value (repeatable; numbers are read as numbers)",
    )  # fmt: skip
    run.add_argument(
        "--duration", type=positive_float, default=1.0, metavar="S", help="virtual s (1)"
    )
    run.add_argument("--seed", type=whole_number(), default=0)
    run.add_argument("--bitrate", type=bitrate, default=500_000, metavar="BPS")
    run.add_argument("--name", default="node", help="the MCU's name (node)")
    run.add_argument("--child", action="store_true", help="run in a child process (hang guard)")
    run.add_argument(
        "--hang-after", type=positive_float, default=DEFAULT_HANG_AFTER_S, metavar="S",
        help=f"wall s past a task's budget that count as a hang ({DEFAULT_HANG_AFTER_S})",
    )  # fmt: skip
    run.set_defaults(handler=cmd_firmware_run)


def _config_value(text: str) -> ConfigValue:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _config(pairs: list[str]) -> dict[str, ConfigValue]:
    from canbench.firmware.c.child import FirmwareRunError

    config: dict[str, ConfigValue] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise FirmwareRunError(f"--config: expected KEY=VALUE, got {pair!r}")
        config[key.strip()] = _config_value(value.strip())
    return config


def cmd_firmware_run(args: argparse.Namespace, out: TextIO) -> int:
    from canbench.firmware.c.child import FirmwareRunError, failure, run_child
    from canbench.tools.firmware_run import run_alone

    manifest = read_manifest(args.build)
    config = _config(args.config)
    check_duration(args.duration)  # the kernel's clock has an end
    needs_child = args.child or manifest.get("asan") or manifest.get("coverage")
    if needs_child and os.environ.get(CHILD_ENV) != "1":
        argv = ["firmware", "run", str(args.build), "--duration", repr(args.duration)]
        argv += ["--seed", str(args.seed), "--bitrate", str(args.bitrate), "--name", args.name]
        argv += [f"--config={pair}" for pair in args.config]
        result = run_child(argv, manifest, args.hang_after)
        out.write(result.stdout)
        why = failure(result, list(manifest.get("sources", [])), args.hang_after)
        if why is not None:
            from canbench.firmware.c.child import sanitizer_report

            for line in sanitizer_report(result.stderr):
                sys.stderr.write(line + "\n")
            raise FirmwareRunError(why)
        return 0
    summary = run_alone(
        args.build, config, duration_s=args.duration, seed=args.seed,
        bitrate_bps=args.bitrate, name=args.name, out=out,
    )  # fmt: skip
    out.write(json.dumps(summary) + "\n")
    return 0


def cmd_firmware_coverage(args: argparse.Namespace, out: TextIO) -> int:
    from canbench.firmware.c.coverage import coverage_report

    out.write(coverage_report(args.build))
    return 0


def cmd_firmware_build(args: argparse.Namespace, out: TextIO) -> int:
    options = BuildOptions(
        include_dirs=tuple(str(Path(d).resolve()) for d in args.include_dirs),
        defines=tuple(args.defines),
        asan=args.asan,
        coverage=args.coverage,
    )
    manifest = build_firmware(list(args.sources), args.output, options)
    out.write(f"{manifest.parent}\n")
    return 0


def cmd_firmware_header(args: argparse.Namespace, out: TextIO) -> int:
    out.write(f"{hal_include_dir()}\n")
    return 0

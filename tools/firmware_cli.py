"""`canbench firmware`: build C firmware against the HAL header (and read its coverage).

    canbench firmware build SRC.c... -o DIR [-I DIR]... [-D NAME[=VALUE]]... [--asan | --coverage]
    canbench firmware header

A compile error is one line, the compiler's first error, exit 2; so is a machine without a C
compiler.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, TextIO

from canbench.firmware.c.build import BuildOptions, build_firmware, hal_include_dir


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

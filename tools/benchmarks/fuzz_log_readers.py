"""Fuzz the command line's log readers: `decode`, `stats` and `replay --fast` on broken logs.

Each case takes a small valid log of one format (a demo run with corrupted frames, so error
frames are in it too) and breaks it: truncation, flipped and inserted bytes, deleted or
repeated spans, overlong lines, or bytes that are random from the start. Every command must
end with exit 0 (warnings allowed) or exit 2 with exactly one `canbench: error:` line; an
exception escaping, any other exit code or a longer error is a failure.

    python -m canbench.tools.benchmarks.fuzz_log_readers --cases 10000 [--seed 1]

prints, per format, how many cases read cleanly, read with warnings, were refused (exit 2)
and failed; exit status 1 if any failed. The test suite runs the same cases through
hypothesis with a fixed seed and a few hundred per format (`hil_tests/test_fuzz_log_readers.py`).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import random
import sys
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

FORMATS = (".log", ".asc", ".blf", ".csv", ".trc", ".db", ".pcapng", ".log.gz")
COMMANDS = (("decode",), ("stats",), ("replay", "--fast"))
SEED_LOG_S = 0.03  # a demo run this long: about 30 frames, a few error frames
OPERATIONS = ("truncate", "flip", "insert", "delete", "repeat", "long_line", "random")
LONG_LINE_BYTES = 5000  # past the readers' line bound
#: one mutation: (operation, position as a fraction of the file in 1/65536, a size or a byte)
Mutation = tuple[str, int, int]


def seed_logs(folder: Path) -> dict[str, bytes]:
    """A small valid log of each format, as bytes."""
    from canbench.tools.runner import RunOptions, run_scenario

    logs = {}
    for suffix in FORMATS:
        path = folder / f"seed{suffix}"
        options = RunOptions("demo", SEED_LOG_S, log_path=path, faults=("corrupt:can0:p=0.1",))
        run_scenario(options)
        logs[suffix] = path.read_bytes()
    return logs


def mutate(data: bytes, mutations: Sequence[Mutation]) -> bytes:
    """Apply each mutation in turn; positions scale to the current length."""
    out = bytearray(data)
    for operation, where, amount in mutations:
        pos = len(out) * where // 65536
        if operation == "truncate":
            del out[pos:]
        elif operation == "flip" and out:
            out[min(pos, len(out) - 1)] ^= (amount % 255) + 1
        elif operation == "insert":
            out[pos:pos] = bytes((amount + i * 37) % 256 for i in range(1 + amount % 64))
        elif operation == "delete":
            del out[pos : pos + 1 + amount % 256]
        elif operation == "repeat":
            out[pos:pos] = out[pos : pos + 1 + amount % 256]
        elif operation == "long_line":
            out[pos:pos] = b"1" * LONG_LINE_BYTES + b"\n"
        elif operation == "random":
            out = bytearray(random.Random(amount).randbytes(1 + amount % 4096))
    return bytes(out)


def run_case(path: Path) -> str:
    """'clean', 'warned' or 'refused' when every command behaves; 'failed: ...' otherwise."""
    from canbench.tools.cli import main

    verdicts = []
    for command in COMMANDS:
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                code = main([command[0], str(path), *command[1:]], out=io.StringIO())
        except Exception:
            last = traceback.format_exc().strip().splitlines()[-1]
            return f"failed: {command[0]} raised {last}"
        lines = err.getvalue().strip().splitlines()
        if code == 2:
            if len(lines) != 1 or not lines[0].startswith("canbench: error: "):
                return f"failed: {command[0]} exit 2 with {len(lines)} lines: {lines[:3]}"
            verdicts.append("refused")
        elif code == 0:
            stray = [line for line in lines if not line.startswith("canbench: ")]
            if stray:
                return f"failed: {command[0]} wrote stray lines: {stray[:3]}"
            warned = any(line.startswith("canbench: warning: ") for line in lines)
            verdicts.append("warned" if warned else "clean")
        else:
            return f"failed: {command[0]} exit {code}"
    for verdict in ("refused", "warned"):
        if verdict in verdicts:
            return verdict
    return "clean"


def random_mutations(rng: random.Random) -> list[Mutation]:
    count = rng.randint(1, 4)
    return [
        (rng.choice(OPERATIONS), rng.randrange(65536), rng.randrange(1 << 16)) for _ in range(count)
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m canbench.tools.benchmarks.fuzz_log_readers")
    parser.add_argument("--cases", type=int, default=10_000, help="cases per format (10000)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--formats", nargs="*", default=list(FORMATS), choices=FORMATS)
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    failures = 0
    with tempfile.TemporaryDirectory() as folder_name:
        folder = Path(folder_name)
        logs = seed_logs(folder)
        for suffix in args.formats:
            counts: Counter[str] = Counter()
            first_failure = ""
            start = time.perf_counter()
            path = folder / f"case{suffix}"
            for _ in range(args.cases):
                path.write_bytes(mutate(logs[suffix], random_mutations(rng)))
                verdict = run_case(path)
                if verdict.startswith("failed"):
                    counts["failed"] += 1
                    first_failure = first_failure or verdict
                else:
                    counts[verdict] += 1
            failures += counts["failed"]
            wall = time.perf_counter() - start
            print(
                f"{suffix:<8} {args.cases} cases  clean {counts['clean']}  warned"
                f" {counts['warned']}  refused {counts['refused']}  failed {counts['failed']}"
                f"  ({wall:.1f} s)",
                flush=True,
            )
            if first_failure:
                print(f"         first failure: {first_failure}", flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())

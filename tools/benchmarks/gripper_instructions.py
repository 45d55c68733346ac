"""Instructions per simulated second of the gripper bench, counted by valgrind's callgrind.

Wall-clock real-time factors on a shared VM drift by a third from minute to minute; the number
of instructions the bench executes does not. This runs the bench twice under callgrind, for
`--from` and for `--to` simulated seconds, and divides the difference by the extra time, so
start-up (imports, EDS parsing, boot) cancels out. OpenBLAS is held to one thread: its idle
workers spin, and callgrind would count their spinning.

    python -m canbench.tools.benchmarks.gripper_instructions            # 1 s -> 3 s
    python -m canbench.tools.benchmarks.gripper_instructions --top 25   # and where they go

Each run takes about a minute and a half (callgrind runs ~50x slower than the CPU).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from canbench.tools.build_info import core_build

RUN = (
    "import sys;"
    "from canbench.tools.benchmarks.gripper_rtf import build;"
    "world, scenario = build({'object': 'sphere', 'pose': 'outside'});"
    "world.kernel.run_for(float(sys.argv[1]));"
    "scenario.close()"
)
TOTAL = re.compile(r"Collected\s*:\s*(\d+)")


def count(seconds: float, out: Path) -> int:
    """Instructions of one bench run of `seconds` simulated seconds."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run(
        ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}"]
        + [sys.executable, "-c", RUN, str(seconds)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    match = TOTAL.search(done.stderr)
    if done.returncode != 0 or match is None:
        raise SystemExit(f"callgrind run failed:\n{done.stderr[-2000:]}")
    return int(match.group(1))


def self_costs(out: Path) -> dict[str, int]:
    """Instructions spent in each function itself (callgrind_annotate's table)."""
    text = subprocess.run(
        ["callgrind_annotate", "--auto=no", "--threshold=100", str(out)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    costs: dict[str, int] = {}
    for line in text.splitlines():
        match = re.match(r"\s*([\d,]+) \([\s\d.]+%\)\s+(.+)", line)
        if match and "PROGRAM TOTALS" not in line:
            name = re.sub(r"\s*\[.*\]$", "", match.group(2)).rsplit(":", 1)[-1]
            costs[name] = costs.get(name, 0) + int(match.group(1).replace(",", ""))
    return costs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="start_s", type=float, default=1.0)
    parser.add_argument("--to", dest="end_s", type=float, default=3.0)
    parser.add_argument("--top", type=int, default=0, help="list the N costliest functions")
    args = parser.parse_args(argv)
    if not 0 <= args.start_s < args.end_s:
        parser.error("needs 0 <= --from < --to")
    if shutil.which("valgrind") is None:
        parser.error("valgrind is not installed (apt install valgrind)")
    with tempfile.TemporaryDirectory() as tmp:
        short, long = Path(tmp) / "short.out", Path(tmp) / "long.out"
        extra = count(args.end_s, long) - count(args.start_s, short)
        per_s = extra / (args.end_s - args.start_s)
        print(
            f"gripper bench: {per_s / 1e6:.0f} M instructions per simulated second "
            f"({args.start_s:g} s -> {args.end_s:g} s; core {core_build()})"
        )
        if args.top:
            before, after = self_costs(short), self_costs(long)
            spent = {name: cost - before.get(name, 0) for name, cost in after.items()}
            for name, cost in sorted(spent.items(), key=lambda kv: -kv[1])[: args.top]:
                print(f"{100 * cost / extra:5.1f} %  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

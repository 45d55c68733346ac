"""The CKBot chain with C modules against Python modules: real-time factor side by side.

The chain of `ckbot_scaling` (servo plants at `--plant-hz`, each module's 100 Hz loop, its
heartbeat and 20 ms status, one host commanding every module at `--rate`), once with the Python
reference firmware and once with the C module (firmware/ckbot_c) in the same process, for each
module count:

    python -m canbench.tools.benchmarks.ckbot_c --modules 1 4 13 32 --seconds 3

Each C node's HAL calls cross from C into the simulator through cffi (a few per loop: ADC,
PWM, GPIO, the RX FIFO), so the C module is not expected to be faster than the Python one; the
table says what it costs. `frames equal` says whether both runs put the same number of frames
of each kind on the wire. Wall-clock figures depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json

from canbench.tools.benchmarks.ckbot_scaling import run
from canbench.tools.build_info import core_build


def compare(modules: int, args: argparse.Namespace) -> dict[str, object]:
    rows = {
        firmware: run(modules, args.rate, args.seconds, args.plant_hz, 20, firmware=firmware)
        for firmware in ("python", "c")
    }
    same = {k: v for k, v in rows["python"].items() if k not in ("wall_s", "real_time_factor")}
    other = {k: v for k, v in rows["c"].items() if k not in ("wall_s", "real_time_factor")}
    return {
        "modules": modules,
        "rtf_python": rows["python"]["real_time_factor"],
        "rtf_c": rows["c"]["real_time_factor"],
        "wall_python_s": rows["python"]["wall_s"],
        "wall_c_s": rows["c"]["wall_s"],
        "frames_equal": same == other,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modules", type=int, nargs="+", default=[1, 4, 13, 32])
    parser.add_argument("--rate", type=float, default=50.0, help="host command rate per module")
    parser.add_argument("--seconds", type=float, default=3.0, help="simulated seconds measured")
    parser.add_argument("--plant-hz", type=float, default=1000.0)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON lines")
    args = parser.parse_args(argv)
    if any(n < 1 or n > 127 for n in args.modules):
        parser.error("module counts must be 1..127 (CKBot node ids)")
    print(f"core: {core_build()}; {args.seconds} s simulated per run, {args.rate} Hz commands")
    print(f"{'modules':>7} {'RTF python':>10} {'RTF C':>7} {'frames equal':>12}")
    for modules in args.modules:
        row = compare(modules, args)
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            equal = str(row["frames_equal"])
            print(f"{modules:>7} {row['rtf_python']:>10} {row['rtf_c']:>7} {equal:>12}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

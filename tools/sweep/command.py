"""`canbench sweep` and `canbench run --from-sweep FILE --trial N`, registered by tools/cli.py.

    canbench sweep SCENARIO [--grid K=a,b,...] [--range K=[log:]A:B:N] [--sample K=DIST:A:B
                   --samples N [--sample-seed S]] [--zip] [--set K=V]... [--seeds 0-9]
                   [--duration S] [--timeout S] [--executor local|serial|dask|dask://HOST:PORT]
                   [--workers N] [--batch N] --out FILE(.jsonl|.csv|.parquet) [--resume]
                   [--plot FILE.png]

Errors (a bad space, an unknown parameter, an unreachable scheduler, a journal of another
sweep) are one line and exit 2; Ctrl-C stops the sweep with every finished row journalled (exit
130), and `--resume` runs the rest.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from canbench.tools.arg_types import positive_float, whole_number
from canbench.tools.scenarios import load_scenario
from canbench.tools.sweep.definition import Sweep
from canbench.tools.sweep.driver import Progress, SweepResult, check_output, run_sweep
from canbench.tools.sweep.executors import (
    EXECUTORS,
    Executor,
    ExecutorError,
    LocalExecutor,
    SerialExecutor,
)
from canbench.tools.sweep.journal import JournalError, failed_logs_folder, journal_path, trial_row
from canbench.tools.sweep.plot import PlotError
from canbench.tools.sweep.space import Space, SpaceError, parse_grid, parse_range, parse_sample
from canbench.tools.sweep.space import parse_seeds as _parse_seeds

EXIT_OK = 0
EXIT_SIGINT = 130
PROGRESS_INTERVAL_S = 0.5
DASK_PREFIX = "dask://"


class SweepError(ValueError):
    """A sweep option that cannot be used (an executor, a scheduler): one line, exit 2."""


#: the errors tools/cli.py reports as one line with exit code 2
SWEEP_ERRORS = (SweepError, SpaceError, JournalError, ExecutorError, PlotError)


def _spec(parse: Any) -> Any:
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except SpaceError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def _executor(text: str) -> str:
    if text in EXECUTORS or text.startswith(DASK_PREFIX):
        return text
    raise argparse.ArgumentTypeError(
        f"unknown executor {text!r} (use one of {', '.join(EXECUTORS)}, or dask://HOST:PORT)"
    )


def add_sweep_command(commands: Any, key_value: Any) -> None:
    """The `sweep` sub-command on the CLI's sub-parsers; `key_value` is its `--set` type."""
    sweep = commands.add_parser(
        "sweep",
        help="run a scenario over a parameter space and seeds",
        description=__doc__.split("\n\n")[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sweep.add_argument(
        "scenario", metavar="SCENARIO", help="a name (see `canbench list`) or package.module:Class"
    )
    space = sweep.add_argument_group("parameter space (product of the axes, or --zip)")
    space.add_argument("--grid", type=_spec(parse_grid), action="append", default=[],
                       metavar="K=a,b,...", help="these values")  # fmt: skip
    space.add_argument(
        "--range", dest="ranges", type=_spec(parse_range), action="append", default=[],
        metavar="K=[log:]A:B:N", help="N values from A to B inclusive (log: logarithmic)",
    )  # fmt: skip
    space.add_argument(
        "--sample", dest="samples_axes", type=_spec(parse_sample), action="append", default=[],
        metavar="K=DIST:A:B", help="random values, DIST uniform or loguniform",
    )  # fmt: skip
    space.add_argument(
        "--samples", type=whole_number(1), default=0, metavar="N", help="random points"
    )
    space.add_argument("--sample-seed", type=int, default=0, metavar="S", help="sampler seed (0)")
    space.add_argument("--zip", action="store_true", help="axes side by side, not a product")
    space.add_argument(
        "--set", dest="params", type=key_value, action="append", default=[],
        metavar="K=V", help="a parameter fixed for every trial",
    )  # fmt: skip
    space.add_argument("--seeds", type=_spec(_parse_seeds), default=(0,), metavar="0-9",
                       help="seeds, inclusive ranges and lists: 0-9, 3, 0-4,10 (0)")  # fmt: skip
    runs = sweep.add_argument_group("running")
    runs.add_argument(
        "--duration", type=positive_float, metavar="S", help="virtual seconds per trial"
    )
    runs.add_argument("--timeout", type=positive_float, metavar="S", help="wall seconds per trial")
    runs.add_argument("--executor", type=_executor, default="local",
                      help="local (default), serial, dask, or dask://HOST:PORT")  # fmt: skip
    runs.add_argument(
        "--workers", type=whole_number(1), metavar="N", help="parallel trials (cores)"
    )
    runs.add_argument(
        "--batch", type=whole_number(1), metavar="N",
        help="trials per Dask task (default: guided, large batches first, single trials last)",
    )  # fmt: skip
    runs.add_argument("--out", type=Path, required=True, metavar="FILE",
                      help=".jsonl journal, or .csv / .parquet beside it")  # fmt: skip
    runs.add_argument("--resume", action="store_true", help="run only what the journal lacks")
    plots = sweep.add_argument_group("plot")
    plots.add_argument("--plot", type=Path, metavar="FILE.png", help="outcome over the space")
    plots.add_argument("--success", metavar="FIELD",
                       help="boolean column that counts as success (default: result.grasped, "
                       "else the first boolean result)")  # fmt: skip
    plots.add_argument("--metric", metavar="FIELD", help="plot this numeric column instead")
    runs.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, default=None,
        help="progress line on stderr (default: when stderr is a terminal)",
    )  # fmt: skip
    sweep.set_defaults(handler=cmd_sweep)


def sweep_from_args(args: argparse.Namespace) -> Sweep:
    load_scenario(args.scenario)
    space = Space(
        grids=tuple(args.grid) + tuple(args.ranges),
        samples=tuple(args.samples_axes),
        sample_count=args.samples,
        sample_seed=args.sample_seed,
        zip=args.zip,
    )
    return Sweep(
        scenario=args.scenario,
        space=space,
        seeds=tuple(args.seeds),
        fixed=dict(args.params),
        duration_s=args.duration,
        timeout_s=args.timeout,
    )


def make_executor(name: str, workers: int | None, batch: int | None = None) -> Executor:
    """The executor a name (as `--executor` takes it) stands for; Dask connects here."""
    try:
        _executor(name)
    except argparse.ArgumentTypeError as exc:
        raise SweepError(str(exc)) from None
    if batch is not None and not name.startswith("dask"):
        raise SweepError(
            f"--batch applies to the dask executor (the {name} one sends trials one at a time)"
        )
    if name == "serial":
        return SerialExecutor()
    if name == "local":
        return LocalExecutor(workers)
    try:
        from canbench.tools.sweep.dask_executor import DaskExecutor
    except ImportError as exc:
        raise SweepError(
            f"the dask executor needs dask and distributed ({exc.name} is missing): "
            "pip install 'canbench[cluster]'"
        ) from None
    address = name[len(DASK_PREFIX) :] if name.startswith(DASK_PREFIX) else None
    return DaskExecutor(address=address, workers=workers, batch=batch)


def cmd_sweep(args: argparse.Namespace, out: TextIO) -> int:
    sweep = sweep_from_args(args)
    sweep.trials()  # a bad space or parameter fails before any worker starts
    if args.plot is not None and not args.plot.resolve().parent.is_dir():
        raise SweepError(f"cannot write plot {args.plot}: no folder {args.plot.resolve().parent}")
    check_output(args.out, args.resume)  # before a cluster starts
    show = sys.stderr.isatty() if args.progress is None else args.progress
    line = ProgressLine(sys.stderr) if show else None
    executor = make_executor(args.executor, args.workers, args.batch)
    try:
        result = run_sweep(sweep, executor, args.out, resume=args.resume, progress=line)
    except KeyboardInterrupt:
        if line is not None:
            line.finish()
        sys.stderr.write(
            f"canbench: sweep interrupted; finished rows are in {journal_path(args.out)}, "
            "--resume runs the rest\n"
        )
        return EXIT_SIGINT
    finally:
        executor.close()
    if line is not None:
        line.finish()
    if args.plot is not None:
        draw(result, sweep, args)
    out.write(format_result(result, args.out, executor, args.plot) + "\n")
    return EXIT_OK


def draw(result: SweepResult, sweep: Sweep, args: argparse.Namespace) -> None:
    from canbench.tools.sweep.plot import default_success_field, plot_sweep

    success = args.success or default_success_field(result.rows)
    plot_sweep(result.rows, sweep.space.names, args.plot, success=success, metric=args.metric)


def format_result(
    result: SweepResult, out: Path, executor: Executor, plot: Path | None = None
) -> str:
    state = result.progress
    statuses: dict[str, int] = {}
    for row in result.rows:
        statuses[row["status"]] = statuses.get(row["status"], 0) + 1
    counts = ", ".join(f"{n} {status}" for status, n in sorted(statuses.items()))
    wall_s = time.perf_counter() - state.started_at
    lines = [
        ("trials", f"{state.total} ({counts})"),
        ("this run", f"{state.finished} trials, {state.skipped} already in the journal"),
        ("wall time", f"{wall_s:.1f} s, {state.rate_per_s():.2f} trials/s"),
        ("executor", f"{executor.name}, {executor.workers} workers"),
        ("journal", str(result.journal)),
    ]
    lines += [("table", str(path)) for path in result.tables]
    if any(row.get("failed_log") for row in result.rows):
        lines.append(("failed logs", str(failed_logs_folder(out))))
    if plot is not None:
        lines.append(("plot", str(plot)))
    width = max(len(key) for key, _ in lines)
    return "\n".join(f"{key:<{width}}  {value}" for key, value in lines)


class ProgressLine:
    """`  37/200 done  2 failed  2 running  1.9 trials/s  ETA 1m24s` rewritten in place."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self._last = -math.inf
        self._shown = False

    def __call__(self, state: Progress) -> None:
        now = time.perf_counter()
        left = state.total - state.skipped - state.finished
        if now - self._last < PROGRESS_INTERVAL_S and left > 0:
            return
        self._last = now
        eta = state.eta_s()
        self.stream.write(
            f"\r{state.skipped + state.done:>5}/{state.total} done  {state.failed} failed  "
            f"{len(state.running)} running  {state.rate_per_s():.2f} trials/s  "
            f"ETA {_duration(eta)}   "
        )
        self.stream.flush()
        self._shown = True

    def finish(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    minutes, secs = divmod(int(seconds + 0.5), 60)
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


# -- canbench run --from-sweep FILE --trial N -------------------------------------------------
def add_from_sweep_options(run: argparse.ArgumentParser) -> None:
    run.add_argument("--from-sweep", type=Path, metavar="FILE",
                     help="take parameters, seed and duration from a sweep's trial")  # fmt: skip
    run.add_argument("--trial", type=int, metavar="N", help="the trial of --from-sweep")


def apply_from_sweep(args: argparse.Namespace) -> None:
    """Fill the run's scenario parameters, seed and duration from the trial's row."""
    if args.from_sweep is None:
        if args.trial is not None:
            raise SweepError("--trial needs --from-sweep FILE")
        return
    if args.trial is None:
        raise SweepError("--from-sweep needs --trial N")
    if args.params or args.seed is not None or args.duration is not None:
        raise SweepError(
            "--from-sweep sets the parameters, seed and duration: drop --set/--seed/--duration"
        )
    row = trial_row(args.from_sweep, args.trial)
    if row["scenario"] != args.scenario:
        raise SweepError(
            f"trial {args.trial} ran scenario {row['scenario']!r}, not {args.scenario!r}"
        )
    args.params = [
        (key[len("param.") :], value) for key, value in row.items() if key.startswith("param.")
    ]
    args.seed = int(row["seed"])
    args.duration = None if row["duration_s"] is None else float(row["duration_s"])

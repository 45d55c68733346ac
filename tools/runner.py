"""Run a scenario: advance the clock, log the primary wire, write the summary, survive Ctrl-C.

The run goes in slices of virtual time so that a progress line, an early finish and a stop
request (SIGINT, SIGTERM) are noticed promptly; whatever ends the run, the log is closed and the
summary written, with `"interrupted": true` when a signal ended it. The signal handlers stay
installed until the last output is on disk: a second signal during shutdown is noted, not
obeyed, so it cannot cut the log or the summary short. Outputs are checked before the world is
built and written whole or not at all (`output_paths`, `output_files`).
"""

from __future__ import annotations

import json
import math
import signal
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from canbench.busdrivers.registry import use_world
from canbench.plant.can.stats import BusStatistics, node_errors
from canbench.plant.kernel import NS_PER_S
from canbench.plant.realtime import RealtimePacer
from canbench.plant.world import World
from canbench.tools.build_info import core_build
from canbench.tools.faults import FaultSpec, apply_faults, parse_faults
from canbench.tools.output_files import atomic_output
from canbench.tools.output_paths import check_outputs
from canbench.tools.recorder import WireRecorder
from canbench.tools.scenario import Scenario, ScenarioError, check_duration
from canbench.tools.scenarios import load_scenario

SLICE_S = 0.05
#: `RunOptions.driver`: (world, end_ns, after_slice, stopped)
Driver = Callable[[World, int, Callable[[], bool], Callable[[], bool]], None]


@dataclass
class RunOptions:
    scenario: str
    duration_s: float | None = None
    seed: int = 0
    params: Mapping[str, Any] = field(default_factory=dict)
    log_path: Path | None = None
    summary_path: Path | None = None
    plot_path: Path | None = None
    realtime_rate: float | None = None
    #: fault specifications as given on the command line (`--fault`), applied after assembly
    faults: tuple[str, ...] = ()
    stop_when_finished: bool = True
    #: called with the assembled scenario before the clock starts (the CLI's `--bridge`); each
    #: may return a closer, called when the run ends, before the log is closed
    attachments: tuple[Callable[[Scenario], Callable[[], None] | None], ...] = ()
    #: False where the caller owns the signals or runs off the main thread (a sweep's trials)
    handle_signals: bool = True
    #: the process exits after the run (the command line): a signal's stop ignores later ones
    signals_end_process: bool = False
    #: drives virtual time instead of the runner's slices (`canbench serve`: as far as its
    #: clients grant): called with the world, the end instant, `after_slice` (True: stop, the
    #: scenario finished) and `stopped` (True: a signal came)
    driver: Driver | None = None


ProgressCallback = Callable[[float, float, float], None]  # sim_s, duration_s, wall_s


@contextmanager
def stop_on_signals(world: World, *, then_ignore: bool = False) -> Iterator[dict[str, str]]:
    """SIGINT and SIGTERM ask the kernel to stop after its current event; the first signal
    names the stop (`received["signal"]`), later ones change nothing. With `then_ignore` (a
    process about to exit, such as the command line), signals stay ignored after a stop, so a
    second one cannot kill the process on its way out and change its exit code."""
    received: dict[str, str] = {}

    def handler(signum: int, _frame: object) -> None:
        received.setdefault("signal", signal.Signals(signum).name)
        world.kernel.request_stop()
        if world.pacer is not None:
            world.pacer.stop()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for signum, old in previous.items():
            signal.signal(signum, signal.SIG_IGN if received and then_ignore else old)


def run_scenario(options: RunOptions, progress: ProgressCallback | None = None) -> dict[str, Any]:
    """Assemble and run a scenario; returns the summary (also written if asked for)."""
    scenario_class = load_scenario(options.scenario)
    duration_s = check_duration(options.duration_s or scenario_class.default_duration_s)
    rate = options.realtime_rate
    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise ScenarioError(f"real-time rate must be a positive number, got {rate}")
    scenario_class.resolve(options.params)  # every parameter checked before anything is built
    faults = parse_faults(options.faults)  # so is every fault spec
    check_outputs(output_roles(options))  # OutputPathError before any simulated time
    world = World(seed=options.seed)
    if options.handle_signals:
        signals = stop_on_signals(world, then_ignore=options.signals_end_process)
    else:
        signals = nullcontext({})
    with use_world(world), signals as received:
        run = _run(world, scenario_class, options, duration_s, faults, progress, received)
        summary, scenario = run
        if options.plot_path is not None:
            with atomic_output(options.plot_path) as partial:
                scenario.plot(partial)
        summary["signal"] = received.get("signal")  # also one that came during shutdown
        summary["interrupted"] = bool(received)
        if options.summary_path is not None:
            write_summary(options.summary_path, summary)
    return summary


def output_roles(options: RunOptions) -> dict[str, Path | None]:
    """The run's output files by role, as `check_outputs` takes them."""
    return {"log": options.log_path, "summary": options.summary_path, "plot": options.plot_path}


def _run(
    world: World,
    scenario_class: type[Scenario],
    options: RunOptions,
    duration_s: float,
    faults: tuple[FaultSpec, ...],
    progress: ProgressCallback | None,
    received: dict[str, str],
) -> tuple[dict[str, Any], Scenario]:
    """Assemble, run, summarise and close; the log is complete on disk when this returns."""
    with ExitStack() as cleanup:  # closes in reverse order, whatever ends the run
        scenario = scenario_class(world, options.params)
        cleanup.callback(scenario.close)
        injector = apply_faults(scenario, faults)
        for attach in options.attachments:
            if (close := attach(scenario)) is not None:
                cleanup.callback(close)
        stats = BusStatistics.attach(scenario.primary_wire)
        recorder = None
        if options.log_path:
            recorder = WireRecorder(scenario.primary_wire, options.log_path)
            cleanup.callback(recorder.close)  # a full disk shows here at the latest
        wall_start = time.perf_counter()
        try:
            _advance(world, scenario, duration_s, options, progress, wall_start, received)
        finally:
            wall_s = time.perf_counter() - wall_start
        # the scenario reports while its nodes still run; closing comes after
        summary = _summary(scenario, world, stats, recorder, wall_s, received)
        summary["faults"] = injector.summary()
    if recorder is not None:
        summary["bus"]["logged_frames"] = recorder.frames_written  # final, after the flush
    return summary, scenario


def _advance(
    world: World,
    scenario: Scenario,
    duration_s: float,
    options: RunOptions,
    progress: ProgressCallback | None,
    wall_start: float,
    received: dict[str, str],
) -> None:
    kernel = world.kernel
    end_ns = kernel.now_ns + round(duration_s * NS_PER_S)

    def after_slice() -> bool:
        if progress is not None:
            progress(kernel.now_s, duration_s, time.perf_counter() - wall_start)
        return options.stop_when_finished and scenario.finished()

    if received:  # a signal during assembly: nothing to run
        return
    if options.driver is not None:
        options.driver(world, end_ns, after_slice, lambda: bool(received))
        return
    if options.realtime_rate is not None:
        pacer = world.pacer = RealtimePacer(kernel, options.realtime_rate, slice_s=SLICE_S / 10)

        def on_slice() -> None:
            if after_slice():
                pacer.stop()

        pacer.on_slice = on_slice
        pacer.run_for(duration_s)
        return
    slice_ns = round(SLICE_S * NS_PER_S)
    while kernel.now_ns < end_ns and not received:
        kernel.run_until_ns(min(kernel.now_ns + slice_ns, end_ns))
        if after_slice():
            break


def _summary(
    scenario: Scenario,
    world: World,
    stats: BusStatistics,
    recorder: WireRecorder | None,
    wall_s: float,
    received: dict[str, str],
) -> dict[str, Any]:
    sim_s = world.kernel.now_s
    bus = stats.as_dict(world.kernel.now_ns)
    bus["bitrate_bps"] = scenario.primary_wire.bitrate_bps
    bus["wire_frames"] = scenario.primary_wire.frames
    bus["nodes"] = {
        name: node_errors(wire, world.kernel.now_ns) for name, wire in world.wires.items()
    }
    if recorder is not None:
        bus["logged_frames"] = recorder.frames_written
        bus["log"] = str(recorder.path)
    return {
        "scenario": scenario.name,
        "seed": world.kernel.seed,
        "params": scenario.params,
        "sim_s": round(sim_s, 9),
        "wall_s": round(wall_s, 3),
        "real_time_factor": round(sim_s / wall_s, 2) if wall_s > 0 else None,
        "core": core_build(),
        "interrupted": bool(received),
        "signal": received.get("signal"),
        "bus": bus,
        "realtime": _pacing(world),
        "result": scenario.result(),
    }


def _pacing(world: World) -> dict[str, Any] | None:
    report = world.pacer.report if world.pacer is not None else None
    if report is None:
        return None
    achieved = report.achieved_rate
    return {
        "target_rate": report.target_rate,
        "achieved_rate": round(achieved, 3) if math.isfinite(achieved) else None,
        "max_lateness_s": round(report.max_lateness_s, 6),
        "late_slices": report.late_slices,
        "slices": report.slices,
    }


def write_summary(path: Path, summary: Mapping[str, Any]) -> None:
    """The summary as JSON, whole or not at all (written beside `path`, then renamed)."""
    try:
        text = json.dumps(strict_json(summary), indent=2, sort_keys=False, allow_nan=False)
        with atomic_output(path) as partial:
            partial.write_text(text + "\n")
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write summary {path}: {exc.strerror}") from exc


def strict_json(value: Any) -> Any:
    """The summary with every non-finite float as null: strict JSON has no NaN or Infinity."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: strict_json(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [strict_json(item) for item in value]
    return value

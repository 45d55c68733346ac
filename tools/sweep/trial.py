"""One trial on a worker: run the scenario, return a flat row; never raise.

The worker gets only a `Trial` (parameters and seed) and imports canbench itself. A trial that
raises becomes a row with `status` "error" and the exception's line; one that overruns its
wall-clock budget is stopped cooperatively at the next slice of virtual time (the runner calls
back between slices) and becomes "timeout". Code that hangs between slices is not reached by
that check: the executors restart the worker as a backstop (`HangWatchdog` on Dask workers, a
kill from the parent in the local pool). The trial's log is written to a scratch file and
returned with a failed row, so failures keep their logs wherever the worker ran.
"""

from __future__ import annotations

import os
import socket
import tempfile
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canbench.tools.runner import ProgressCallback, RunOptions, run_scenario
from canbench.tools.sweep.definition import Trial
from canbench.tools.sweep.versions import build_identity, mismatch

LOG_SUFFIX = ".log"  # candump text, what `canbench run --log x.log` writes
EXIT_HUNG = 70  # a worker the watchdog ended: the pool or the nanny replaces it
#: a process has one active simulated world (busdrivers.registry): trials in a worker with
#: several threads take turns
_ONE_AT_A_TIME = threading.Lock()


class TrialTimeout(Exception):
    """The trial's wall-clock budget ran out (raised from the runner's per-slice callback)."""


@dataclass
class TrialOutcome:
    row: dict[str, Any]
    #: the trial's log when it failed (bytes of a candump .log), else None
    failed_log: bytes | None = None


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def base_row(trial: Trial) -> dict[str, Any]:
    """The fields every row has, whatever happened: what the trial is."""
    row: dict[str, Any] = {
        "trial": trial.trial,
        "scenario": trial.scenario,
        "seed": trial.seed,
        "duration_s": trial.duration_s,
    }
    row.update({f"param.{name}": value for name, value in trial.params.items()})
    return row


def failure_row(trial: Trial, status: str, error: str) -> dict[str, Any]:
    """A row for a trial that did not finish; also made by executors for a dead worker."""
    return {**base_row(trial), "status": status, "error": error}


def run_trial(
    trial: Trial, expected: Mapping[str, str] | None = None, hang_exit_s: float | None = None
) -> TrialOutcome:
    """Run one trial; `expected` is the sweep's build identity, `hang_exit_s` arms a watchdog."""
    identity = build_identity()
    refused = mismatch(dict(expected), identity) if expected is not None else None
    if refused is not None:
        row = failure_row(trial, "refused", refused)
        return TrialOutcome({**row, **identity, "worker": worker_name()})
    with _ONE_AT_A_TIME, tempfile.TemporaryDirectory(prefix="canbench-trial-") as scratch:
        log_path = Path(scratch, f"trial-{trial.trial}{LOG_SUFFIX}")
        with HangWatchdog(hang_exit_s):
            outcome = _run(trial, log_path)
    outcome.row.update(identity)
    outcome.row["worker"] = worker_name()
    return outcome


def _run(trial: Trial, log_path: Path) -> TrialOutcome:
    wall_start = time.perf_counter()
    options = RunOptions(
        scenario=trial.scenario,
        duration_s=trial.duration_s,
        seed=trial.seed,
        params=trial.params,
        log_path=log_path,
        handle_signals=False,
    )
    try:
        summary = run_scenario(options, _budget(trial.timeout_s, wall_start))
    except TrialTimeout as exc:
        return _failed(trial, "timeout", str(exc), log_path, wall_start)
    except Exception as exc:  # any failure of the bench is a row, never a lost trial
        return _failed(trial, "error", f"{type(exc).__name__}: {exc}", log_path, wall_start)
    row = {**base_row(trial), "status": "ok", "error": None}
    row.update(summary_fields(summary))
    row["wall_s"] = round(time.perf_counter() - wall_start, 3)  # assembly included
    return TrialOutcome(row)


def _budget(timeout_s: float | None, wall_start: float) -> ProgressCallback | None:
    if timeout_s is None:
        return None

    def check(sim_s: float, duration_s: float, wall_s: float) -> None:
        elapsed_s = time.perf_counter() - wall_start
        if elapsed_s > timeout_s:
            raise TrialTimeout(
                f"wall-clock budget of {timeout_s:g} s spent at {sim_s:.2f} s of virtual time"
            )

    return check


def _failed(
    trial: Trial, status: str, error: str, log_path: Path, wall_start: float
) -> TrialOutcome:
    first_line = error.strip().splitlines()[0] if error.strip() else status
    row = failure_row(trial, status, first_line)
    row["wall_s"] = round(time.perf_counter() - wall_start, 3)
    log = log_path.read_bytes() if log_path.is_file() else None
    return TrialOutcome(row, log)


def summary_fields(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The summary's outcome as flat columns: `result.*` (nested dicts joined by dots), the bus's
    frame counts, virtual time and the real-time factor."""
    bus = summary["bus"]
    fields: dict[str, Any] = {
        "sim_s": summary["sim_s"],
        "real_time_factor": summary["real_time_factor"],
        "bus.frames": bus["frames"],
        "bus.error_frames": bus["error_frames"],
    }
    fields.update(flatten(summary.get("result") or {}, "result."))
    return fields


def flatten(values: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


class HangWatchdog:
    """Ends the process if a trial outlives `exit_after_s`: the backstop on a Dask worker, whose
    nanny starts a fresh worker and whose scheduler gives the task to another (and counts it
    towards its allowed failures). None: disarmed."""

    def __init__(self, exit_after_s: float | None) -> None:
        self.exit_after_s = exit_after_s
        self._timer: threading.Timer | None = None

    def __enter__(self) -> HangWatchdog:
        if self.exit_after_s is not None:
            self._timer = threading.Timer(self.exit_after_s, os._exit, (EXIT_HUNG,))
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._timer is not None:
            self._timer.cancel()

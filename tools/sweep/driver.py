"""Run a sweep: make its trials, skip those the journal has (on resume), hand the rest to an
executor, journal each row as it comes, keep failed trials' logs, write the tables at the end.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from canbench.tools.sweep.definition import Sweep, Trial
from canbench.tools.sweep.executors import Executor
from canbench.tools.sweep.journal import (
    Journal,
    JournalError,
    failed_logs_folder,
    journal_path,
    read_journal,
    write_csv,
    write_parquet,
)
from canbench.tools.sweep.trial import TrialOutcome
from canbench.tools.sweep.versions import build_identity

OK = "ok"


@dataclass
class Progress:
    """What the progress line shows: counts so far and the wall clock since the start."""

    total: int
    skipped: int = 0
    done: int = 0
    failed: int = 0
    running: set[int] = field(default_factory=set)
    started_at: float = field(default_factory=time.perf_counter)

    @property
    def finished(self) -> int:
        return self.done + self.failed

    def rate_per_s(self) -> float:
        elapsed_s = time.perf_counter() - self.started_at
        return self.finished / elapsed_s if elapsed_s > 0 else 0.0

    def eta_s(self) -> float | None:
        rate = self.rate_per_s()
        left = self.total - self.skipped - self.finished
        return left / rate if rate > 0 else None


ProgressCallback = Callable[[Progress], None]


@dataclass
class SweepResult:
    journal: Path
    rows: list[dict[str, Any]]
    progress: Progress
    tables: list[Path]


def check_output(out: Path, resume: bool = False) -> None:
    """Fail before any trial (or any worker) on an output that cannot be written, a journal
    that would be overwritten, or one to resume that is not there."""
    journal = journal_path(out)
    if resume and not journal.is_file():
        raise JournalError(f"nothing to resume: no journal {journal}")
    if not resume and journal.exists():
        raise JournalError(f"{journal} exists: use --resume to continue it, or another --out")
    if not out.resolve().parent.is_dir():
        raise JournalError(f"cannot write {out}: no folder {out.resolve().parent}")
    if out.suffix.lower() == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise JournalError(
                "Parquet output needs pyarrow: pip install 'canbench[cluster]', or --out FILE.csv"
            ) from None


def run_sweep(
    sweep: Sweep,
    executor: Executor,
    out: Path,
    *,
    resume: bool = False,
    progress: ProgressCallback | None = None,
) -> SweepResult:
    check_output(out, resume)
    trials = sweep.trials()  # bad names and values fail here, before the journal is made
    build = build_identity()
    path = journal_path(out)
    if resume:
        journal, rows = Journal.resume(path, sweep.as_dict(), build)
    else:
        journal, rows = Journal.create(path, sweep.as_dict(), build), []
    have = {row["trial"] for row in rows}
    todo = [trial for trial in trials if trial.trial not in have]
    state = Progress(total=len(trials), skipped=len(trials) - len(todo))
    logs = failed_logs_folder(out)

    def started(trial: Trial) -> None:
        state.running.add(trial.trial)
        if progress is not None:
            progress(state)

    def finished(outcome: TrialOutcome) -> None:
        row = outcome.row
        state.running.discard(row["trial"])
        if row["status"] == OK:
            state.done += 1
        else:
            state.failed += 1
            if outcome.failed_log is not None:
                row["failed_log"] = str(_keep_log(logs, row["trial"], outcome.failed_log))
        journal.append(row)
        if progress is not None:
            progress(state)

    try:
        executor.run(todo, build, started, finished)
    finally:
        journal.close()
    rows = read_journal(path)[1]
    return SweepResult(path, rows, state, write_tables(out, rows))


def _keep_log(folder: Path, trial: int, log: bytes) -> Path:
    folder.mkdir(exist_ok=True)
    path = folder / f"trial-{trial}.log"
    path.write_bytes(log)
    return path


def write_tables(out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """The CSV or Parquet file `out` names, from the journal's rows in trial order."""
    ordered = sorted(rows, key=lambda row: row["trial"])
    suffix = out.suffix.lower()
    if suffix == ".csv":
        write_csv(ordered, out)
    elif suffix == ".parquet":
        write_parquet(ordered, out)
    else:
        return []
    return [out]

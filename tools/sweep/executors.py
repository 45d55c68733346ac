"""Where trials run: `serial` (this process, for debugging) and `local` (a pool of worker
processes, one per core, the default). The Dask executor lives in `dask_executor.py`.

Every executor takes the trials and two callbacks, `started(trial)` and `finished(outcome)`, and
returns when each trial has a row. The local pool is a small one of its own rather than
`concurrent.futures.ProcessPoolExecutor`, because the sweep must know which trial a dead worker
was running (to retry that one, not every pending one) and must be able to end a worker stuck
in a trial, which a process pool cannot cancel.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from canbench.tools.sweep.definition import Trial
from canbench.tools.sweep.trial import TrialOutcome, failure_row, run_trial

Started = Callable[[Trial], None]
Finished = Callable[[TrialOutcome], None]
#: the backstop kills a worker this long after its trial's budget ran out: the cooperative
#: check comes at the next slice of virtual time, which on a slow bench may take a moment
BACKSTOP_GRACE_S = 5.0
READY = "ready"  # a worker's first message
#: what the fork server imports once for every worker: the trial and the heaviest bench
PRELOAD = ("canbench.tools.sweep.trial", "canbench.tools.benches.gripper")
DEFAULT_RETRIES = 1  # a trial whose worker died runs once more, on a fresh worker


class ExecutorError(ValueError):
    """Workers that cannot start, a scheduler that cannot be reached: one line, exit 2."""


class Executor:
    """Runs trials; `workers` is how many run at once."""

    name = "executor"
    workers = 1

    def run(
        self,
        trials: Sequence[Trial],
        expected: Mapping[str, str],
        started: Started,
        finished: Finished,
    ) -> None:
        raise NotImplementedError

    def close(self) -> None:
        return None

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SerialExecutor(Executor):
    """One trial after another in this process: tracebacks and debuggers work; a trial that
    hangs outside the simulation's slices is not stopped."""

    name = "serial"

    def run(
        self,
        trials: Sequence[Trial],
        expected: Mapping[str, str],
        started: Started,
        finished: Finished,
    ) -> None:
        for trial in trials:
            started(trial)
            finished(run_trial(trial, expected))


@dataclass
class _Slot:
    """One worker process, its pipe, and the trial it runs (None: idle). A worker takes trials
    once it says it is ready (imports done), so its start-up does not eat a trial's budget."""

    process: Any
    conn: Connection
    ready: bool = False
    trial: Trial | None = None
    deadline: float = float("inf")


class LocalExecutor(Executor):
    """A pool of `workers` processes (default: one per core), kept from one `run` to the next
    until `close`. Workers fork from a server process that imported the trial's code once
    (multiprocessing's forkserver), so starting or replacing one costs no imports, and none
    inherits this process's threads; each takes this process's `sys.path`."""

    name = "local"

    def __init__(
        self,
        workers: int | None = None,
        retries: int = DEFAULT_RETRIES,
        backstop_grace_s: float = BACKSTOP_GRACE_S,
    ) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.retries = retries
        self.backstop_grace_s = backstop_grace_s
        self._context = multiprocessing.get_context("forkserver")
        self._slots: list[_Slot] = []

    def run(
        self,
        trials: Sequence[Trial],
        expected: Mapping[str, str],
        started: Started,
        finished: Finished,
    ) -> None:
        pending = deque(trials)
        attempts: dict[int, int] = {}
        scenario = trials[0].scenario if trials else None
        try:
            while len(self._slots) < min(self.workers, len(pending)):
                self._slots.append(self._spawn(scenario))
            while pending or self._busy():
                for slot in self._slots:
                    if slot.ready and slot.trial is None and pending:
                        trial = pending.popleft()
                        self._assign(slot, trial, expected)
                        started(trial)
                self._wait(pending, attempts, finished, scenario)
        except BaseException:  # Ctrl-C, a worker that cannot start: no worker outlives it
            self.close()
            raise

    def _busy(self) -> list[_Slot]:
        return [slot for slot in self._slots if slot.trial is not None]

    def _spawn(self, scenario: str | None) -> _Slot:
        self._context.set_forkserver_preload(list(PRELOAD))  # used when the server starts
        parent, child = self._context.Pipe()
        process = self._context.Process(
            target=_worker_main,
            args=(child, scenario, list(sys.path)),
            name="canbench-sweep-worker",
            daemon=True,
        )
        process.start()
        child.close()
        return _Slot(process, parent)

    def _assign(self, slot: _Slot, trial: Trial, expected: Mapping[str, str]) -> None:
        slot.trial = trial
        budget = trial.timeout_s
        slot.deadline = (
            float("inf") if budget is None else time.monotonic() + budget + self.backstop_grace_s
        )
        slot.conn.send((trial, dict(expected)))

    def _wait(
        self,
        pending: deque[Trial],
        attempts: dict[int, int],
        finished: Finished,
        scenario: str | None,
    ) -> None:
        watched = [s for s in self._slots if s.trial is not None or not s.ready]
        deadline = min((s.deadline for s in watched), default=float("inf"))
        timeout = max(0.0, deadline - time.monotonic())
        ready = wait(
            [s.conn for s in watched] + [s.process.sentinel for s in watched],
            timeout=None if timeout == float("inf") else timeout,
        )
        for index, slot in enumerate(self._slots):
            trial = slot.trial
            if not slot.ready:
                self._starting(slot, ready)
                continue
            if trial is None:
                continue
            if slot.conn in ready:
                try:
                    outcome = slot.conn.recv()
                except (EOFError, OSError):
                    outcome = None
                if outcome is not None:
                    slot.trial = None
                    finished(outcome)
                    continue
            if slot.conn in ready or slot.process.sentinel in ready:
                self._replace(index, scenario)
                attempts[trial.trial] = attempts.get(trial.trial, 0) + 1
                if attempts[trial.trial] <= self.retries:
                    pending.appendleft(trial)
                else:
                    code = slot.process.exitcode
                    why = f"worker died (exit code {code}) on each of {attempts[trial.trial]} tries"
                    finished(TrialOutcome(failure_row(trial, "died", why)))
            elif time.monotonic() >= slot.deadline:
                self._replace(index, scenario)
                why = (
                    f"wall-clock budget of {trial.timeout_s:g} s spent and the trial did not stop:"
                    " worker restarted"
                )
                finished(TrialOutcome(failure_row(trial, "timeout", why)))

    def _starting(self, slot: _Slot, ready: list[Any]) -> None:
        if slot.conn in ready:
            with contextlib.suppress(EOFError, OSError):
                slot.ready = slot.conn.recv() == READY
        if not slot.ready and (slot.conn in ready or slot.process.sentinel in ready):
            slot.process.join()
            raise ExecutorError(
                f"a sweep worker failed to start (exit code {slot.process.exitcode})"
            )

    def _replace(self, index: int, scenario: str | None) -> None:
        _end(self._slots[index])
        self._slots[index] = self._spawn(scenario)

    def close(self) -> None:
        for slot in self._slots:
            if slot.trial is None:
                with contextlib.suppress(OSError):
                    slot.conn.send(None)  # asks an idle worker to leave
        for slot in self._slots:
            slot.process.join(timeout=1.0 if slot.trial is None else 0.0)
            _end(slot)
        self._slots = []


def _end(slot: _Slot) -> None:
    if slot.process.is_alive():
        slot.process.kill()
    slot.process.join()
    slot.conn.close()


def _worker_main(conn: Connection, scenario: str | None, path: list[str]) -> None:
    """A worker: its own process group, so a Ctrl-C at the terminal reaches only the sweep
    (which ends the workers itself); imports the scenario once, then runs what it is sent."""
    sys.path[:] = path
    os.setpgrp()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if scenario is not None:
        from canbench.tools.scenarios import load_scenario

        with contextlib.suppress(Exception):  # the trial reports it, as a row
            load_scenario(scenario)
    conn.send(READY)
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        trial, expected = task
        conn.send(run_trial(trial, expected))


EXECUTORS = ("serial", "local", "dask")

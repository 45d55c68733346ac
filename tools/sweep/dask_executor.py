"""The Dask executor: trials in batches as tasks of a `distributed.Client`, on a `LocalCluster`
started here (`--executor dask`) or on a running scheduler (`--executor dask://HOST:PORT`,
started with the ordinary `dask scheduler` and `dask worker ... --nthreads 1` commands).

A task ships a batch of `Trial`s (`batches.py`: guided sizes, or `--batch N`) and returns their
`TrialOutcome`s. While it runs, the worker tells the client of each trial's start and each
finished row as Dask events (`Worker.log_event`, fire-and-forget on the worker's stream to the
scheduler, forwarded to this client's subscription), so rows reach the journal one per trial as
they finish, not a batch at a time. A batch ends early at a trial that failed with a log: the
log comes back as the task's result (a trial's log can be megabytes, which the scheduler's event
log should not hold) and the rest of the batch goes out again as a new one. The result also
brings every row of its batch, so an event that did not arrive loses nothing; each trial id is
journalled once, whichever copy comes first.

A worker's death is this client's to handle, as in the local pool: the cluster started here lets
no task be retried by the scheduler (`allowed-failures` 0); the trials of the dead worker's batch
that have a row keep it, the one it had started last (per the events) counts a try, and the rest
go back in a new batch. A trial that dies on each of `1 + retries` tries becomes a "died" row. A
scheduler started elsewhere retries a whole batch itself first (its own `allowed-failures`): rows
of the batch's earlier trials then come twice and the copy is dropped. A trial that hangs beyond
its budget is ended by `HangWatchdog`, which ends the worker process; its nanny starts a fresh
one.

Workers must run the sweep's version and commit: they are checked when the client connects (and
each trial checks again, for workers that join later).

dask:// connections are plain TCP, unencrypted and unauthenticated: use them on a trusted
network or through an SSH tunnel.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import queue
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import dask
import distributed

from canbench.tools.scenarios import load_scenario
from canbench.tools.sweep.batches import split
from canbench.tools.sweep.definition import Trial
from canbench.tools.sweep.executors import (
    BACKSTOP_GRACE_S,
    DEFAULT_RETRIES,
    Executor,
    ExecutorError,
    Finished,
    Started,
)
from canbench.tools.sweep.trial import TrialOutcome, failure_row, run_trial
from canbench.tools.sweep.versions import build_identity, mismatch

CONNECT_TIMEOUT_S = 10.0
#: the Dask event topic of trial starts and rows; every message carries its run's token
TOPIC = "canbench-sweep"
STARTED, FINISHED, BATCH = "started", "finished", "batch"
#: how often the client's wait wakes (so Ctrl-C is seen while nothing arrives)
POLL_S = 0.5
#: a dead worker's batch with no trial known to have started is sent again without blaming one
#: (it was waiting behind the batch that died); after this many times its first trial is blamed,
#: so a trial that kills its worker before its start event leaves cannot loop forever
BLIND_REQUEUES = 3


class DaskExecutor(Executor):
    name = "dask"

    def __init__(
        self,
        address: str | None = None,
        workers: int | None = None,
        backstop_grace_s: float = BACKSTOP_GRACE_S,
        batch: int | None = None,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        self.backstop_grace_s = backstop_grace_s
        self.batch = batch
        self.retries = retries
        self.cluster: Any = None
        if address is None:
            self.cluster = _local_cluster(workers or os.cpu_count() or 1)
            self.client = distributed.Client(self.cluster)
        else:
            self.client = _connect(address)
        try:
            self.workers = self.check_workers(build_identity())
        except Exception:
            self.close()
            raise

    def check_workers(self, own: Mapping[str, str]) -> int:
        """How many workers there are, each running `own`'s version and commit (or an error)."""
        try:
            self.client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except TimeoutError:
            raise ExecutorError(
                f"the Dask scheduler has no workers (waited {CONNECT_TIMEOUT_S:g} s)"
            ) from None
        identities = self.client.run(build_identity)
        for worker, identity in identities.items():
            if (why := mismatch(dict(own), identity)) is not None:
                raise ExecutorError(f"Dask worker {worker} refused: {why}")
        return len(identities)

    def run(
        self,
        trials: Sequence[Trial],
        expected: Mapping[str, str],
        started: Started,
        finished: Finished,
    ) -> None:
        if not trials:
            return
        self.client.run(load_scenario, trials[0].scenario)  # imports off the trials' clocks
        _BatchRun(self, expected, started, finished).run(trials)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None


class _BatchRun:
    """One `run`: the batches in flight, the trials with a row, who started when, and tries."""

    def __init__(
        self,
        executor: DaskExecutor,
        expected: Mapping[str, str],
        started: Started,
        finished: Finished,
    ) -> None:
        self.executor = executor
        self.client = executor.client
        self.expected = dict(expected)
        self.started = started
        self.finished = finished
        self.token = uuid.uuid4().hex[:8]
        self.inbox: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self.in_flight: dict[Any, list[Trial]] = {}
        self.trials: dict[int, Trial] = {}
        self.done: set[int] = set()
        self.start_order: dict[int, int] = {}  # trial -> when it last started (events' order)
        self.tries: dict[int, int] = {}
        self.blind: dict[int, int] = {}
        self._count = itertools.count()

    def run(self, trials: Sequence[Trial]) -> None:
        self.trials = {trial.trial: trial for trial in trials}
        self.client.subscribe_topic(TOPIC, self._on_event)
        try:
            for batch in split(trials, self.executor.workers, self.executor.batch):
                self._submit(batch)
            while self.in_flight:
                self._handle(self._next())
        finally:
            self.client.cancel(list(self.in_flight))
            self.client.unsubscribe_topic(TOPIC)

    def _on_event(self, event: tuple[float, Any]) -> None:
        """On the client's event loop: hands this run's messages to the sweep's thread."""
        message = event[1]
        if isinstance(message, (list, tuple)) and message and message[0] == self.token:
            self.inbox.put(tuple(message[1:]))

    def _submit(self, batch: list[Trial]) -> None:
        future = self.client.submit(
            run_batch, batch, self.expected, self.executor.backstop_grace_s, self.token,
            key=f"canbench-trials-{batch[0].trial}-{self.token}-{next(self._count)}", pure=False,
        )  # fmt: skip
        self.in_flight[future] = batch
        future.add_done_callback(lambda done: self.inbox.put((BATCH, done)))

    def _next(self) -> tuple[Any, ...]:
        while True:
            try:
                return self.inbox.get(timeout=POLL_S)
            except queue.Empty:
                continue

    def _handle(self, message: tuple[Any, ...]) -> None:
        kind = message[0]
        if kind == STARTED and message[1] not in self.done:
            self.start_order[message[1]] = next(self._count)
            self.started(self.trials[message[1]])
        elif kind == FINISHED:
            self._finish(TrialOutcome(message[2]))
        elif kind == BATCH and message[1] in self.in_flight:
            future = message[1]
            batch = self.in_flight.pop(future)
            if future.status == "finished":
                for outcome in future.result():
                    self._finish(outcome)
                self._resubmit([trial for trial in batch if trial.trial not in self.done])
            else:
                self._lost(batch, _error(future))

    def _finish(self, outcome: TrialOutcome) -> None:
        trial = outcome.row["trial"]
        if trial not in self.done:
            self.done.add(trial)
            self.finished(outcome)

    def _lost(self, batch: list[Trial], error: BaseException) -> None:
        """A batch that did not return: rows for what cannot run, the rest sent again."""
        left = [trial for trial in batch if trial.trial not in self.done]
        if not isinstance(error, distributed.KilledWorker):
            for trial in left:
                why = f"{type(error).__name__}: {error}"
                self._finish(TrialOutcome(failure_row(trial, "error", why)))
            return
        suspect = self._suspect(left)
        for trial in left:
            self.start_order.pop(trial.trial, None)  # a start of the next try is a new one
        if suspect is not None:
            self.tries[suspect.trial] = self.tries.get(suspect.trial, 0) + 1
            if self.tries[suspect.trial] > self.executor.retries:
                left.remove(suspect)
                self._finish(TrialOutcome(failure_row(suspect, "died", self._died(suspect))))
        self._resubmit(left)

    def _resubmit(self, left: list[Trial]) -> None:
        if left:
            self._submit(left)

    def _suspect(self, left: list[Trial]) -> Trial | None:
        """The trial the worker was running when it died: the last of `left` to start; if none
        is known to have started, none (the batch was waiting), unless that keeps happening."""
        running = [trial for trial in left if trial.trial in self.start_order]
        if running:
            return max(running, key=lambda trial: self.start_order[trial.trial])
        if not left:
            return None
        first = left[0].trial
        self.blind[first] = self.blind.get(first, 0) + 1
        return left[0] if self.blind[first] > BLIND_REQUEUES else None

    def _died(self, trial: Trial) -> str:
        why = f"its Dask worker died on each of {self.tries[trial.trial]} tries"
        if trial.timeout_s is not None:
            why += " (a trial far past its budget ends its worker)"
        return why


def _error(future: Any) -> BaseException:
    """Why a batch did not return (a future cancelled under it raises when asked)."""
    try:
        return future.exception()
    except (Exception, asyncio.CancelledError) as exc:
        return exc


def run_batch(
    trials: Sequence[Trial], expected: Mapping[str, str], backstop_grace_s: float, token: str
) -> list[TrialOutcome]:
    """A task on a worker: the batch's trials one after another, each with its own budget and
    watchdog, telling the client of each start and row as it goes; it returns early after a
    trial that failed with a log, which travels back as the result."""
    worker = distributed.get_worker()
    outcomes = []
    for trial in trials:
        _tell(worker, [token, STARTED, trial.trial])
        budget = trial.timeout_s
        hang_exit_s = None if budget is None else budget + backstop_grace_s
        outcome = run_trial(trial, expected, hang_exit_s)
        outcomes.append(outcome)
        if outcome.failed_log is not None:  # logs stay out of the scheduler's event log
            break
        _tell(worker, [token, FINISHED, trial.trial, outcome.row])
    return outcomes


def _tell(worker: Any, message: list[Any]) -> None:
    try:
        worker.log_event(TOPIC, message)
    except TypeError:  # a value msgpack cannot carry: the batch's result brings the row
        return


def _local_cluster(workers: int) -> Any:
    """One single-threaded worker process per core: a process has one simulated world at a
    time, and the GIL would serialise threads anyway. The scheduler retries nothing (a dead
    worker's trials are the client's to retry, one by one) and gives a worker one task at a
    time (saturation 1.0, not Dask's 1.1, which sends a 1-thread worker a second task to wait
    behind the first): a batch waiting on a busy worker is one an idle worker cannot take, which
    lengthens the sweep's tail. With no dashboard, the workers' statistical profiler and the
    system monitors feed nothing, and the event loops' 20 ms tick only times their stalls: off,
    5 s and 0.5 s cut the idle cluster's CPU from about 220 to 80 ms per second (scheduler and
    client, workers, nannies, on the cores the trials run on)."""
    config = {
        "distributed.scheduler.allowed-failures": 0,
        "distributed.scheduler.worker-saturation": 1.0,
        "distributed.worker.profile.enabled": False,
        "distributed.admin.system-monitor.interval": "5s",
        "distributed.admin.tick.interval": "500ms",
    }
    with dask.config.set(config):
        return distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
        )


def _connect(address: str) -> Any:
    try:
        # through the scheduler only, so one SSH tunnel to its port is enough
        return distributed.Client(
            f"tcp://{address}", timeout=CONNECT_TIMEOUT_S, direct_to_workers=False
        )
    except (OSError, TimeoutError) as exc:
        raise ExecutorError(f"cannot reach the Dask scheduler at {address}: {exc}") from None

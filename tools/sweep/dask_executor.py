"""The Dask executor: trials as tasks of a `distributed.Client`, on a `LocalCluster` started here
(`--executor dask`) or on a running scheduler (`--executor dask://HOST:PORT`, started with the
ordinary `dask scheduler` and `dask worker ... --nthreads 1` commands).

A task ships a `Trial` and returns a `TrialOutcome`; the workers import canbench themselves and
must run the sweep's version and commit: they are checked when the client connects (and each
trial checks again, for workers that join later). A worker's death is the scheduler's to handle:
it gives the task to another worker, and after `distributed.scheduler.allowed-failures` deaths
(here set to the local pool's retries for the cluster this starts) the trial becomes a "died"
row. A trial that hangs beyond its budget is ended by `HangWatchdog`, which ends the worker
process; its nanny starts a fresh one.

dask:// connections are plain TCP, unencrypted and unauthenticated: use them on a trusted
network or through an SSH tunnel.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import dask
import distributed

from canbench.tools.scenarios import load_scenario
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


class DaskExecutor(Executor):
    name = "dask"

    def __init__(
        self,
        address: str | None = None,
        workers: int | None = None,
        backstop_grace_s: float = BACKSTOP_GRACE_S,
    ) -> None:
        self.backstop_grace_s = backstop_grace_s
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
        token = uuid.uuid4().hex[:8]
        futures = {}
        for trial in trials:
            budget = trial.timeout_s
            hang_exit_s = None if budget is None else budget + self.backstop_grace_s
            future = self.client.submit(
                run_trial, trial, dict(expected), hang_exit_s,
                key=f"canbench-trial-{trial.trial}-{token}", pure=False,
            )  # fmt: skip
            futures[future] = trial
        # the scheduler does not say when a task starts: the first ones out are taken as running
        queue = list(trials)
        for trial in queue[: self.workers]:
            started(trial)
        next_start = self.workers
        try:
            for future in distributed.as_completed(futures):
                finished(_outcome(future, futures[future]))
                if next_start < len(queue):
                    started(queue[next_start])
                    next_start += 1
        finally:
            self.client.cancel(list(futures))

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None


def _outcome(future: Any, trial: Trial) -> TrialOutcome:
    if future.status == "finished":
        return future.result()
    error = future.exception()
    if isinstance(error, distributed.KilledWorker):
        why = f"Dask workers died running it: {error}"
        if trial.timeout_s is not None:
            why += " (a trial far past its budget ends its worker)"
        return TrialOutcome(failure_row(trial, "died", why))
    return TrialOutcome(failure_row(trial, "error", f"{type(error).__name__}: {error}"))


def _local_cluster(workers: int) -> Any:
    """One single-threaded worker process per core: a process has one simulated world at a
    time, and the GIL would serialise threads anyway."""
    with dask.config.set({"distributed.scheduler.allowed-failures": DEFAULT_RETRIES}):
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

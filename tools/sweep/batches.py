"""How trials are grouped into Dask tasks: guided batches, large first, single trials last.

A Dask task costs milliseconds of scheduler and worker bookkeeping (submission, state
transitions, the result's fetch), several per cent of a short trial's wall time on a 2-core
machine where the scheduler shares the cores with the workers. A batch of trials pays that once.
Batches that are too large leave a long tail: one worker still busy with a big batch while the
others are idle. Guided sizes (as OpenMP's `schedule(guided)`) do both: each batch takes a
`1 / (GUIDED_SHARE * workers)` share of the trials still left, so the first batches are large,
the sizes shrink as the sweep goes, and the last ones hold a single trial each. Rows still come
one per trial as each finishes (the executor streams them), so a batch's size changes only the
per-task cost, never what the journal holds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from canbench.tools.sweep.definition import Trial

#: each batch takes 1/(GUIDED_SHARE * workers) of what is left: every worker gets about
#: GUIDED_SHARE tasks per halving of the remaining work
GUIDED_SHARE = 2


def batch_sizes(count: int, workers: int, batch: int | None = None) -> list[int]:
    """Sizes of the batches `count` trials are split into: `batch` each (the last one short)
    when it is given, else guided."""
    sizes: list[int] = []
    left = count
    while left > 0:
        size = batch if batch is not None else math.ceil(left / (GUIDED_SHARE * max(1, workers)))
        sizes.append(min(size, left))
        left -= sizes[-1]
    return sizes


def split(trials: Sequence[Trial], workers: int, batch: int | None = None) -> list[list[Trial]]:
    """The trials in id order, cut into `batch_sizes` batches."""
    batches: list[list[Trial]] = []
    start = 0
    for size in batch_sizes(len(trials), workers, batch):
        batches.append(list(trials[start : start + size]))
        start += size
    return batches

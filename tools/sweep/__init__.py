"""Parameter sweeps of any bench: a scenario over a space of parameters and seeds, run on this
machine (`serial`, `local`) or a Dask cluster, one journalled row per trial.

    from canbench.tools.sweep import Grid, Range, Space, Sweep, LocalExecutor, run_sweep
    sweep = Sweep("gripper", Space(grids=(Grid("object", ("sphere", "cube")),)), seeds=(0, 1))
    result = run_sweep(sweep, LocalExecutor(), Path("out.jsonl"))
"""

from canbench.tools.sweep.definition import Sweep, Trial
from canbench.tools.sweep.driver import Progress, SweepResult, run_sweep
from canbench.tools.sweep.executors import Executor, LocalExecutor, SerialExecutor
from canbench.tools.sweep.space import Grid, Range, Sample, Space, parse_seeds

__all__ = [
    "Executor",
    "Grid",
    "LocalExecutor",
    "Progress",
    "Range",
    "Sample",
    "SerialExecutor",
    "Space",
    "Sweep",
    "SweepResult",
    "Trial",
    "parse_seeds",
    "run_sweep",
]

"""A bench that misbehaves on purpose, for the sweep's tests: the demo's two nodes, and at
`at_s` of virtual time the trouble asked for. Sweep workers import it by
`sweep_benches:TroubleScenario` (the tests put this folder on the workers' path).

- raise: an exception out of a kernel event
- block: the event never returns (wall-clock sleep), beyond any cooperative check
- die: the worker process exits
- die-once: exits only if `marker` does not exist yet, creating it first (a retried trial passes)

With `tally` a file, every run of a trial appends its `at_s` there as it starts: how often each
trial ran.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from canbench.tools.scenario import Parameter
from canbench.tools.scenarios.demo import DemoScenario

TROUBLES = ("none", "raise", "block", "die", "die-once")
BLOCK_S = 3600.0
EXIT_DIED = 3


class TroubleError(RuntimeError):
    pass


class TroubleScenario(DemoScenario):
    name = "sweep-trouble"
    description = "the demo, with a fault of the sweep's own at at_s"
    parameters = DemoScenario.parameters + (
        Parameter("trouble", "none", "what goes wrong", choices=TROUBLES),
        Parameter("at_s", 0.1, "virtual time it goes wrong", minimum=0.0, maximum=60.0),
        Parameter("marker", "", "file that makes die-once a one-off"),
        Parameter("tally", "", "file each run appends its at_s to"),
    )

    def __init__(self, world, params) -> None:
        super().__init__(world, params)
        if self.params["tally"]:
            with Path(self.params["tally"]).open("a", encoding="utf-8") as tally:
                tally.write(f"{self.params['at_s']!r}\n")
        if self.params["trouble"] != "none":
            world.kernel.call_later(self.params["at_s"], self._trouble)

    def _trouble(self) -> None:
        trouble = self.params["trouble"]
        if trouble == "raise":
            raise TroubleError(f"trouble at {self.world.kernel.now_s:.3f} s")
        if trouble == "block":
            time.sleep(BLOCK_S)
        if trouble == "die" or (trouble == "die-once" and not Path(self.params["marker"]).exists()):
            if trouble == "die-once":
                Path(self.params["marker"]).touch()
            os._exit(EXIT_DIED)

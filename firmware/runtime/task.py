"""A fixed-rate firmware task driven by the MCU's hardware timer.

Execution takes no simulated time for the Python that models it, so each task declares what it
would cost on the target (`cost_s`) and its budget (`budget_s`). An activation whose cost exceeds
the budget counts as a budget overrun; while a task is still "running" (its cost reaches past
the next activation) further activations are skipped and counted as missed, as a timer interrupt
that finds its handler still busy would.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable

from canbench.firmware.runtime.rounding import round_half_even
from canbench.plant.kernel import NS_PER_S, Kernel, PeriodicTask


class FirmwareTask(PeriodicTask):
    """The MCU timer's periodic task, with the cost accounting of the firmware it runs."""

    def __init__(
        self,
        kernel: Kernel,
        step: Callable[[], None],
        *,
        name: str,
        period_s: float,
        budget_s: float | None = None,
        cost_s: float = 0.0,
        offset_s: float = 0.0,
        drift_ppm: float = 0.0,
    ) -> None:
        budget_s = period_s if budget_s is None else budget_s
        if not 0 < budget_s <= period_s:
            raise ValueError(f"task {name!r}: budget must be in (0, period], got {budget_s} s")
        if cost_s < 0:
            raise ValueError(f"task {name!r}: cost must not be negative")
        self.budget_s = budget_s
        self._cost_s = cost_s
        self._extra_cost_s = 0.0
        self._update_cost()
        self.budget_overruns = 0
        self.missed_activations = 0
        self.activations = 0
        self._busy_until_ns = 0
        super().__init__(
            kernel,
            step,
            period_s=period_s,
            offset_s=offset_s,
            drift_ppm=drift_ppm,
            name=name,
        )

    @property
    def cost_s(self) -> float:
        return self._cost_s

    @cost_s.setter
    def cost_s(self, cost_s: float) -> None:
        self._cost_s = cost_s
        self._update_cost()

    @property
    def extra_cost_s(self) -> float:
        return self._extra_cost_s

    @extra_cost_s.setter
    def extra_cost_s(self, extra_cost_s: float) -> None:
        self._extra_cost_s = extra_cost_s
        self._update_cost()

    def _update_cost(self) -> None:
        """The per-activation figures, computed when the cost changes rather than every tick."""
        cost_s = self._cost_s + self._extra_cost_s
        self._cost_ns = round_half_even(cost_s * NS_PER_S)
        self._overruns_budget = cost_s > self.budget_s

    def _tick(self) -> None:
        now = self.kernel.now_ns
        if now < self._busy_until_ns:
            self.missed_activations += 1
            return
        if self._overruns_budget:
            self.budget_overruns += 1
        self._busy_until_ns = now + self._cost_ns
        self.activations += 1
        self.handler()

    def inject_overrun(self, extra_cost_s: float) -> None:
        """Fault injection: every activation from now on costs `extra_cost_s` more."""
        if extra_cost_s < 0:
            raise ValueError("extra cost must not be negative")
        self.extra_cost_s = extra_cost_s

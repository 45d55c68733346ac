"""A sweep: a scenario, a parameter space, seeds, and the trials they make.

Trial ids number the points of the space times the seeds, point first: trial
`point * len(seeds) + k` runs point `point` with seed `seeds[k]`. Every trial carries its full
parameter set (the scenario's defaults overlaid with the point, each value checked by the
scenario) and its seed, so any one of them can be run again alone.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from canbench.tools.scenario import ScenarioError
from canbench.tools.scenarios import load_scenario
from canbench.tools.sweep.space import Space


@dataclass(frozen=True)
class Trial:
    """What a worker gets: enough to run the trial, nothing it would have to look up."""

    trial: int
    scenario: str
    params: dict[str, Any]
    seed: int
    duration_s: float | None
    timeout_s: float | None


@dataclass(frozen=True)
class Sweep:
    scenario: str
    space: Space = field(default_factory=Space)
    seeds: tuple[int, ...] = (0,)
    #: parameters fixed for every trial (`--set`), below the swept ones
    fixed: Mapping[str, Any] = field(default_factory=dict)
    duration_s: float | None = None
    #: wall-clock budget of one trial, enforced inside it; None: no limit
    timeout_s: float | None = None

    def trials(self) -> list[Trial]:
        """Every trial, in id order; a bad parameter name or value fails here, before any run."""
        scenario_class = load_scenario(self.scenario)
        overlap = sorted(set(self.fixed) & set(self.space.names))
        if overlap:
            raise ScenarioError(f"parameter {overlap[0]!r} is both fixed (--set) and swept")
        if not self.seeds:
            raise ScenarioError("a sweep needs at least one seed")
        trials = []
        for point in self.space.points():
            params = scenario_class.resolve(_typed(scenario_class, {**self.fixed, **point}))
            for seed in self.seeds:
                trials.append(
                    Trial(len(trials), self.scenario, params, seed, self.duration_s, self.timeout_s)
                )
        return trials

    def as_dict(self) -> dict[str, Any]:
        """The definition as plain data: the journal's header, compared on --resume."""
        return {
            "scenario": self.scenario,
            "space": self.space.as_dict(),
            "seeds": list(self.seeds),
            "fixed": dict(self.fixed),
            "duration_s": self.duration_s,
            "timeout_s": self.timeout_s,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Sweep:
        return cls(
            scenario=data["scenario"],
            space=Space.from_dict(data["space"]),
            seeds=tuple(data["seeds"]),
            fixed=dict(data["fixed"]),
            duration_s=data["duration_s"],
            timeout_s=data["timeout_s"],
        )


def _typed(scenario_class: Any, values: Mapping[str, Any]) -> dict[str, Any]:
    """Numbers from a range or a sampler given to an int parameter must be whole numbers."""
    kinds = {p.name: p.kind for p in scenario_class.parameters}
    typed: dict[str, Any] = {}
    for name, value in values.items():
        if kinds.get(name) is int and isinstance(value, float):
            if not value.is_integer():
                raise ScenarioError(f"parameter {name!r} takes an int, not {value!r}")
            value = int(value)
        typed[name] = value
    return typed

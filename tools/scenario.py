"""What a bench is to the runner and the command line: a named scenario with parameters.

A scenario assembles its plant, wires and nodes on a `World` in its constructor; the runner
then advances the world's clock, records the primary wire and writes the summary. Parameters are
declared once, as data, so `canbench list` can show them and `--set key=value` can check them.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Final

from canbench.plant.can.wire import CanWire
from canbench.plant.kernel import MAX_TIME_NS, NS_PER_S
from canbench.plant.world import World


class ScenarioError(ValueError):
    """Unknown scenario or a bad parameter: reported as one line, exit code 2."""


#: The kernel's clock ends at MAX_TIME_NS; a run (and a fault time) must fit before it, with
#: room for the periodic tasks' next activations after the run's last instant.
CLOCK_END_S: Final = MAX_TIME_NS / NS_PER_S
MAX_DURATION_S: Final = CLOCK_END_S - 3600.0
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


@dataclass(frozen=True, slots=True)
class Parameter:
    """One declared scenario parameter: its type, default and the range where the bench works.

    A number's range is required and finite (`canbench list` shows it; a test runs each bench at
    both ends). `kind` is the value's type; it defaults to the default's type and must be given
    when the default is None, which means "unset: the bench chooses" (null in the summary JSON).
    """

    name: str
    default: Any
    help: str
    choices: tuple[Any, ...] | None = None
    minimum: float | None = None
    maximum: float | None = None
    kind: type | None = None

    def __post_init__(self) -> None:
        if self.kind is None:
            if self.default is None:
                raise TypeError(f"parameter {self.name!r}: an unset default needs a kind")
            object.__setattr__(self, "kind", type(self.default))
        if self.numeric and self.choices is None:
            bounds = (self.minimum, self.maximum)
            if any(b is None or not math.isfinite(b) for b in bounds):
                raise TypeError(f"parameter {self.name!r}: a number needs a finite range")

    @property
    def numeric(self) -> bool:
        return self.kind in (int, float)

    def parse(self, text: str) -> Any:
        """Turn the text of `--set name=text` into a value of the parameter's kind, checked."""
        kind = self.kind
        assert kind is not None  # set in __post_init__
        lowered = text.strip().lower()
        try:
            if not text.isascii():  # int() and float() take full-width and other digits
                raise ValueError(text)
            if kind is bool:
                if lowered not in (*_TRUE, *_FALSE):
                    raise ValueError(text)
                value: Any = lowered in _TRUE
            else:
                value = kind(text)
        except ValueError:
            raise ScenarioError(
                f"parameter {self.name!r} takes a {kind.__name__}, not {text!r}"
            ) from None
        return self.check(value)

    def check(self, value: Any) -> Any:
        """The value itself if it has the right type and lies in the declared range."""
        if value is None and self.default is None:
            return value
        if self.numeric:
            value = self._number(value)
        if self.choices is not None and value not in self.choices:
            options = ", ".join(map(str, self.choices))
            raise ScenarioError(f"parameter {self.name!r} must be one of {options}, not {value!r}")
        if self.minimum is not None and value < self.minimum:
            raise ScenarioError(f"parameter {self.name!r} must be >= {self.minimum}, not {value}")
        if self.maximum is not None and value > self.maximum:
            raise ScenarioError(f"parameter {self.name!r} must be <= {self.maximum}, not {value}")
        return value

    def _number(self, value: Any) -> int | float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"parameter {self.name!r} takes a number, not {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"parameter {self.name!r} must be a finite number, not {value}")
        if self.kind is int and not float(value).is_integer():
            raise ScenarioError(f"parameter {self.name!r} takes an int, not {value!r}")
        return self.kind(value)  # type: ignore[misc]


def settings(pairs: Iterable[tuple[str, str]]) -> dict[str, str]:
    """`--set KEY=VALUE` pairs as a mapping; a key given twice is an error, not "last wins"."""
    given: dict[str, str] = {}
    for key, value in pairs:
        if key in given:
            raise ScenarioError(f"parameter {key!r} given twice ({given[key]!r} and {value!r})")
        given[key] = value
    return given


def check_duration(duration_s: float) -> float:
    """A run's length in virtual seconds: positive, finite and before the clock's end."""
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ScenarioError(f"duration must be a positive number of seconds, got {duration_s}")
    if duration_s > MAX_DURATION_S:
        raise ScenarioError(
            f"duration {duration_s:g} s is past the clock's end (at most {MAX_DURATION_S:.0f} s)"
        )
    return duration_s


class Scenario(ABC):
    """A bench the runner can run: subclasses declare their name, parameters and duration."""

    name: ClassVar[str]
    description: ClassVar[str]
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    default_duration_s: ClassVar[float] = 1.0

    def __init__(self, world: World, params: Mapping[str, Any]) -> None:
        self.world = world
        self.params = self.resolve(params)

    @classmethod
    def resolve(cls, given: Mapping[str, Any]) -> dict[str, Any]:
        """Defaults overlaid with `given`, every name known and every value checked."""
        known = {p.name: p for p in cls.parameters}
        unknown = sorted(set(given) - set(known))
        if unknown:
            names = ", ".join(sorted(known)) or "none"
            raise ScenarioError(
                f"scenario {cls.name!r} has no parameter {unknown[0]!r} (parameters: {names})"
            )
        values = {name: p.default for name, p in known.items()}
        for name, value in given.items():
            parameter = known[name]
            values[name] = (
                parameter.parse(value) if isinstance(value, str) else parameter.check(value)
            )
        return values

    @property
    @abstractmethod
    def primary_wire(self) -> CanWire:
        """The wire whose traffic the runner logs and summarises."""

    def fault_targets(self) -> dict[str, dict[str, Any]]:
        """What faults can be aimed at, by kind and name: wires, nodes (Mcu), sensors.

        Benches extend this with their nodes and sensors so that `--fault` and the pytest
        plugin can reach them by name.
        """
        return {"wires": {self.primary_wire.name: self.primary_wire}, "nodes": {}, "sensors": {}}

    def finished(self) -> bool:
        """True when the scenario reached its end before the duration (e.g. a firm grasp)."""
        return False

    @abstractmethod
    def result(self) -> dict[str, Any]:
        """The scenario's own part of the summary JSON."""

    def plot(self, path: Path) -> None:
        raise ScenarioError(f"scenario {self.name!r} has no plot")

    def close(self) -> None:
        """Release buses and files; called once after the run, also after Ctrl-C."""
        return None

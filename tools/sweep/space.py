"""A sweep's parameter space: axes of values, combined as a product or a zip, and its seeds.

An axis is a parameter and the values it takes: a grid (`object=sphere,poly12`), a range
(`mass_kg=0.01:1:8`, eight values from 0.01 to 1 inclusive, `log:` before the first bound for
logarithmic spacing) or random samples (`friction=uniform:0.3:1.2`). Sample axes draw their
values jointly from one seeded generator (`samples` points, `sample_seed`), so together they are
one axis of points. A space is the product of its axes (first axis slowest) or, with `zip`, the
axes side by side, all of one length. Values stay as typed here; the scenario checks them.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

DISTRIBUTIONS = ("uniform", "loguniform")


class SpaceError(ValueError):
    """A malformed axis, range, sample or seed list: one line, exit 2."""


@dataclass(frozen=True)
class Grid:
    name: str
    values: tuple[Any, ...]

    def points(self) -> list[Any]:
        return list(self.values)


@dataclass(frozen=True)
class Range:
    """`count` values from `start` to `stop` inclusive, linear or logarithmic."""

    name: str
    start: float
    stop: float
    count: int
    log: bool = False

    def points(self) -> list[float]:
        if self.log:
            values = np.geomspace(self.start, self.stop, self.count)
        else:
            values = np.linspace(self.start, self.stop, self.count)
        return [float(v) for v in values]


@dataclass(frozen=True)
class Sample:
    """Random values of one parameter: `distribution` between `low` and `high`."""

    name: str
    distribution: str
    low: float
    high: float


@dataclass(frozen=True)
class Space:
    grids: tuple[Grid | Range, ...] = ()
    samples: tuple[Sample, ...] = ()
    sample_count: int = 0
    sample_seed: int = 0
    zip: bool = False
    names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        names = tuple(a.name for a in self.grids) + tuple(s.name for s in self.samples)
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise SpaceError(f"parameter {repeated[0]!r} is swept twice")
        if self.samples and self.sample_count < 1:
            raise SpaceError("random samples need --samples N (N >= 1)")
        if self.sample_count and not self.samples:
            raise SpaceError("--samples given without any --sample axis")
        object.__setattr__(self, "names", names)

    def points(self) -> list[dict[str, Any]]:
        """Every point of the space, in order: a dict of parameter name to value."""
        columns = [(a.name,) for a in self.grids]
        values: list[list[tuple[Any, ...]]] = [[(v,) for v in a.points()] for a in self.grids]
        if self.samples:
            columns.append(tuple(s.name for s in self.samples))
            values.append(self._sampled())
        if not values:
            return [{}]
        if self.zip:
            lengths = {len(v) for v in values}
            if len(lengths) > 1:
                raise SpaceError(f"zipped axes differ in length: {sorted(lengths)}")
            combos = list(zip(*values, strict=True))
        else:
            combos = list(itertools.product(*values))
        return [_point(columns, combo) for combo in combos]

    def _sampled(self) -> list[tuple[float, ...]]:
        """`sample_count` joint draws; each axis drawn in turn from one seeded generator."""
        rng = np.random.default_rng(self.sample_seed)
        draws = []
        for sample in self.samples:
            if sample.distribution == "loguniform":
                logs = rng.uniform(math.log(sample.low), math.log(sample.high), self.sample_count)
                draws.append([math.exp(v) for v in logs])
            else:
                draws.append(
                    [float(v) for v in rng.uniform(sample.low, sample.high, self.sample_count)]
                )
        return list(zip(*draws, strict=True))

    def as_dict(self) -> dict[str, Any]:
        """The space as plain data, recorded in the journal's header."""
        return {
            "grids": [_axis_dict(a) for a in self.grids],
            "samples": [vars(s).copy() for s in self.samples],
            "sample_count": self.sample_count,
            "sample_seed": self.sample_seed,
            "zip": self.zip,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Space:
        grids: list[Grid | Range] = []
        for axis in data["grids"]:
            if axis["kind"] == "grid":
                grids.append(Grid(axis["name"], tuple(axis["values"])))
            else:
                grids.append(
                    Range(axis["name"], axis["start"], axis["stop"], axis["count"], axis["log"])
                )
        return cls(
            grids=tuple(grids),
            samples=tuple(Sample(**s) for s in data["samples"]),
            sample_count=data["sample_count"],
            sample_seed=data["sample_seed"],
            zip=data["zip"],
        )


def _point(columns: list[tuple[str, ...]], combo: tuple[tuple[Any, ...], ...]) -> dict[str, Any]:
    point: dict[str, Any] = {}
    for names, values in zip(columns, combo, strict=True):
        point.update(zip(names, values, strict=True))
    return point


def _axis_dict(axis: Grid | Range) -> dict[str, Any]:
    if isinstance(axis, Grid):
        return {"kind": "grid", "name": axis.name, "values": list(axis.values)}
    return {"kind": "range", **vars(axis)}


# -- parsing the command line's texts ----------------------------------------------------------
def _name_and_text(spec: str, option: str) -> tuple[str, str]:
    name, sep, text = spec.partition("=")
    if not sep or not name.strip() or not text.strip():
        raise SpaceError(f"{option} expects NAME=..., got {spec!r}")
    return name.strip(), text.strip()


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SpaceError(f"{what}: expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise SpaceError(f"{what}: expected a finite number, got {text!r}")
    return value


def parse_grid(spec: str) -> Grid:
    """`NAME=a,b,c`: the values as texts, turned into the parameter's type by the scenario."""
    name, text = _name_and_text(spec, "--grid")
    values = tuple(v.strip() for v in text.split(","))
    if any(not v for v in values):
        raise SpaceError(f"--grid {spec!r}: an empty value")
    return Grid(name, values)


def parse_range(spec: str) -> Range:
    """`NAME=a:b:n` or `NAME=log:a:b:n`: n values from a to b inclusive."""
    name, text = _name_and_text(spec, "--range")
    parts = text.split(":")
    log = parts[0] == "log"
    if log:
        parts = parts[1:]
    if len(parts) != 3:
        raise SpaceError(f"--range {spec!r}: expected NAME=START:STOP:COUNT (log:START for log)")
    start = _number(parts[0], f"--range {name}")
    stop = _number(parts[1], f"--range {name}")
    try:
        count = int(parts[2])
    except ValueError:
        raise SpaceError(f"--range {name}: COUNT must be an integer, got {parts[2]!r}") from None
    if count < 1:
        raise SpaceError(f"--range {name}: COUNT must be >= 1, got {count}")
    if log and not (start > 0 and stop > 0):
        raise SpaceError(f"--range {name}: a log range needs positive bounds")
    return Range(name, start, stop, count, log)


def parse_sample(spec: str) -> Sample:
    """`NAME=uniform:a:b` or `NAME=loguniform:a:b`."""
    name, text = _name_and_text(spec, "--sample")
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in DISTRIBUTIONS:
        raise SpaceError(
            f"--sample {spec!r}: expected NAME=DIST:LOW:HIGH with DIST one of "
            + ", ".join(DISTRIBUTIONS)
        )
    low = _number(parts[1], f"--sample {name}")
    high = _number(parts[2], f"--sample {name}")
    if not low < high:
        raise SpaceError(f"--sample {name}: LOW must be below HIGH")
    if parts[0] == "loguniform" and low <= 0:
        raise SpaceError(f"--sample {name}: loguniform needs positive bounds")
    return Sample(name, parts[0], low, high)


def parse_seeds(text: str) -> tuple[int, ...]:
    """`0-9` (inclusive: ten seeds), `5`, or a comma list of both: `0-4,10,20-22`."""
    seeds: list[int] = []
    for part in text.split(","):
        first, sep, last = part.strip().partition("-")
        try:
            low = int(first)
            high = int(last) if sep else low
        except ValueError:
            raise SpaceError(
                f"seeds: expected N, FIRST-LAST or a comma list, got {text!r}"
            ) from None
        if high < low or low < 0:
            raise SpaceError(f"seeds: {part.strip()!r} is not FIRST-LAST with 0 <= FIRST <= LAST")
        seeds.extend(range(low, high + 1))
    if len(set(seeds)) != len(seeds):
        raise SpaceError(f"seeds: {text!r} names a seed twice")
    return tuple(seeds)

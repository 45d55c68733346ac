"""Loading plant parameters from the TOML files in `canbench.plant.config` into dataclasses."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ParameterError(ValueError):
    """A parameter file is missing, malformed or holds a physically impossible value."""


def load_config(file_name: str, path: Path | None = None) -> dict[str, Any]:
    """The parsed TOML file `file_name` from the shipped config package, or from `path`."""
    try:
        if path is not None:
            return tomllib.loads(Path(path).read_text(encoding="utf-8"))
        text = resources.files("canbench.plant.config").joinpath(file_name).read_text("utf-8")
        return tomllib.loads(text)
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise ParameterError(f"cannot read parameter file {path or file_name}: {error}") from None


def section(config: dict[str, Any], dotted: str) -> dict[str, Any]:
    """The table at `dotted` ("servo.gearmotor") in a parsed config."""
    table: Any = config
    for key in dotted.split("."):
        if not isinstance(table, dict) or key not in table:
            raise ParameterError(f"parameter table [{dotted}] is missing")
        table = table[key]
    return table


def build(cls: type[T], table: dict[str, Any], where: str) -> T:
    """`cls(**table)` for a flat dataclass, with a one-line error for unknown or missing keys."""
    names = {field.name for field in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(table) - names)
    if unknown:
        raise ParameterError(f"[{where}] has unknown keys: {', '.join(unknown)}")
    try:
        return cls(**table)
    except TypeError as error:
        raise ParameterError(f"[{where}]: {error}") from None


def require_positive(where: str, **values: float) -> None:
    """Raise ParameterError for any value that is not > 0."""
    for name, value in values.items():
        if not value > 0.0:
            raise ParameterError(f"{where}.{name} must be > 0, got {value}")

"""Parameter files: TOML tables read into frozen dataclasses, every problem one line.

Every parameter file of the project (the plant's in `canbench.plant.config`, each firmware's
beside its code, the bench hosts') is read through `ConfigFile`, so a file that cannot be read,
a TOML syntax error, a missing table, an unknown or missing key and a value its dataclass
refuses all end the same way: a `ConfigError` reading "FILE [TABLE]: problem", which the command
line prints as one line with exit 2. It lives in the plant because every layer stands on the
plant; firmware reaches it through `canbench.firmware.runtime.config_file`, its one seam.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Final, TypeVar

T = TypeVar("T")
#: the package of the plant's own parameter files
PLANT_PARAMETERS: Final = "canbench.plant.config"


class ConfigError(ValueError):
    """A parameter file is missing or malformed, or holds a value its model refuses."""


class ConfigFile:
    """The parsed tables of one parameter file, and the name its errors carry."""

    def __init__(
        self, tables: dict[str, Any], source: str, kind: type[ConfigError] = ConfigError
    ) -> None:
        self.tables = tables
        self.source = source
        self.kind = kind

    @classmethod
    def read(
        cls,
        package: str,
        file_name: str,
        path: Path | str | None = None,
        kind: type[ConfigError] = ConfigError,
    ) -> ConfigFile:
        """`path` if given, else the file `file_name` shipped in `package`; its errors are
        `kind` (a subclass of ConfigError a model may name for its own files)."""
        source = str(path) if path is not None else file_name
        try:
            if path is not None:
                text = Path(path).read_text(encoding="utf-8")
            else:
                text = resources.files(package).joinpath(file_name).read_text(encoding="utf-8")
            return cls(tomllib.loads(text), source, kind)
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
            raise kind(f"{source}: cannot read it: {error}") from None

    def error(self, dotted: str, problem: str) -> ConfigError:
        return self.kind(f"{self.source} [{dotted}]: {problem}")

    def has(self, dotted: str) -> bool:
        try:
            self.table(dotted)
        except ConfigError:
            return False
        return True

    def table(self, dotted: str) -> dict[str, Any]:
        """A copy of the table at `dotted` ("servo.gearmotor")."""
        table: Any = self.tables
        for key in dotted.split("."):
            if not isinstance(table, dict) or key not in table:
                raise self.error(dotted, "the table is missing")
            table = table[key]
        if not isinstance(table, dict):
            raise self.error(dotted, "is not a table")
        return dict(table)

    def build(
        self, cls: type[T], dotted: str, table: Mapping[str, Any] | None = None, **extra: Any
    ) -> T:
        """`cls(**table, **extra)` for a flat dataclass, the table at `dotted` unless given.

        Unknown and missing keys, and whatever the dataclass itself refuses (a TypeError or a
        ValueError from its `__post_init__`), become this file's one-line error.
        """
        values = {**(self.table(dotted) if table is None else table), **extra}
        fields = [f for f in dataclasses.fields(cls) if f.init]  # type: ignore[arg-type]
        names = {f.name for f in fields}
        unknown = sorted(set(values) - names)
        missing = sorted(
            f.name
            for f in fields
            if f.name not in values
            and f.default is dataclasses.MISSING
            and f.default_factory is dataclasses.MISSING
        )
        if unknown or missing:
            found = [f"unknown keys {', '.join(unknown)}"] if unknown else []
            found += [f"missing keys {', '.join(missing)}"] if missing else []
            raise self.error(dotted, "; ".join(found))
        try:
            return cls(**values)
        except (TypeError, ValueError) as error:
            raise self.error(dotted, str(error)) from None


def require_positive(where: str, **values: float) -> None:
    """A dataclass's check: raise ConfigError for any value that is not > 0."""
    for name, value in values.items():
        if not value > 0.0:
            raise ConfigError(f"{where}.{name} must be > 0, got {value}")

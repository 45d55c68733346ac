"""Fault spec text to a checked `FaultSpec`, every rule taken from the grammar table.

A bad spec raises `FaultSpecError` (a `ScenarioError`: one line, exit code 2 at the CLI).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from canbench.plant.can.babbler import CAN_SFF_MAX_ID
from canbench.tools.faults import values
from canbench.tools.faults.grammar import KINDS, SENSOR, SENSOR_MODES, WIRE, Kind, keys_of
from canbench.tools.scenario import ScenarioError


class FaultSpecError(ScenarioError):
    """A fault spec that cannot be parsed or aimed: one clear line, exit code 2."""


@dataclass(frozen=True)
class FaultSpec:
    """A parsed spec: the kind, its target, a sensor mode, and checked options."""

    text: str
    kind: str
    target: str
    mode: str | None = None
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def at_s(self) -> float | None:
        return self.options.get("at")

    def describe(self) -> str:
        return self.text


def bad_spec(text: str, reason: str) -> FaultSpecError:
    return FaultSpecError(f"bad fault {text!r}: {reason}")


def parse_fault(text: str) -> FaultSpec:
    """Parse one spec; raises FaultSpecError with a one-line reason."""
    if not isinstance(text, str) or not text.strip():
        raise FaultSpecError("empty fault spec (see --help for the fault grammar)")
    text = text.strip()
    if not text.isascii():  # int() and float() would read full-width and other digits
        raise bad_spec(text, "fault specs are ASCII (no full-width or other non-ASCII characters)")
    fields = text.split(":")
    name = fields[0].strip().lower()
    if name not in KINDS:
        raise bad_spec(text, f"unknown fault kind {name!r} (kinds: {', '.join(KINDS)})")
    kind = KINDS[name]
    if len(fields) < 2 or not fields[1].split("@")[0].strip():
        raise bad_spec(text, f"{name} needs a target: {name}:NAME")
    target, raw, words = _split_fields(fields[1:], text)
    mode = _mode_of(kind, words, text)
    allowed = keys_of(kind)
    for key in raw:
        if key not in allowed:
            raise bad_spec(
                text, f"{name} has no option {key!r} (options: {', '.join(sorted(allowed))})"
            )
    missing = [key for key in kind.required if key not in raw]
    if missing:
        raise bad_spec(text, f"{name} needs {missing[0]}=...")
    options = {key: _read(allowed[key].value, key, value, text) for key, value in raw.items()}
    _check_consistency(kind, mode, options, text)
    return FaultSpec(text=text, kind=name, target=target, mode=mode, options=options)


def parse_faults(texts: Iterable[str]) -> tuple[FaultSpec, ...]:
    return tuple(parse_fault(t) for t in texts)


def _split_fields(fields: list[str], text: str) -> tuple[str, dict[str, str], list[str]]:
    """The target, the raw key=value options (with @T as at) and the bare words (modes)."""
    raw: dict[str, str] = {}
    words: list[str] = []
    target = ""
    for index, item in enumerate(fields):
        item = item.strip()
        timed = "@" in item
        if item.count("@") > 1:
            raise bad_spec(text, "at given twice (one @T per spec)")
        if timed:
            item, at_text = item.rsplit("@", 1)
            _put(raw, "at", at_text.strip(), text)
            item = item.strip()
        if index == 0:
            target = item
            continue
        if not item:
            if timed:
                continue
            raise bad_spec(text, "empty field (two colons in a row?)")
        if "=" in item:
            key, value = (part.strip() for part in item.split("=", 1))
            _put(raw, key.lower(), value, text)
        else:
            words.append(item.lower())
    return target, raw, words


def _put(raw: dict[str, str], key: str, value: str, text: str) -> None:
    if key in raw:
        raise bad_spec(text, f"{key} given twice")
    if not value:
        raise bad_spec(text, f"{key} needs a value")
    raw[key] = value


def _mode_of(kind: Kind, words: list[str], text: str) -> str | None:
    if kind.target != SENSOR:
        if words:
            raise bad_spec(text, f"{kind.name} takes key=value options, not {words[0]!r}")
        return None
    modes = ", ".join(SENSOR_MODES)
    if len(words) != 1:
        what = "no mode" if not words else f"two modes ({words[0]}, {words[1]})"
        raise bad_spec(text, f"sensor faults need one mode, got {what} (modes: {modes})")
    if words[0] not in SENSOR_MODES:
        raise bad_spec(text, f"unknown sensor mode {words[0]!r} (modes: {modes})")
    return words[0]


def _read(value_kind: values.Value, key: str, value: str, text: str) -> Any:
    try:
        return value_kind.read(value)
    except values.InvalidValue as exc:
        raise bad_spec(text, f"{key}={value}: {exc}") from None
    except ValueError:
        raise bad_spec(text, f"{key}={value}: not a valid value") from None


def _check_consistency(kind: Kind, mode: str | None, options: dict[str, Any], text: str) -> None:
    """The rules between keys, which no single value's reader can check."""
    if kind.target == WIRE:
        _check_window(options, text)
        _check_ids(kind, options, text)
    elif "from" in options and "at" in options:
        raise bad_spec(text, "give from= or @T, not both")
    if kind.name == "drift" and "at" in options:
        raise bad_spec(text, "drift is the oscillator's from power-on: no @T")
    if kind.name == "displace" and not ("dx" in options or "dy" in options):
        raise bad_spec(text, "displace needs dx= or dy=")
    if kind.target == SENSOR:
        _check_sensor_keys(mode, options, text)


def _check_window(options: dict[str, Any], text: str) -> None:
    if "to" in options and "for" in options:
        raise bad_spec(text, "give to= or for=, not both")
    if "from" in options and "at" in options:
        raise bad_spec(text, "give from= or @T, not both")
    start = options.get("from", options.get("at", 0.0))
    if options.get("to", math.inf) < start:
        raise bad_spec(text, "the window ends before it starts")


def _check_ids(kind: Kind, options: dict[str, Any], text: str) -> None:
    """An ID key names one identifier, 11-bit unless ext=yes."""
    for key in kind.keys:
        if key.value is not values.ID or key.name not in options:
            continue
        ids = options[key.name]
        if len(ids) != 1:
            raise bad_spec(text, f"{kind.name} takes one id in {key.name}=")
        (can_id,) = ids
        if can_id > CAN_SFF_MAX_ID and not options.get("ext", False):
            raise bad_spec(
                text, f"id {can_id:#x} is not an 11-bit identifier (ext=yes for 29 bits)"
            )


def _check_sensor_keys(mode: str | None, options: dict[str, Any], text: str) -> None:
    for needs in SENSOR_MODES.values():
        for key in needs.keys:
            if key in options and mode != needs.name:
                raise bad_spec(text, f"{key}= goes with mode {needs.name}, not {mode}")
    if mode == "clear" and "for" in options:
        raise bad_spec(text, "clear takes no for=")

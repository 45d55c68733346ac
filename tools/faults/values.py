"""How each kind of option value in a fault spec is read: its placeholder, meaning and check.

A reader takes the text after `key=` and returns the value, or raises `InvalidValue` saying why
(any other `ValueError` reads as "not a valid value"). The grammar table (`grammar.py`) names a
`Value` for every key; the parser, the help text and the docs all take them from there.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from canbench.plant.can.babbler import CAN_EFF_MAX_ID, CLASSIC_MAX_DLC
from canbench.tools.scenario import CLOCK_END_S

#: An oscillator off by more than this breaks CAN bit timing at any setting: the largest
#: tolerance any bit timing allows is 1.58 % (Hartwich & Bassemir, "The Configuration of the
#: CAN Bit Timing", Bosch 1999).
MAX_DRIFT_PPM = 15_800.0
MAX_DISPLACEMENT_MM = 1000.0  # a displacement further than a metre leaves any bench's table
MAX_ID_RANGE = 0x7FF  # a range spans at most 2048 ids
_FRAME_BYTES = f"a classic frame carries at most {CLASSIC_MAX_DLC} bytes"
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
_TIME_RE = re.compile(
    r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?)(s|ms|us)?$", re.IGNORECASE | re.ASCII
)
_YES_NO = {"yes": True, "1": True, "true": True, "no": False, "0": False, "false": False}


class InvalidValue(ValueError):
    """An option value out of its range; the message says why."""


Reader = Callable[[str], Any]


@dataclass(frozen=True)
class Value:
    """A kind of option value: `placeholder` in the grammar, what it means, how it is read."""

    placeholder: str
    meaning: str
    read: Callable[[str], Any]


def time_s(text: str) -> float:
    """Virtual seconds, with an optional unit (1.5, 1.5s, 20ms, 500us), up to the clock's end."""
    match = _TIME_RE.match(text.strip())
    if match is None:
        raise ValueError(text)
    seconds = float(match.group(1)) * _TIME_UNITS[(match.group(2) or "s").lower()]
    if seconds < 0 or not math.isfinite(seconds):
        raise InvalidValue("times must not be negative")
    if seconds > CLOCK_END_S:
        raise InvalidValue(f"past the clock's end ({CLOCK_END_S:.0f} s)")
    return seconds


def can_ids(text: str) -> frozenset[int]:
    """Identifiers, hex or decimal: 0x181, lists 0x181,0x182, ranges 0x700-0x77F."""
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            low_text, high_text = part.split("-", 1)
            low, high = int(low_text, 0), int(high_text, 0)
            if high < low or high - low > MAX_ID_RANGE:
                raise InvalidValue("an id range runs upward and spans at most 2048 ids")
            ids.update(range(low, high + 1))
        else:
            ids.add(int(part, 0))
    if not ids or any(not 0 <= i <= CAN_EFF_MAX_ID for i in ids):
        raise InvalidValue("identifiers are 0..0x1FFFFFFF")
    return frozenset(ids)


def names(text: str) -> frozenset[str]:
    return frozenset(name.strip() for name in text.split(",") if name.strip())


def yes_no(text: str) -> bool:
    if text.lower() not in _YES_NO:
        raise InvalidValue("yes or no")
    return _YES_NO[text.lower()]


def data_bytes(text: str) -> bytes:
    """Hex bytes of a frame's data field: 0F00E803 (or with a 0x prefix); at most 8 bytes."""
    digits = text[2:] if text.lower().startswith("0x") else text
    payload = bytes.fromhex(digits)
    if len(payload) > CLASSIC_MAX_DLC:
        raise InvalidValue(_FRAME_BYTES)
    return payload


def _checked(read: Callable[[str], Any], ok: Callable[[Any], bool], reason: str) -> Reader:
    """A reader: `read` the text, then refuse what is not `ok` with `reason`."""

    def reader(text: str) -> Any:
        value = read(text)
        if not ok(value):
            raise InvalidValue(reason)
        return value

    return reader


def _whole(text: str) -> int:
    return int(text, 0)


_finite = _checked(float, math.isfinite, "not a finite number")
positive_time_s = _checked(time_s, lambda s: s > 0, "must be positive")
share = _checked(float, lambda x: 0.0 <= x <= 1.0, "must be in [0, 1]")
count = _checked(_whole, lambda n: n >= 1, "too small")
dlc = _checked(_checked(_whole, lambda n: n >= 0, "too small"), lambda n: n <= CLASSIC_MAX_DLC,
               _FRAME_BYTES)  # fmt: skip
ppm = _checked(_finite, lambda x: abs(x) <= MAX_DRIFT_PPM,
               f"an oscillator CAN works with is within +-{MAX_DRIFT_PPM:g} ppm")  # fmt: skip
noise_v = _checked(_finite, lambda x: x >= 0, "a noise level is not negative")
displacement_mm = _checked(float, lambda x: math.isfinite(x) and abs(x) <= MAX_DISPLACEMENT_MM,
                           f"a displacement within +-{MAX_DISPLACEMENT_MM:g} mm")  # fmt: skip


def rail(text: str) -> str:
    if text.lower() not in ("high", "low"):
        raise InvalidValue("rail is high or low")
    return text.lower()


TIME = Value("T", "virtual seconds from the start, units s, ms, us allowed (20ms)", time_s)
DURATION = Value("S", "a length of virtual time, as T", time_s)
POSITIVE_DURATION = Value("S", "a length of virtual time, as T", positive_time_s)
IDS = Value("IDS", "ids hex or decimal, lists a,b, ranges a-b (0..0x1FFFFFFF)", can_ids)
ID = Value("ID", "one id, hex or decimal; 11-bit unless ext=yes", can_ids)
NAME = Value("NAME", "a name the bench declares (a node, a task, a CAN channel)", str)
NAMES = Value("A,B", "node names, comma separated", names)
YES_NO = Value("yes|no", "yes or no", yes_no)
HEX = Value("HEX", "data bytes in hex (0F00E803), at most 8", data_bytes)
SHARE = Value("P", "a probability or share in [0, 1]", share)
COUNT = Value("N", "a whole number, at least 1", count)
DLC = Value("DLC", "a data length, 0..8 bytes", dlc)
PPM = Value("PPM", f"parts per million, within +-{MAX_DRIFT_PPM:g} (1.58 %)", ppm)
NOISE_V = Value("V", "volts", noise_v)
VOLTS = Value("V", "volts", _finite)
RAIL = Value("high|low", "the supply rail or 0 V", rail)
MM = Value("MM", f"millimetres, within +-{MAX_DISPLACEMENT_MM:g}", displacement_mm)

"""Decode frames with the project's DBC: message and signal names, unknown ids shown raw.

The DBC shipped with the package (`firmware/canbench.dbc`) is the default; any other DBC can be
given. A frame whose identifier the DBC does not know, or whose payload does not fit its
message, is shown raw with the reason, never dropped.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database import Database, Message

from canbench.tools.log_reader import ReadReport, read_log

DBC_PACKAGE = "canbench.firmware"
DBC_NAME = "canbench.dbc"
MIN_LENGTH_ATTRIBUTE = "CanbenchMinLength"  # written by tools/dbc_generate.py
#: a signal attribute of the shipped DBCs: how a person reads the value (an index, a code)
DISPLAY_ATTRIBUTE = "CanbenchDisplay"
HEX_DISPLAY = "Hex"
DISPLAYS = ("Decimal", HEX_DISPLAY)


class DbcError(ValueError):
    """A DBC that is missing or does not parse: one clear line."""


def shipped_dbc_path() -> Path:
    """Path of the project's catalogue DBC (every message), as installed with the package."""
    return Path(str(resources.files(DBC_PACKAGE).joinpath(DBC_NAME)))


def bench_dbc_path(bench: str) -> Path:
    """Path of one bench's DBC (its wire's frames only, with its bitrate), as installed."""
    name = f"canbench_{bench.replace('-', '_')}.dbc"
    return Path(str(resources.files(DBC_PACKAGE).joinpath(name)))


@lru_cache(maxsize=8)
def _load(path: str, mtime_ns: int) -> Database:
    return cantools.database.load_file(path, database_format="dbc", strict=True)


def load_dbc(path: str | Path | None = None) -> Database:
    """The DBC at `path` (default: the shipped one), loaded strictly; cached until it changes."""
    path = Path(path) if path is not None else shipped_dbc_path()
    try:
        return _load(str(path), path.stat().st_mtime_ns)
    except FileNotFoundError:
        raise DbcError(f"no DBC file at {path}") from None
    except OSError as exc:
        raise DbcError(f"cannot read DBC {path}: {exc.strerror}") from None
    except Exception as exc:  # cantools raises its own parse errors, and ValueError/KeyError
        raise DbcError(f"cannot parse DBC {path}: {exc}") from None


def find_message(db: Database, arbitration_id: int, is_extended: bool) -> Message | None:
    """The DBC message for an identifier, matching standard/extended as well as the number."""
    try:
        message = db.get_message_by_frame_id(arbitration_id)
    except KeyError:
        return None
    return message if message.is_extended_frame == is_extended else None


RAW_WIDTH = 27  # "[8] " and eight bytes in hex: the column the decoded message follows


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """One frame of a log with its DBC meaning (or the reason it has none)."""

    timestamp_s: float
    channel: str
    arbitration_id: int
    is_extended: bool
    is_error: bool
    is_remote: bool
    data: bytes
    dlc: int = 0
    message_name: str | None = None
    signals: dict[str, Any] | None = None
    problem: str | None = None
    #: per signal: its DBC unit, and how many hex digits it shows with (the DBC marks indexes,
    #: codes and bit fields with the CanbenchDisplay attribute)
    units: dict[str, str] = field(default_factory=dict)
    hex_digits: dict[str, int] = field(default_factory=dict)

    def id_text(self) -> str:
        """candump's: 3 hex digits, 8 for an extended id (an error frame's is its class)."""
        if self.is_extended and not self.is_error:
            return f"{self.arbitration_id:08X}"
        return f"{self.arbitration_id:03X}"

    def raw_text(self) -> str:
        return f"[{self.dlc}] {self.data.hex(' ')}".rstrip()

    def value_text(self, name: str) -> str:
        """A signal as a person reads it: hex for an index or code, with its unit."""
        value = self.signals[name] if self.signals else None
        digits = self.hex_digits.get(name)
        if digits is not None and isinstance(value, int):
            text = f"0x{value:0{digits}X}"
        elif isinstance(value, float):
            text = f"{value:.6g}"
        else:
            text = str(value)
        unit = self.units.get(name) if isinstance(value, int | float) else None
        return f"{text} {unit}" if unit else text

    def format(self, t0_s: float = 0.0) -> str:
        """candump's columns (time, channel, id, [DLC] bytes), then the DBC's meaning."""
        head = f"{self.timestamp_s - t0_s:12.6f}  {self.channel:<6} {self.id_text():>8}"
        if self.is_error:
            return f"{head}  ERRORFRAME {self.data.hex(' ')}"
        if self.is_remote:
            name = self.message_name or "remote"
            return f"{head}  [{self.dlc}] {name} (remote request)"
        if self.signals is None:
            note = f"  ({self.problem})" if self.problem else ""
            return f"{head}  {self.raw_text()}{note}"
        values = ", ".join(f"{name}={self.value_text(name)}" for name in self.signals)
        return f"{head}  {self.raw_text():<{RAW_WIDTH}}  {self.message_name}({values})"

    def as_json(self) -> dict[str, Any]:
        """A JSON object for scripts (`canbench decode --format json`, one per line)."""
        return {
            "timestamp_s": self.timestamp_s,
            "channel": self.channel,
            "id": self.arbitration_id,
            "extended": self.is_extended,
            "error": self.is_error,
            "remote": self.is_remote,
            "dlc": self.dlc,
            "data": self.data.hex(),
            "message": self.message_name,
            "signals": self.signals,
            "units": {k: v for k, v in self.units.items() if v},
            "problem": self.problem,
        }


def decode_frame(db: Database, msg: can.Message) -> DecodedFrame:
    """Meaning of one frame; unknown ids and malformed payloads come back raw with a reason."""
    base = {
        "timestamp_s": msg.timestamp,
        "channel": str(msg.channel or ""),
        "arbitration_id": msg.arbitration_id,
        "is_extended": msg.is_extended_id,
        "is_error": msg.is_error_frame,
        "is_remote": msg.is_remote_frame,
        "data": bytes(msg.data),
        "dlc": msg.dlc,
    }
    if msg.is_error_frame:
        return DecodedFrame(**base)
    message = find_message(db, msg.arbitration_id, msg.is_extended_id)
    if message is None:
        return DecodedFrame(**base, problem=None)
    if msg.is_remote_frame:
        return DecodedFrame(**base, message_name=message.name)
    data = bytes(msg.data)
    try:
        signals = message.decode(
            data, decode_choices=True, scaling=True, allow_truncated=may_be_short(message, data)
        )
    except Exception as exc:  # cantools.DecodeError and struct/bitstruct errors alike
        return DecodedFrame(**base, message_name=message.name, problem=f"{message.name}: {exc}")
    return DecodedFrame(
        **base,
        message_name=message.name,
        signals={k: _plain(v) for k, v in signals.items()},
        units=_units(message),
        hex_digits=_hex_digits(message),
    )


# per message of a loaded DBC, not per frame (the frames share them and never change them)
@lru_cache(maxsize=1024)
def _units(message: Message) -> dict[str, str]:
    return {signal.name: signal.unit or "" for signal in message.signals}


@lru_cache(maxsize=1024)
def _hex_digits(message: Message) -> dict[str, int]:
    """The signals the DBC marks for hex display, with the digits their length needs."""
    digits = {}
    for signal in message.signals:
        attribute = signal.dbc.attributes.get(DISPLAY_ATTRIBUTE) if signal.dbc else None
        if attribute is not None and DISPLAYS[int(attribute.value)] == HEX_DISPLAY:
            digits[signal.name] = (signal.length + 3) // 4
    return digits


def may_be_short(message: Message, data: bytes) -> bool:
    """A frame shorter than its message is whole if the DBC says a sender sends it that short
    (the `CanbenchMinLength` attribute: a drive's 1-byte heartbeat on the CKBot 3-byte layout);
    it then carries the leading signals only. Any other short frame is malformed."""
    attribute = message.dbc.attributes.get(MIN_LENGTH_ATTRIBUTE) if message.dbc else None
    return attribute is not None and 0 < attribute.value <= len(data)


def _plain(value: Any) -> Any:
    """Named choices (cantools NamedSignalValue) as their name, numbers unchanged."""
    name = getattr(value, "name", None)
    return name if name is not None else value


def decode_messages(db: Database, messages: Iterable[can.Message]) -> Iterator[DecodedFrame]:
    for msg in messages:
        yield decode_frame(db, msg)


def decode_log(
    path: str | Path, dbc: str | Path | None = None, report: ReadReport | None = None
) -> Iterator[DecodedFrame]:
    """Every well-formed frame of a log (any python-can format), decoded; what the reader
    skipped goes into `report`. Raises LogReadError/DbcError."""
    db = load_dbc(dbc)
    yield from decode_messages(db, read_log(path, report))

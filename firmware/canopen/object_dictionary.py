"""A device's object dictionary: the EDS (parsed by the canopen library) plus the live values.

The EDS gives each entry its data type, access, limits and default (with `$NODEID` resolved for
this node); the values live in `Entry.value`. Two kinds of access:

- remote (SDO, RPDO): `read_bytes` / `write_bytes` / `write_value` check existence, access,
  length and range (0x06090031 too high, 0x06090032 too low), and raise `SdoAbort` with the
  code CiA 301 prescribes; a write hook of the
  application may veto a value (raise `SdoAbort`) and is told every accepted one;
- local (the application itself): `get` / `set` with no checks and no hooks.

The application never looks entries up in its fast loop: it caches what it needs from the hooks
and publishes its values with `set` when a TPDO is due. A value the application keeps itself
(a measurement read only now and then) can instead be given by a read hook, which runs on a
remote read before the value is encoded and may refuse it (raise `SdoAbort`).

Strings and domains (VISIBLE_STRING, OCTET_STRING, DOMAIN) hold `bytes`: a remote write may be
shorter than the buffer (a string is as long as it is written) but not longer (0x06070012).
The buffer is the EDS default's length for a string that has one, else `DOMAIN_MAX_BYTES`.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Final

from canopen.objectdictionary import ODArray, ODRecord, ODVariable, import_od
from canopen.objectdictionary import datatypes as dt

from canbench.firmware.canopen import sdo_abort
from canbench.firmware.canopen.sdo_abort import SdoAbort

#: data type -> (struct code, size in bytes, natural low, natural high) for the numeric types
NUMERIC_TYPES: Final[dict[int, tuple[str, int, float, float]]] = {
    dt.BOOLEAN: ("?", 1, 0, 1),
    dt.INTEGER8: ("b", 1, -(2**7), 2**7 - 1),
    dt.INTEGER16: ("h", 2, -(2**15), 2**15 - 1),
    dt.INTEGER32: ("i", 4, -(2**31), 2**31 - 1),
    dt.UNSIGNED8: ("B", 1, 0, 2**8 - 1),
    dt.UNSIGNED16: ("H", 2, 0, 2**16 - 1),
    dt.UNSIGNED32: ("I", 4, 0, 2**32 - 1),
    dt.REAL32: ("f", 4, float("-inf"), float("inf")),
}
#: the byte-string types: a value of these is `bytes`, of any length up to its buffer
BYTE_TYPES: Final = frozenset({dt.VISIBLE_STRING, dt.OCTET_STRING, dt.DOMAIN})
DOMAIN_MAX_BYTES: Final = 256  # assumed: RAM a node sets aside for one string or domain object
NO_CODEC: Final = struct.Struct("<0s")
READABLE: Final = frozenset({"ro", "rw", "rwr", "rww", "const"})
WRITABLE: Final = frozenset({"rw", "wo", "rwr", "rww"})

Value = int | float | bytes
WriteHook = Callable[[int | float], None]  # a number's write hook
BytesWriteHook = Callable[[bytes], None]  # a string's or domain's
ReadHook = Callable[[], Value]


class EdsError(ValueError):
    """An EDS the device cannot run: unreadable, or an entry of an unsupported data type."""


@dataclass
class Entry:
    """One (index, sub-index) of the dictionary with its live value."""

    index: int
    subindex: int
    name: str
    data_type: int
    access: str
    codec: struct.Struct
    low: float
    high: float
    default: Value
    value: Value
    pdo_mappable: bool
    max_bytes: int = 0  # a byte string's buffer; 0 for a number
    hook: WriteHook | None = field(default=None, repr=False)
    bytes_hook: BytesWriteHook | None = field(default=None, repr=False)
    read_hook: ReadHook | None = field(default=None, repr=False)

    @property
    def is_bytes(self) -> bool:
        return self.data_type in BYTE_TYPES

    @property
    def size(self) -> int:
        """The encoded length: a number's width, a byte string's present length."""
        value = self.value
        return len(value) if isinstance(value, bytes) else self.codec.size

    @property
    def bit_length(self) -> int:
        return 8 * self.codec.size


def _entry(var: ODVariable, data_type: int, codec: struct.Struct, default: Value) -> Entry:
    return Entry(
        index=var.index,
        subindex=var.subindex,
        name=var.name,
        data_type=data_type,
        access=var.access_type,
        codec=codec,
        low=0,
        high=0,
        default=default,
        value=default,
        pdo_mappable=bool(var.pdo_mappable),
    )


def _bytes_entry_of(var: ODVariable, data_type: int) -> Entry:
    raw = var.default if var.default is not None else b""
    default = raw.encode("ascii") if isinstance(raw, str) else bytes(raw)
    entry = _entry(var, data_type, NO_CODEC, default)
    entry.pdo_mappable = False
    entry.max_bytes = len(default) if default and data_type != dt.DOMAIN else DOMAIN_MAX_BYTES
    return entry


def _entry_of(var: ODVariable) -> Entry:
    data_type = var.data_type
    if data_type in BYTE_TYPES:
        return _bytes_entry_of(var, data_type)
    spec = None if data_type is None else NUMERIC_TYPES.get(data_type)
    if data_type is None or spec is None:
        shown = "missing" if data_type is None else f"0x{data_type:04X}"
        raise EdsError(f"0x{var.index:04X}sub{var.subindex}: data type {shown} not supported")
    code, _, low, high = spec
    entry = _entry(var, data_type, struct.Struct("<" + code), var.default or 0)
    entry.low = var.min if var.min is not None else low
    entry.high = var.max if var.max is not None else high
    return entry


#: parsed EDS files by content: the EDS is the firmware image's constant data, so a node that
#: boots again (every reset) or another node with the same EDS does not parse it anew. Each entry
#: keeps whether its default is relative to the node id (`$NODEID+0x180`, which the canopen
#: parser resolves to 0x180 + node id), with the node id it was parsed for.
_parsed: dict[bytes, tuple[int, tuple[tuple[Entry, bool], ...]]] = {}
PARSED_CACHE_SIZE: Final = 64


def _parse(eds_path: Path | str, node_id: int) -> tuple[Entry, ...]:
    """Every entry of the EDS for this node id as the template of a fresh dictionary."""
    try:
        content = Path(eds_path).read_bytes()
    except OSError as exc:
        raise EdsError(f"cannot load EDS {eds_path}: {exc}") from None
    cached = _parsed.get(content)
    if cached is None:
        try:
            od = import_od(str(eds_path), node_id)
        except Exception as exc:  # the parser raises many kinds; all mean "bad EDS"
            raise EdsError(f"cannot load EDS {eds_path}: {exc}") from None
        entries: list[tuple[Entry, bool]] = []
        for obj in od.values():
            subs = obj.values() if isinstance(obj, ODRecord | ODArray) else (obj,)
            entries.extend((_entry_of(var), bool(var.relative)) for var in subs)
        if len(_parsed) >= PARSED_CACHE_SIZE:
            _parsed.clear()
        cached = _parsed[content] = (node_id, tuple(entries))
    parsed_for, parsed = cached
    shift = node_id - parsed_for
    return tuple(_shifted(e, shift) if relative and shift else e for e, relative in parsed)


def _shifted(entry: Entry, shift: int) -> Entry:
    default = entry.default
    assert not isinstance(default, bytes)  # only numbers are relative to the node id
    return replace(entry, default=default + shift, value=default + shift)


class ObjectDictionary:
    def __init__(self, eds_path: Path | str, node_id: int) -> None:
        self.node_id = node_id
        # fresh entries from the template: values and hooks are this device's own (RAM)
        self._entries: dict[tuple[int, int], Entry] = {
            (e.index, e.subindex): replace(e) for e in _parse(eds_path, node_id)
        }
        self._indices: set[int] = {index for index, _ in self._entries}

    # -- structure ----------------------------------------------------------------------------
    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self._entries

    def entries(self) -> list[Entry]:
        return list(self._entries.values())

    def entry(self, index: int, subindex: int) -> Entry:
        """The entry, or `SdoAbort` saying whether the index or only the sub-index is missing."""
        found = self._entries.get((index, subindex))
        if found is None:
            code = (
                sdo_abort.SUB_INDEX_DOES_NOT_EXIST
                if index in self._indices
                else sdo_abort.OBJECT_DOES_NOT_EXIST
            )
            raise SdoAbort(code, f"0x{index:04X}sub{subindex}")
        return found

    def set_hook(self, index: int, subindex: int, hook: WriteHook | None) -> None:
        """`hook(value)` runs on every remote write before it is stored; it may raise SdoAbort."""
        self.entry(index, subindex).hook = hook

    def set_bytes_hook(self, index: int, subindex: int, hook: BytesWriteHook | None) -> None:
        """As `set_hook`, for a string or domain entry: `hook(data)` before it is stored."""
        self.entry(index, subindex).bytes_hook = hook

    def set_read_hook(self, index: int, subindex: int, hook: ReadHook | None) -> None:
        """`hook()` gives the value of every remote read (stored first); it may raise SdoAbort."""
        self.entry(index, subindex).read_hook = hook

    # -- local access (the application) ---------------------------------------------------------
    def get(self, index: int, subindex: int = 0) -> int | float:
        value = self.entry(index, subindex).value
        if isinstance(value, bytes):
            raise TypeError(f"0x{index:04X}sub{subindex} holds bytes: read it with get_bytes")
        return value

    def get_bytes(self, index: int, subindex: int = 0) -> bytes:
        value = self.entry(index, subindex).value
        if not isinstance(value, bytes):
            raise TypeError(f"0x{index:04X}sub{subindex} holds a number: read it with get")
        return value

    def set(self, index: int, subindex: int, value: Value) -> None:
        self.entry(index, subindex).value = value

    def restore_defaults(self, first_index: int, last_index: int) -> None:
        """Every writable value in [first_index, last_index] back to its EDS default (no hooks).

        Only parameters (writable entries) are restored: a read-only entry is the device's own
        state (serial number 0x1018:04, error register 0x1001), which no reset of communication
        may change (CiA 301 section 7.3.2.2.1: reset communication sets the communication
        parameters to their power-on values)."""
        for (index, _), entry in self._entries.items():
            if first_index <= index <= last_index and entry.access in WRITABLE:
                entry.value = entry.default

    # -- remote access (SDO, RPDO) ------------------------------------------------------------
    def readable_entry(self, index: int, subindex: int) -> Entry:
        """The entry a remote read may read, or `SdoAbort` (missing, write-only)."""
        entry = self.entry(index, subindex)
        if entry.access not in READABLE:
            raise SdoAbort(sdo_abort.READ_OF_WRITE_ONLY, entry.name)
        return entry

    def writable_entry(self, index: int, subindex: int) -> Entry:
        """The entry a remote write may write, or `SdoAbort` (missing, read-only)."""
        entry = self.entry(index, subindex)
        if entry.access not in WRITABLE:
            raise SdoAbort(sdo_abort.WRITE_TO_READ_ONLY, entry.name)
        return entry

    def read_bytes(self, index: int, subindex: int) -> bytes:
        entry = self.readable_entry(index, subindex)
        if entry.read_hook is not None:
            entry.value = entry.read_hook()
        value = entry.value
        return value if isinstance(value, bytes) else entry.codec.pack(value)

    def write_bytes(self, index: int, subindex: int, data: bytes) -> None:
        entry = self.writable_entry(index, subindex)
        check_length(entry, len(data))
        if entry.is_bytes:
            self._store(entry, bytes(data))
        else:
            self.write_value(entry, entry.codec.unpack(data)[0])

    def write_value(self, entry: Entry, value: Value) -> None:
        """A remote write of a decoded value: range check, the application's hook, store."""
        if isinstance(value, bytes):
            self._store(entry, value)
            return
        if not entry.low <= value <= entry.high:
            code = sdo_abort.VALUE_TOO_HIGH if value > entry.high else sdo_abort.VALUE_TOO_LOW
            raise SdoAbort(code, f"{entry.name}: {value} outside [{entry.low}, {entry.high}]")
        self._store(entry, value)

    def _store(self, entry: Entry, value: Value) -> None:
        if isinstance(value, bytes):
            if entry.bytes_hook is not None:
                entry.bytes_hook(value)
        elif entry.hook is not None:
            entry.hook(value)
        entry.value = value


def check_length(entry: Entry, length: int) -> None:
    """`SdoAbort` if `length` bytes cannot be written to the entry (CiA 301 0x0607001x)."""
    if entry.is_bytes:
        if length > entry.max_bytes:
            raise SdoAbort(
                sdo_abort.DATA_TYPE_LENGTH_TOO_HIGH,
                f"{entry.name} holds {entry.max_bytes} bytes, got {length}",
            )
        return
    if length != entry.codec.size:
        raise SdoAbort(
            sdo_abort.DATA_TYPE_LENGTH_MISMATCH,
            f"{entry.name} takes {entry.codec.size} bytes, got {length}",
        )

"""The module's object dictionary and its expedited SDO server.

Each entry is data: index, subindex, struct format, access, range, and the getter/setter that
connect it to the module's state. `SdoServer.on_request` turns one request frame's payload into
the response payload, always: a reply, or an abort with the CiA 301 code. Nothing raises.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from canbench.firmware.ckbot.protocol import (
    SDO,
    SDO_ABORT,
    SDO_CCS_DOWNLOAD,
    SDO_CCS_UPLOAD,
    SDO_CS_MASK,
    SDO_DLC,
    SDO_EXPEDITED,
    SDO_SIZE_INDICATED,
    SdoAbort,
    expedited_data,
    sdo_abort,
    sdo_download_response,
    sdo_upload_response,
)

#: a getter returns the value, or an abort code when the value cannot be given now
Getter = Callable[[], "int | bytes | SdoAbort"]
#: a setter takes the value as the entry's format decodes it (an int; bytes for a string) and
#: returns an abort code to refuse it, or None
Setter = Callable[[Any], SdoAbort | None]


@dataclass(frozen=True)
class OdEntry:
    index: int
    subindex: int
    name: str
    fmt: struct.Struct
    getter: Getter | None = None  # None: write-only
    setter: Setter | None = None  # None: read-only
    minimum: int | None = None
    maximum: int | None = None

    def encode(self) -> bytes | SdoAbort:
        assert self.getter is not None
        value = self.getter()
        if isinstance(value, SdoAbort | bytes):
            return value
        return self.fmt.pack(value)

    def check(self, value: int | bytes) -> SdoAbort | None:
        if isinstance(value, bytes):
            return None
        if self.minimum is not None and value < self.minimum:
            return SdoAbort.VALUE_TOO_LOW
        if self.maximum is not None and value > self.maximum:
            return SdoAbort.VALUE_TOO_HIGH
        return None


U8: Final = struct.Struct("<B")
I16: Final = struct.Struct("<h")
U16: Final = struct.Struct("<H")
U32: Final = struct.Struct("<I")
STRING4: Final = struct.Struct("<4s")


class ObjectDictionary:
    def __init__(self) -> None:
        self._entries: dict[tuple[int, int], OdEntry] = {}
        self._indices: set[int] = set()

    def add(self, entry: OdEntry) -> None:
        self._entries[(entry.index, entry.subindex)] = entry
        self._indices.add(entry.index)

    def entry(self, index: int, subindex: int) -> OdEntry | SdoAbort:
        found = self._entries.get((index, subindex))
        if found is not None:
            return found
        return SdoAbort.NO_SUBINDEX if index in self._indices else SdoAbort.NO_OBJECT

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self._entries


class SdoServer:
    """Answers expedited uploads and downloads; segmented and block transfers are aborted."""

    def __init__(self, dictionary: ObjectDictionary) -> None:
        self.dictionary = dictionary
        self.aborts = 0

    def on_request(self, data: bytes) -> bytes:
        """The response payload for one request payload (a reply or an abort)."""
        if len(data) != SDO_DLC:
            index, subindex = _address(data)
            return self._abort(index, subindex, SdoAbort.BAD_COMMAND)
        command, index, subindex, payload = SDO.unpack(data)
        specifier = command & SDO_CS_MASK
        if specifier == SDO_CCS_UPLOAD:
            return self._upload(index, subindex)
        if specifier == SDO_CCS_DOWNLOAD:
            return self._download(command, index, subindex, payload)
        if command == SDO_ABORT:
            return b""  # a client abort needs no answer
        return self._abort(index, subindex, SdoAbort.BAD_COMMAND)

    def _abort(self, index: int, subindex: int, code: SdoAbort) -> bytes:
        self.aborts += 1
        return sdo_abort(index, subindex, code)

    def _upload(self, index: int, subindex: int) -> bytes:
        entry = self.dictionary.entry(index, subindex)
        if isinstance(entry, SdoAbort):
            return self._abort(index, subindex, entry)
        if entry.getter is None:
            return self._abort(index, subindex, SdoAbort.WRITE_ONLY)
        encoded = entry.encode()
        if isinstance(encoded, SdoAbort):
            return self._abort(index, subindex, encoded)
        return sdo_upload_response(index, subindex, encoded)

    def _download(self, command: int, index: int, subindex: int, payload: bytes) -> bytes:
        entry = self.dictionary.entry(index, subindex)
        if isinstance(entry, SdoAbort):
            return self._abort(index, subindex, entry)
        if entry.setter is None:
            return self._abort(index, subindex, SdoAbort.READ_ONLY)
        if not command & SDO_EXPEDITED:
            return self._abort(index, subindex, SdoAbort.BAD_COMMAND)  # no segmented transfer
        data = expedited_data(command, payload)
        if command & SDO_SIZE_INDICATED and len(data) != entry.fmt.size:
            return self._abort(index, subindex, SdoAbort.LENGTH)
        value: int | bytes = entry.fmt.unpack(data[: entry.fmt.size])[0]
        refusal = entry.check(value) or entry.setter(value)
        if refusal is not None:
            return self._abort(index, subindex, refusal)
        return sdo_download_response(index, subindex)


def _address(data: bytes) -> tuple[int, int]:
    """Index and subindex of a short (malformed) request, as far as its bytes go."""
    index = int.from_bytes(data[1:3], "little") if len(data) >= 3 else 0
    subindex = data[3] if len(data) >= 4 else 0
    return index, subindex

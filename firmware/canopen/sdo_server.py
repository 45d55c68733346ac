"""An expedited SDO server (CiA 301 section 7.2.4): upload and download of objects up to 4 bytes.

Request (client -> server, 0x600 + id) and response (0x580 + id) are 8 bytes:

    byte 0    command: ccs/scs in bits 7-5; for initiate: n (bits 3-2) unused bytes,
              e (bit 1) expedited, s (bit 0) size indicated
    byte 1-2  index (LE), byte 3 sub-index, byte 4-7 data (or the abort code)

Every request gets exactly one answer: the confirmation, or an abort frame with the CiA 301
code (named in `sdo_abort`). Segmented and block transfers are not implemented: their requests
are answered with "unsupported access" (segmented initiate) or "command specifier not valid".
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import struct
from typing import Final

from canbench.firmware.canopen import sdo_abort
from canbench.firmware.canopen.object_dictionary import ObjectDictionary
from canbench.firmware.canopen.sdo_abort import SdoAbort

SDO_FRAME_LENGTH: Final = 8
EXPEDITED_MAX_BYTES: Final = 4
CS_SHIFT: Final = 5
# client command specifiers
CCS_DOWNLOAD_SEGMENT: Final = 0
CCS_INITIATE_DOWNLOAD: Final = 1
CCS_INITIATE_UPLOAD: Final = 2
CCS_UPLOAD_SEGMENT: Final = 3
CCS_ABORT: Final = 4
CCS_BLOCK_UPLOAD: Final = 5
CCS_BLOCK_DOWNLOAD: Final = 6
# server command bytes
SCS_INITIATE_DOWNLOAD_RESPONSE: Final = 0x60
SCS_INITIATE_UPLOAD_EXPEDITED: Final = 0x43  # scs 2, e = 1, s = 1; n goes in bits 3-2
SCS_ABORT: Final = 0x80
FLAG_EXPEDITED: Final = 0x02
FLAG_SIZE_INDICATED: Final = 0x01
UNUSED_SHIFT: Final = 2
UNUSED_MASK: Final = 0x3

_HEADER: Final = struct.Struct("<BHB")
_ABORT: Final = struct.Struct("<BHBI")


class SdoServer:
    def __init__(self, od: ObjectDictionary) -> None:
        self.od = od
        self.requests = 0
        self.aborts_sent = 0
        self.client_aborts = 0

    def on_request(self, data: bytes) -> bytes | None:
        """One request in, the response payload out (None only for a client's abort frame)."""
        self.requests += 1
        if len(data) != SDO_FRAME_LENGTH:
            padded = bytes(data[:4]).ljust(4, b"\0")
            return self._abort(padded, sdo_abort.COMMAND_SPECIFIER_NOT_VALID)
        ccs = data[0] >> CS_SHIFT
        try:
            if ccs == CCS_INITIATE_UPLOAD:
                return self._upload(data)
            if ccs == CCS_INITIATE_DOWNLOAD:
                return self._download(data)
            if ccs == CCS_ABORT:
                self.client_aborts += 1
                return None
            if ccs in (CCS_DOWNLOAD_SEGMENT, CCS_UPLOAD_SEGMENT):
                # no segmented transfer is ever in progress on an expedited-only server
                raise SdoAbort(sdo_abort.COMMAND_SPECIFIER_NOT_VALID, "no transfer in progress")
            raise SdoAbort(sdo_abort.COMMAND_SPECIFIER_NOT_VALID, f"ccs {ccs}")
        except SdoAbort as abort:
            return self._abort(data, abort.code)
        except Exception:  # a hook that failed unexpectedly must not take the node down
            return self._abort(data, sdo_abort.GENERAL_ERROR)

    def _upload(self, data: bytes) -> bytes:
        _, index, subindex = _HEADER.unpack_from(data)
        value = self.od.read_bytes(index, subindex)
        if len(value) > EXPEDITED_MAX_BYTES:
            raise SdoAbort(sdo_abort.UNSUPPORTED_ACCESS, "object too long for expedited upload")
        command = SCS_INITIATE_UPLOAD_EXPEDITED | ((EXPEDITED_MAX_BYTES - len(value)) << 2)
        return _HEADER.pack(command, index, subindex) + value.ljust(EXPEDITED_MAX_BYTES, b"\0")

    def _download(self, data: bytes) -> bytes:
        command, index, subindex = _HEADER.unpack_from(data)
        entry = self.od.entry(index, subindex)  # existence is checked before the transfer type
        if not command & FLAG_EXPEDITED:
            raise SdoAbort(sdo_abort.UNSUPPORTED_ACCESS, "segmented download not supported")
        if command & FLAG_SIZE_INDICATED:
            size = EXPEDITED_MAX_BYTES - ((command >> UNUSED_SHIFT) & UNUSED_MASK)
        else:
            size = entry.size  # size not indicated: the object's own length (CiA 301)
        self.od.write_bytes(index, subindex, bytes(data[4 : 4 + size]))
        return _HEADER.pack(SCS_INITIATE_DOWNLOAD_RESPONSE, index, subindex) + bytes(4)

    def _abort(self, data: bytes, code: int) -> bytes:
        self.aborts_sent += 1
        _, index, subindex = _HEADER.unpack_from(data)
        return _ABORT.pack(SCS_ABORT, index, subindex, code)

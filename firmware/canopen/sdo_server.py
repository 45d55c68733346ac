"""The SDO server (CiA 301 section 7.2.4): expedited, segmented and block upload and download.

Request (client -> server, 0x600 + id) and response (0x580 + id) are 8 bytes. An initiate
frame is

    byte 0    command: ccs/scs in bits 7-5; n (bits 3-2) unused bytes, e (bit 1) expedited,
              s (bit 0) size indicated
    byte 1-2  index (LE), byte 3 sub-index, byte 4-7 data, or the size, or the abort code

- expedited: up to 4 bytes in the initiate frame itself;
- segmented: initiate with the size, then segments of up to 7 bytes, byte 0 `t` (bit 4) the
  toggle, starting at 0 and alternating, `n` (bits 3-1) unused bytes, `c` (bit 0) last segment;
  a segment whose toggle did not alternate is aborted with 0x05030000;
- block: see `sdo_block.py`.

Every request gets its answer, or an abort frame with the CiA 301 code (named in
`sdo_abort`); a client's abort frame ends the transfer and is not answered. Block upload
segments go out through `outbox` (the device sends them as its TX queue takes them). A transfer
in progress that hears nothing from its client for `timeout_s` of the MCU's clock is aborted
with 0x05040000 by `poll`. A new initiate request abandons a transfer in progress (the client
started over); a segment with no transfer of its kind in progress is aborted with 0x05040001.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import struct
from collections import deque
from typing import Final

from canbench.firmware.canopen import sdo_abort
from canbench.firmware.canopen.object_dictionary import ObjectDictionary, check_length
from canbench.firmware.canopen.sdo_abort import SdoAbort
from canbench.firmware.canopen.sdo_block import BlockDownload, BlockUpload

SDO_FRAME_LENGTH: Final = 8
EXPEDITED_MAX_BYTES: Final = 4
SEGMENT_BYTES: Final = 7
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
SCS_DOWNLOAD_SEGMENT_RESPONSE: Final = 0x20
SCS_INITIATE_DOWNLOAD_RESPONSE: Final = 0x60
SCS_INITIATE_UPLOAD_EXPEDITED: Final = 0x43  # scs 2, e = 1, s = 1; n goes in bits 3-2
SCS_INITIATE_UPLOAD_SEGMENTED: Final = 0x41  # scs 2, e = 0, s = 1; the size in bytes 4-7
SCS_UPLOAD_SEGMENT: Final = 0x00
SCS_ABORT: Final = 0x80
FLAG_EXPEDITED: Final = 0x02
FLAG_SIZE_INDICATED: Final = 0x01
UNUSED_SHIFT: Final = 2
UNUSED_MASK: Final = 0x3
TOGGLE: Final = 0x10
SEGMENT_UNUSED_SHIFT: Final = 1
SEGMENT_UNUSED_MASK: Final = 0x7
LAST_SEGMENT: Final = 0x01
SDO_SERVER_TIMEOUT_S: Final = 1.0  # assumed: CANopenNode's default SDO server timeout, 1000 ms
# what the server is doing between two requests
IDLE: Final = 0
UPLOADING: Final = 1
DOWNLOADING: Final = 2
BLOCK_UPLOADING: Final = 3
BLOCK_DOWNLOADING: Final = 4

_HEADER: Final = struct.Struct("<BHB")
_SIZE: Final = struct.Struct("<BHBI")
_ABORT: Final = struct.Struct("<BHBI")


class SdoServer:
    def __init__(self, od: ObjectDictionary, timeout_s: float = SDO_SERVER_TIMEOUT_S) -> None:
        self.od = od
        self.timeout_s = timeout_s
        self.requests = 0
        self.aborts_sent = 0
        self.client_aborts = 0
        self.timeouts = 0
        #: block upload segments waiting for the TX queue, oldest first
        self.outbox: deque[bytes] = deque()
        self._state = IDLE
        self._index = 0
        self._subindex = 0
        self._data = b""  # segmented upload: the value; download: what has arrived
        self._offset = 0
        self._size: int | None = None  # download: the size the client indicated
        self._toggle = 0
        self._deadline_s = 0.0
        self._block_up: BlockUpload | None = None
        self._block_down: BlockDownload | None = None

    @property
    def busy(self) -> bool:
        """A segmented or block transfer is in progress."""
        return self._state != IDLE

    def on_request(self, data: bytes, now_s: float = 0.0) -> bytes | None:
        """One request in, the response payload out (None when none is due)."""
        self.requests += 1
        if len(data) != SDO_FRAME_LENGTH:
            padded = bytes(data[:4]).ljust(4, b"\0")
            return self._abort(padded, sdo_abort.COMMAND_SPECIFIER_NOT_VALID)
        self._deadline_s = now_s + self.timeout_s
        try:
            return self._dispatch(data)
        except SdoAbort as abort:
            return self._abort_transfer(data, abort.code)
        except Exception:  # a hook that failed unexpectedly must not take the node down
            return self._abort_transfer(data, sdo_abort.GENERAL_ERROR)

    def poll(self, now_s: float) -> bytes | None:
        """The abort frame of a transfer whose client fell silent, else None."""
        if self._state == IDLE or now_s < self._deadline_s:
            return None
        self.timeouts += 1
        return self._abort_transfer(self._multiplexer(), sdo_abort.SDO_PROTOCOL_TIMED_OUT)

    # -- dispatch -------------------------------------------------------------------------------
    def _dispatch(self, data: bytes) -> bytes | None:
        state = self._state
        if state == BLOCK_DOWNLOADING and self._block_down is not None:
            if data[0] == SCS_ABORT:  # seqno 0 with c set can only be the client's abort
                self._end_transfer()
                self.client_aborts += 1
                return None
            return self._block_download_step(self._block_down, data)
        ccs = data[0] >> CS_SHIFT
        if ccs == CCS_ABORT:
            self.client_aborts += 1
            self._end_transfer()
            return None
        if ccs == CCS_UPLOAD_SEGMENT and state == UPLOADING:
            return self._upload_segment(data)
        if ccs == CCS_DOWNLOAD_SEGMENT and state == DOWNLOADING:
            return self._download_segment(data)
        if ccs == CCS_BLOCK_UPLOAD and state == BLOCK_UPLOADING and self._block_up is not None:
            return self._block_upload_step(self._block_up, data)
        return self._initiate(ccs, data)

    def _initiate(self, ccs: int, data: bytes) -> bytes | None:
        self._end_transfer()  # a new transfer abandons the old one
        _, self._index, self._subindex = _HEADER.unpack_from(data)
        if ccs == CCS_INITIATE_UPLOAD:
            return self._initiate_upload(data)
        if ccs == CCS_INITIATE_DOWNLOAD:
            return self._initiate_download(data)
        if ccs == CCS_BLOCK_UPLOAD:
            return self._initiate_block_upload(data)
        if ccs == CCS_BLOCK_DOWNLOAD:
            return self._initiate_block_download(data)
        raise SdoAbort(sdo_abort.COMMAND_SPECIFIER_NOT_VALID, f"ccs {ccs} with no transfer")

    # -- upload ---------------------------------------------------------------------------------
    def _initiate_upload(self, data: bytes) -> bytes:
        index, subindex = self._index, self._subindex
        value = self.od.read_bytes(index, subindex)
        if 0 < len(value) <= EXPEDITED_MAX_BYTES:
            command = SCS_INITIATE_UPLOAD_EXPEDITED | ((EXPEDITED_MAX_BYTES - len(value)) << 2)
            return _HEADER.pack(command, index, subindex) + value.ljust(EXPEDITED_MAX_BYTES, b"\0")
        self._state, self._data, self._offset, self._toggle = UPLOADING, value, 0, 0
        return _SIZE.pack(SCS_INITIATE_UPLOAD_SEGMENTED, index, subindex, len(value))

    def _upload_segment(self, data: bytes) -> bytes:
        self._check_toggle(data[0])
        chunk = self._data[self._offset : self._offset + SEGMENT_BYTES]
        self._offset += len(chunk)
        command = SCS_UPLOAD_SEGMENT | self._toggle
        command |= (SEGMENT_BYTES - len(chunk)) << SEGMENT_UNUSED_SHIFT
        if self._offset >= len(self._data):
            command |= LAST_SEGMENT
            self._end_transfer()
        self._toggle ^= TOGGLE
        return bytes([command]) + chunk.ljust(SEGMENT_BYTES, b"\0")

    # -- download -------------------------------------------------------------------------------
    def _initiate_download(self, data: bytes) -> bytes:
        command, index, subindex = _HEADER.unpack_from(data)
        entry = self.od.writable_entry(index, subindex)  # existence, then access, then data
        if command & FLAG_EXPEDITED:
            if command & FLAG_SIZE_INDICATED:
                size = EXPEDITED_MAX_BYTES - ((command >> UNUSED_SHIFT) & UNUSED_MASK)
            else:  # size not indicated: the object's own length, at most the frame's (CiA 301)
                size = EXPEDITED_MAX_BYTES if entry.is_bytes else entry.size
            self.od.write_bytes(index, subindex, bytes(data[4 : 4 + size]))
        else:
            self._size = None
            if command & FLAG_SIZE_INDICATED:
                self._size = _SIZE.unpack_from(data)[3]
                check_length(entry, self._size)
            self._state, self._data, self._toggle = DOWNLOADING, b"", 0
        return _HEADER.pack(SCS_INITIATE_DOWNLOAD_RESPONSE, index, subindex) + bytes(4)

    def _download_segment(self, data: bytes) -> bytes:
        command = data[0]
        self._check_toggle(command)
        unused = (command >> SEGMENT_UNUSED_SHIFT) & SEGMENT_UNUSED_MASK
        self._data += bytes(data[1 : 1 + SEGMENT_BYTES - unused])
        entry = self.od.entry(self._index, self._subindex)
        if entry.is_bytes:  # a buffer overflows at once; a number's length is checked at the end
            check_length(entry, len(self._data))
        response = bytes([SCS_DOWNLOAD_SEGMENT_RESPONSE | self._toggle]) + bytes(7)
        self._toggle ^= TOGGLE
        if command & LAST_SEGMENT:
            self._finish_download(self._data, self._size)
        return response

    def _finish_download(self, value: bytes, size: int | None) -> None:
        if size is not None and len(value) != size:
            raise SdoAbort(
                sdo_abort.DATA_TYPE_LENGTH_MISMATCH, f"{len(value)} bytes, {size} announced"
            )
        self.od.write_bytes(self._index, self._subindex, value)
        self._end_transfer()

    def _check_toggle(self, command: int) -> None:
        if command & TOGGLE != self._toggle:
            raise SdoAbort(sdo_abort.TOGGLE_BIT_NOT_ALTERNATED)

    # -- block transfer -------------------------------------------------------------------------
    def _initiate_block_upload(self, data: bytes) -> bytes:
        value = self.od.read_bytes(self._index, self._subindex)
        transfer = BlockUpload(self._index, self._subindex, data, value)
        if transfer.switch_to_segmented:  # CiA 301: pst reached, the server may switch
            return self._initiate_upload(data)
        self._state, self._block_up = BLOCK_UPLOADING, transfer
        return transfer.initiate_response()

    def _block_upload_step(self, transfer: BlockUpload, data: bytes) -> bytes | None:
        frames = transfer.on_request(data)
        if transfer.done:
            self._end_transfer()
        if not frames:
            return None
        self.outbox.extend(frames[1:])
        return frames[0]

    def _initiate_block_download(self, data: bytes) -> bytes:
        entry = self.od.writable_entry(self._index, self._subindex)
        transfer = BlockDownload(self._index, self._subindex, data)
        if transfer.size is not None:
            check_length(entry, transfer.size)
        self._state, self._block_down = BLOCK_DOWNLOADING, transfer
        return transfer.initiate_response()

    def _block_download_step(self, transfer: BlockDownload, data: bytes) -> bytes | None:
        response = transfer.on_request(data)
        if transfer.done:
            self._finish_download(transfer.value, transfer.size)
        return response

    # -- ending -----------------------------------------------------------------------------------
    def _end_transfer(self) -> None:
        self._state = IDLE
        self._data = b""
        self._block_up = None
        self._block_down = None
        self.outbox.clear()

    def _multiplexer(self) -> bytes:
        return _HEADER.pack(0, self._index, self._subindex)

    def _abort_transfer(self, data: bytes, code: int) -> bytes:
        """The abort of a request; within a transfer it names the transfer's object."""
        multiplexer = self._multiplexer() if self._state != IDLE else data
        self._end_transfer()
        return self._abort(multiplexer, code)

    def _abort(self, data: bytes, code: int) -> bytes:
        self.aborts_sent += 1
        _, index, subindex = _HEADER.unpack_from(data)
        return _ABORT.pack(SCS_ABORT, index, subindex, code)

"""SDO block transfer (CiA 301 sections 7.2.4.3.9 to 7.2.4.3.16), the server's two sides.

Block download (ccs 6): initiate (`cc` bit 2 client CRC, `s` bit 1 size in bytes 4-7); the server
answers with its block size; the client sends segments numbered 1..blksize, byte 0 `c` (bit 7)
"no more segments" and the sequence number (bits 6-0), 7 data bytes each; after the block's
last segment (or the one with `c`) the server acknowledges the last segment it received in
sequence, and the client resends from there; the end request carries `n` (bits 4-2) unused bytes
of the last segment and the CRC of the data.

Block upload (ccs 5): initiate with the client's block size (byte 4) and protocol switch
threshold (byte 5: when the data are no longer than it, the server may answer with an ordinary
upload instead); the server answers with the size, the client says "start", the server sends a
block of segments, the client acknowledges (ack seq, next block size), ... and the server ends
with `n` and the CRC; the client confirms the end.

The CRC (`sdo_crc`) is used when both sides support it: this server always does and says so.
Abort codes: 0x05040002 block size outside 1..127, 0x05040003 sequence number 0 or beyond the
block, 0x05040004 CRC mismatch, 0x05040001 a request of another kind mid-transfer. Segments
after a lost one are ignored until the block's end, as CiA 301 has it.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import struct
from typing import Final

from canbench.firmware.canopen import sdo_abort
from canbench.firmware.canopen.sdo_abort import SdoAbort
from canbench.firmware.canopen.sdo_crc import crc16_ccitt

BLOCK_SIZE_MAX: Final = 127
SERVER_BLOCK_SIZE: Final = 127  # assumed: the server buffers a whole block before storing it
SEGMENT_BYTES: Final = 7
UPLOAD_SUBCOMMAND_MASK: Final = 0x03  # block upload: cs in bits 1-0
DOWNLOAD_SUBCOMMAND_MASK: Final = 0x01  # block download: cs in bit 0 (bit 1 is `s`)
SUB_INITIATE: Final = 0
SUB_END: Final = 1
SUB_ACK: Final = 2
SUB_START: Final = 3
FLAG_CRC: Final = 0x04
FLAG_SIZE: Final = 0x02
NO_MORE_SEGMENTS: Final = 0x80
SEQUENCE_MASK: Final = 0x7F
UNUSED_SHIFT: Final = 2
UNUSED_MASK: Final = 0x7
SCS_BLOCK_DOWNLOAD: Final = 0xA0  # scs 5
SCS_BLOCK_UPLOAD: Final = 0xC0  # scs 6
CCS_BLOCK_DOWNLOAD: Final = 6
CS_SHIFT: Final = 5

_INITIATE: Final = struct.Struct("<BHBI")
_BLOCK_SIZE: Final = struct.Struct("<BHBB3x")
_ACK: Final = struct.Struct("<BBB5x")
_END: Final = struct.Struct("<BH5x")


def _check_block_size(blksize: int) -> int:
    if not 1 <= blksize <= BLOCK_SIZE_MAX:
        raise SdoAbort(sdo_abort.INVALID_BLOCK_SIZE, f"block size {blksize}")
    return blksize


def _expect(command: int, subcommand: int, mask: int = UPLOAD_SUBCOMMAND_MASK) -> None:
    if command & mask != subcommand:
        raise SdoAbort(sdo_abort.COMMAND_SPECIFIER_NOT_VALID, f"block command {command:#04x}")


class BlockUpload:
    """The server's side of one block upload of `value`."""

    def __init__(self, index: int, subindex: int, request: bytes, value: bytes) -> None:
        _expect(request[0], SUB_INITIATE)
        self.index = index
        self.subindex = subindex
        self.value = value
        self.crc = bool(request[0] & FLAG_CRC)
        self.blksize = _check_block_size(request[4])
        threshold = request[5]
        self.switch_to_segmented = threshold != 0 and len(value) <= threshold
        self.done = False
        self._started = False
        self._ending = False
        self._block_start = 0  # offset of the block's first segment
        self._sent = 0  # segments sent in this block

    def initiate_response(self) -> bytes:
        command = SCS_BLOCK_UPLOAD | FLAG_SIZE | (FLAG_CRC if self.crc else 0)
        return _INITIATE.pack(command, self.index, self.subindex, len(self.value))

    def on_request(self, request: bytes) -> list[bytes]:
        """The frames that answer one client request (segments, the end, or none)."""
        command = request[0]
        if self._ending:
            _expect(command, SUB_END)
            self.done = True
            return []
        if not self._started:
            _expect(command, SUB_START)
            self._started = True
            return self._block()
        _expect(command, SUB_ACK)
        return self._on_ack(request[1], _check_block_size(request[2]))

    def _on_ack(self, ackseq: int, blksize: int) -> list[bytes]:
        if ackseq > self._sent:
            raise SdoAbort(sdo_abort.INVALID_SEQUENCE_NUMBER, f"ack of segment {ackseq}")
        self._block_start = min(len(self.value), self._block_start + ackseq * SEGMENT_BYTES)
        self.blksize = blksize
        if ackseq == self._sent and self._last_sent:
            self._ending = True
            return [self._end_frame()]
        return self._block()

    @property
    def _last_sent(self) -> bool:
        return self._block_start >= len(self.value)

    def _block(self) -> list[bytes]:
        """Segments 1..blksize from the block's start; the last one of the data ends it."""
        frames: list[bytes] = []
        offset = self._block_start
        for seqno in range(1, self.blksize + 1):
            chunk = self.value[offset : offset + SEGMENT_BYTES]
            offset += SEGMENT_BYTES
            last = offset >= len(self.value)
            command = seqno | (NO_MORE_SEGMENTS if last else 0)
            frames.append(bytes([command]) + chunk.ljust(SEGMENT_BYTES, b"\0"))
            if last:
                break
        self._sent = len(frames)
        return frames

    def _end_frame(self) -> bytes:
        size = len(self.value)
        last_bytes = size - SEGMENT_BYTES * ((size - 1) // SEGMENT_BYTES) if size else 0
        unused = SEGMENT_BYTES - last_bytes
        crc = crc16_ccitt(self.value) if self.crc else 0
        return _END.pack(SCS_BLOCK_UPLOAD | (unused << UNUSED_SHIFT) | SUB_END, crc)


class BlockDownload:
    """The server's side of one block download; `value` once `done`."""

    def __init__(self, index: int, subindex: int, request: bytes) -> None:
        command = request[0]
        _expect(command, SUB_INITIATE, DOWNLOAD_SUBCOMMAND_MASK)
        self.index = index
        self.subindex = subindex
        self.crc = bool(command & FLAG_CRC)
        self.size: int | None = _INITIATE.unpack_from(request)[3] if command & FLAG_SIZE else None
        self.blksize = SERVER_BLOCK_SIZE
        self.value = b""
        self.done = False
        self._data = bytearray()
        self._expected = 1
        self._complete = False  # the segment with `c` arrived in sequence: the end is next

    def initiate_response(self) -> bytes:
        command = SCS_BLOCK_DOWNLOAD | FLAG_CRC
        return _BLOCK_SIZE.pack(command, self.index, self.subindex, self.blksize)

    def on_request(self, request: bytes) -> bytes | None:
        """The acknowledgement or the end response, or None mid-block."""
        if self._complete:
            return self._end(request)
        command = request[0]
        seqno = command & SEQUENCE_MASK
        last = bool(command & NO_MORE_SEGMENTS)
        if not 1 <= seqno <= self.blksize:
            raise SdoAbort(sdo_abort.INVALID_SEQUENCE_NUMBER, f"segment {seqno}")
        if seqno == self._expected:
            self._data += request[1:8]
            self._expected += 1
            self._complete = last
        if seqno < self.blksize and not last:
            return None
        ackseq = self._expected - 1
        self._expected = 1
        return _ACK.pack(SCS_BLOCK_DOWNLOAD | SUB_ACK, ackseq, self.blksize)

    def _end(self, request: bytes) -> bytes:
        command = request[0]
        if command >> CS_SHIFT != CCS_BLOCK_DOWNLOAD:
            raise SdoAbort(sdo_abort.COMMAND_SPECIFIER_NOT_VALID, f"command {command:#04x}")
        _expect(command, SUB_END, DOWNLOAD_SUBCOMMAND_MASK)
        unused = (command >> UNUSED_SHIFT) & UNUSED_MASK
        value = bytes(self._data[: len(self._data) - unused])
        if self.crc and crc16_ccitt(value) != _END.unpack_from(request)[1]:
            raise SdoAbort(sdo_abort.CRC_ERROR)
        self.value = value
        self.done = True
        return _END.pack(SCS_BLOCK_DOWNLOAD | SUB_END, 0)

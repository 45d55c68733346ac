"""pcapng logs (Wireshark's format) for python-can: a writer and a reader, registered under
python-can's `can.io.message_writer` / `can.io.message_reader` entry points for `.pcapng`, so
`can.Logger("x.pcapng")` and `can.LogReader("x.pcapng")` work in any python-can program once
canbench is installed (python-can has no pcap support of its own: python-can issue #1403).

Layout (pcapng, IETF draft-ietf-opsawg-pcapng): one Section Header Block (byte order magic
0x1A2B3C4D, the writer's `comment` as `shb_comment`: a run puts its metadata there), one
Interface Description Block per channel (link type 227 LINKTYPE_CAN_SOCKETCAN, `if_name` the
channel, `if_tsresol` 9: nanosecond stamps), then one Enhanced Packet Block per frame holding
the Linux SocketCAN frame: CAN id with the EFF/RTR/ERR flags (32 bits, network byte order),
payload length, FD flags (FDF, BRS, ESI), two reserved bytes, data padded to 8 bytes (classic,
16-byte frame) or 64 (CAN FD, 72-byte frame). An error frame is CAN_ERR_FLAG with 8 data bytes,
as SocketCAN delivers them.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Any, BinaryIO

import can
from can.io.generic import BinaryIOMessageReader, BinaryIOMessageWriter

BYTE_ORDER_MAGIC = 0x1A2B3C4D
SHB_TYPE = 0x0A0D0D0A
IDB_TYPE = 0x00000001
EPB_TYPE = 0x00000006
LINKTYPE_CAN_SOCKETCAN = 227
OPT_END, OPT_COMMENT = 0, 1
OPT_SHB_USERAPPL = 4
OPT_IF_NAME, OPT_IF_TSRESOL = 2, 9
NS_RESOLUTION = 9  # if_tsresol: 10^-9 s
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CAN_EFF_MASK, CAN_SFF_MASK = 0x1FFFFFFF, 0x7FF
CANFD_BRS, CANFD_ESI, CANFD_FDF = 0x01, 0x02, 0x04
CLASSIC_DATA_BYTES, FD_DATA_BYTES = 8, 64
SOCKETCAN_HEADER = struct.Struct(">IBBBB")  # can_id, len, flags, res0, res1 / len8_dlc
APPLICATION = "canbench"


def _option(code: int, value: bytes) -> bytes:
    return struct.pack("<HH", code, len(value)) + value + b"\0" * (-len(value) % 4)


def _block(block_type: int, body: bytes) -> bytes:
    length = 12 + len(body)
    return struct.pack("<II", block_type, length) + body + struct.pack("<I", length)


def socketcan_frame(msg: can.Message) -> bytes:
    """The Linux `struct can_frame` / `canfd_frame` of a message (error frames included)."""
    data = bytes(msg.data or b"")
    if msg.is_error_frame:  # the error class bits (SocketCAN's) stay in the id
        can_id = CAN_ERR_FLAG | (msg.arbitration_id & CAN_EFF_MASK)
        return SOCKETCAN_HEADER.pack(can_id, 8, 0, 0, 0) + data[:8].ljust(8, b"\0")
    can_id = msg.arbitration_id & (CAN_EFF_MASK if msg.is_extended_id else CAN_SFF_MASK)
    can_id |= CAN_EFF_FLAG if msg.is_extended_id else 0
    if msg.is_remote_frame:
        return SOCKETCAN_HEADER.pack(can_id | CAN_RTR_FLAG, msg.dlc, 0, 0, 0) + bytes(8)
    if msg.is_fd:
        flags = CANFD_FDF | (CANFD_BRS if msg.bitrate_switch else 0)
        flags |= CANFD_ESI if msg.error_state_indicator else 0
        head = SOCKETCAN_HEADER.pack(can_id, len(data), flags, 0, 0)
        return head + data.ljust(FD_DATA_BYTES, b"\0")
    return SOCKETCAN_HEADER.pack(can_id, len(data), 0, 0, 0) + data.ljust(CLASSIC_DATA_BYTES, b"\0")


def message_of(packet: bytes, timestamp: float, channel: str | None) -> can.Message:
    """The python-can Message of a SocketCAN frame; ValueError for a malformed one."""
    if len(packet) < SOCKETCAN_HEADER.size:
        raise ValueError(f"a {len(packet)}-byte packet is no SocketCAN frame")
    can_id, length, flags, _, _ = SOCKETCAN_HEADER.unpack_from(packet)
    data = packet[SOCKETCAN_HEADER.size :]
    fd = len(packet) > SOCKETCAN_HEADER.size + CLASSIC_DATA_BYTES or bool(flags & CANFD_FDF)
    if length > len(data):
        raise ValueError(f"frame length {length} beyond its {len(data)} data bytes")
    extended = bool(can_id & CAN_EFF_FLAG)
    remote = bool(can_id & CAN_RTR_FLAG) and not fd
    error = bool(can_id & CAN_ERR_FLAG)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=can_id & (CAN_EFF_MASK if extended or error else CAN_SFF_MASK),
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=error,
        is_fd=fd and not error,
        bitrate_switch=bool(flags & CANFD_BRS),
        error_state_indicator=bool(flags & CANFD_ESI),
        dlc=length,
        data=None if remote else data[:length],
        channel=channel,
    )


class PcapngWriter(BinaryIOMessageWriter):
    """Writes frames as pcapng, one interface per channel, nanosecond stamps."""

    def __init__(self, file: str | Path | BinaryIO, comment: str = "", **kwargs: Any) -> None:
        super().__init__(file, mode="wb")
        options = _option(OPT_SHB_USERAPPL, APPLICATION.encode())
        if comment:
            options += _option(OPT_COMMENT, comment.encode())
        body = struct.pack("<IHHq", BYTE_ORDER_MAGIC, 1, 0, -1) + options + _option(OPT_END, b"")
        self.file.write(_block(SHB_TYPE, body))
        self._interfaces: dict[str, int] = {}

    def _interface(self, channel: Any) -> int:
        name = "" if channel is None else str(channel)
        index = self._interfaces.get(name)
        if index is None:
            index = self._interfaces[name] = len(self._interfaces)
            options = _option(OPT_IF_TSRESOL, bytes([NS_RESOLUTION]))
            options = (_option(OPT_IF_NAME, name.encode()) if name else b"") + options
            body = struct.pack("<HHI", LINKTYPE_CAN_SOCKETCAN, 0, 0) + options
            self.file.write(_block(IDB_TYPE, body + _option(OPT_END, b"")))
        return index

    def on_message_received(self, msg: can.Message) -> None:
        interface = self._interface(msg.channel)
        packet = socketcan_frame(msg)
        stamp_ns = _ns(msg.timestamp)
        head = struct.pack(
            "<IIIII", interface, stamp_ns >> 32, stamp_ns & 0xFFFFFFFF, len(packet), len(packet)
        )
        self.file.write(_block(EPB_TYPE, head + packet + b"\0" * (-len(packet) % 4)))


def _ns(stamp_s: float) -> int:
    """Integer ns of a float stamp, exactly: `stamp * 1e9` of a Unix stamp keeps only 256 ns
    steps, but its whole and fractional seconds apart are exact, and reading `ns / 10**9`
    back gives the same float."""
    whole = math.floor(stamp_s)
    return whole * 1_000_000_000 + round((stamp_s - whole) * 1e9)


class PcapngReader(BinaryIOMessageReader):
    """Reads the CAN frames of a pcapng file (SocketCAN link type; other interfaces skipped).
    A block that runs past the end of the file raises ValueError naming its byte offset."""

    def __init__(self, file: str | Path | BinaryIO, **kwargs: Any) -> None:
        super().__init__(file, mode="rb")
        self.comment: str | None = None

    def __iter__(self) -> Any:
        order = "<"
        interfaces: list[tuple[int, int, str | None]] = []  # link type, tsresol, name
        offset = 0
        while head := self.file.read(8):
            if len(head) < 8:
                raise ValueError(f"truncated block header at byte {offset}")
            block_type = struct.unpack_from("<I", head)[0]
            if block_type == SHB_TYPE:
                magic = self.file.read(4)
                order = "<" if magic == struct.pack("<I", BYTE_ORDER_MAGIC) else ">"
                length = struct.unpack_from(order + "I", head, 4)[0]
                body = magic + self.file.read(length - 16)
                interfaces = []
            else:
                length = struct.unpack_from(order + "I", head, 4)[0]
                body = self.file.read(length - 12)
            if length < 12 or len(body) != length - 12 or len(self.file.read(4)) != 4:
                raise ValueError(f"truncated or malformed block at byte {offset}")
            offset += length
            if block_type == SHB_TYPE:
                self.comment = _options(body[16:], order).get(OPT_COMMENT, b"").decode() or None
            elif block_type == IDB_TYPE:
                interfaces.append(_interface_of(body, order))
            elif block_type == EPB_TYPE:
                msg = _packet(body, order, interfaces)
                if msg is not None:
                    yield msg
        self.stop()


def _options(data: bytes, order: str) -> dict[int, bytes]:
    found: dict[int, bytes] = {}
    pos = 0
    while pos + 4 <= len(data):
        code, length = struct.unpack_from(order + "HH", data, pos)
        if code == OPT_END:
            break
        found.setdefault(code, data[pos + 4 : pos + 4 + length])
        pos += 4 + length + (-length % 4)
    return found


def _interface_of(body: bytes, order: str) -> tuple[int, int, str | None]:
    link_type = struct.unpack_from(order + "H", body)[0]
    options = _options(body[8:], order)
    resolution = options.get(OPT_IF_TSRESOL, bytes([6]))[0]
    name = options.get(OPT_IF_NAME)
    return link_type, resolution, name.decode(errors="replace") if name else None


def _packet(
    body: bytes, order: str, interfaces: list[tuple[int, int, str | None]]
) -> can.Message | None:
    interface, high, low, captured, _ = struct.unpack_from(order + "IIIII", body)
    if interface >= len(interfaces):
        raise ValueError(f"packet on interface {interface}, which is not described")
    link_type, resolution, name = interfaces[interface]
    if link_type != LINKTYPE_CAN_SOCKETCAN:
        return None
    ticks = (high << 32) | low
    units = 2 ** (resolution & 0x7F) if resolution & 0x80 else 10 ** (resolution & 0x7F)
    packet = body[20 : 20 + captured]
    return message_of(packet, ticks / units, name)  # int / int: correctly rounded

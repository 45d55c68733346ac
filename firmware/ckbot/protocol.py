"""The CKBot module protocol on its 250 kbit/s wire: identifiers, payloads, SDO and EMCY codes.

Known from CKBot's own software (REFERENCE.md s.2): heartbeat 0x700 + id once a second, the
process message 0x100 + id (int16 little-endian centidegrees, clamped to +-9000, 9001 = go
slack; on a motor module the same message is the speed, RPM x 45 within +-9000), object
dictionary entries 0x1000 / 0x1050 / 0x1051. Chosen here, where the original layout is not
published:

| identifier   | frame                                  | layout                                   |
| ------------ | -------------------------------------- | ---------------------------------------- |
| 0x000        | NMT command (CiA 301)                  | command u8, node id u8 (0 = all)         |
| 0x080 + id   | module error: CiA 301 EMCY             | code u16, error register u8, source u8.. |
| 0x100 + id   | command (position or speed)            | int16 LE                                 |
| 0x380 + id   | status (a TPDO3), off until 0x1802:05  | pos i16 cdeg, torque i16 mN m, mode, err |
| 0x580 + id   | SDO response (CiA 301)                 | cs, index u16, subindex, 4 data bytes    |
| 0x600 + id   | SDO request                            | as above                                 |
| 0x700 + id   | heartbeat                              | NMT state u8, module type u8, errors u8  |

Heartbeat byte 0 is the CiA 301 NMT state, so CANopen heartbeat consumers read it too. The
module runs the common CANopen stack (`firmware/canopen`) on its EDS (`ckbot_module.eds`): the
object dictionary is reached by CiA 301 SDO (expedited, segmented, block) with the standard abort
codes (`firmware/canopen/sdo_abort.py`), so the python `canopen` SdoClient reads and writes a
module. The command is the module's RPDO1: one shorter than two bytes is not processed (EMCY
0x8210), a longer one is used from its first two (EMCY 0x8220), each reset by the next good one;
a position beyond +-9000 is clamped to it; a speed beyond +-9000 is refused with EMCY 0x6320. EMCY
bytes 3-7 are the stack's: source (the pot fault flags), detail i16, ms since boot. Everything
here is plain `struct`: no per-frame cantools. The SDO helpers below are the host's (client).
"""

from __future__ import annotations

import enum
import struct

from canbench.firmware.canopen import cob_id, sdo_server

# NMT states and commands are the CiA 301 ones; re-exported for the CKBot host and firmware
from canbench.firmware.canopen.nmt_slave import NmtCommand as NmtCommand
from canbench.firmware.canopen.nmt_slave import NmtState as NmtState

# -- identifiers (the CiA 301 ones are named once, in firmware/canopen/cob_id.py) -------------
NMT_ID = cob_id.NMT
EMCY_BASE = cob_id.EMCY_BASE
COMMAND_BASE = 0x100  # CKBot's own process message (CiA 301 would put TIME here)
STATUS_BASE = cob_id.TPDO3_BASE  # clear of the DD drives' TPDO1/2 in the one DBC
SDO_RESPONSE_BASE = cob_id.SDO_TX_BASE
SDO_REQUEST_BASE = cob_id.SDO_RX_BASE
HEARTBEAT_BASE = cob_id.HEARTBEAT_BASE
STATUS_PERIOD_INDEX = 0x1802  # the status message's event timer (ms) is subindex 5 of it
STATUS_PERIOD_SUBINDEX = 5
NODE_ID_MIN = 1
NODE_ID_MAX = 127
NODE_ID_MASK = cob_id.NODE_ID_MASK
FUNCTION_MASK = cob_id.FUNCTION_CODE_MASK

# -- command values -------------------------------------------------------------------------
POSITION_LIMIT_CDEG = 9000
SLACK_CDEG = 9001
SPEED_LIMIT = 9000
SPEED_UNITS_PER_RPM = 45
COMMAND_DLC = 2

COMMAND = struct.Struct("<h")
HEARTBEAT = struct.Struct("<BBB")
STATUS = struct.Struct("<hhBB")
SDO = struct.Struct("<BHB4s")
EMCY = struct.Struct("<HB5s")
NMT = struct.Struct("<BB")


class ProtocolError(ValueError):
    """A value that cannot be put into a CKBot frame (bad node id, value out of range)."""


def check_node_id(node_id: int) -> int:
    if not isinstance(node_id, int) or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise ProtocolError(f"CKBot node id must be {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id!r}")
    return node_id


def node_of(arbitration_id: int) -> int:
    return arbitration_id & NODE_ID_MASK


# -- heartbeat -------------------------------------------------------------------------------
class ModuleType(enum.IntEnum):
    """Heartbeat byte 1: what the module is."""

    SERVO = 0x01
    WHEEL = 0x02


class ModuleMode(enum.IntEnum):
    """Object 0x1060."""

    POSITION = 0
    SLACK = 1
    MOTOR = 2


class ErrorFlag(enum.IntFlag):
    """Heartbeat byte 2, status byte 5 and object 0x1070."""

    NONE = 0
    POT_OPEN = 0x01  # pot reading outside its valid window (open wiper, short)
    POT_NOISY = 0x02  # pot reading too noisy to close a loop on
    TORQUE_LIMIT = 0x04  # the torque limit clipped the loop's demand this cycle
    COMMAND_REFUSED = 0x08  # the last command frame was refused (length or range)


POT_FAULTS = ErrorFlag.POT_OPEN | ErrorFlag.POT_NOISY

# -- SDO client requests (CiA 301 expedited), for the host -------------------------------------
SDO_DLC = 8
SDO_CCS_DOWNLOAD = 0x20  # client: initiate download (write)
SDO_CCS_UPLOAD = 0x40  # client: initiate upload (read)
SDO_CS_MASK = 0xE0
SDO_ABORT = sdo_server.SCS_ABORT
SDO_SCS_UPLOAD = 0x40  # server: upload response
SDO_SCS_DOWNLOAD = sdo_server.SCS_INITIATE_DOWNLOAD_RESPONSE
SDO_EXPEDITED = sdo_server.FLAG_EXPEDITED
SDO_SIZE_INDICATED = sdo_server.FLAG_SIZE_INDICATED


def sdo_upload_request(index: int, subindex: int = 0) -> bytes:
    return SDO.pack(SDO_CCS_UPLOAD, index, subindex, b"\0\0\0\0")


def sdo_download_request(index: int, subindex: int, data: bytes) -> bytes:
    """An expedited download with the size indicated (1..4 bytes)."""
    if not 1 <= len(data) <= 4:
        raise ProtocolError(f"an expedited SDO carries 1..4 bytes, not {len(data)}")
    command = SDO_CCS_DOWNLOAD | ((4 - len(data)) << 2) | SDO_EXPEDITED | SDO_SIZE_INDICATED
    return SDO.pack(command, index, subindex, data.ljust(4, b"\0"))


def sdo_abort(index: int, subindex: int, code: int) -> bytes:
    return SDO.pack(SDO_ABORT, index, subindex, int(code).to_bytes(4, "little"))


def expedited_data(command: int, payload: bytes) -> bytes:
    """The data bytes of an expedited frame (size from the n bits when indicated)."""
    if command & SDO_SIZE_INDICATED:
        return payload[: 4 - ((command >> 2) & 0x3)]
    return payload


# -- EMCY ------------------------------------------------------------------------------------
class EmcyCode(enum.IntEnum):
    """CiA 301 / CiA 402 emergency error codes used by the module."""

    NO_ERROR = 0x0000  # error reset
    PARAMETER = 0x6320  # a command value outside the protocol's range
    SENSOR = 0x7300  # the position sensor (pot) failed
    PDO_LENGTH = 0x8210  # a process message of the wrong length


ERROR_REGISTER_GENERIC = 0x01


def emcy_payload(code: int, error_register: int, detail: bytes = b"") -> bytes:
    return EMCY.pack(code, error_register, detail[:5].ljust(5, b"\0"))


# -- commands --------------------------------------------------------------------------------
def position_command(degrees: float) -> bytes:
    """Degrees to the int16 centidegree payload, clamped to +-90 degrees (+-9000)."""
    centi = round(max(-POSITION_LIMIT_CDEG, min(POSITION_LIMIT_CDEG, degrees * 100.0)))
    return COMMAND.pack(centi)


def slack_command() -> bytes:
    return COMMAND.pack(SLACK_CDEG)


def speed_command(rpm: float) -> bytes:
    """RPM to the RPM x 45 payload, clamped to +-9000 (+-200 rpm)."""
    value = round(max(-SPEED_LIMIT, min(SPEED_LIMIT, rpm * SPEED_UNITS_PER_RPM)))
    return COMMAND.pack(value)

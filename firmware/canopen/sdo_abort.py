"""SDO abort codes (CiA 301 table 22), named once, and the exception that carries one.

The object dictionary raises `SdoAbort` when an access breaks a rule; the SDO server turns it
into the abort frame. Nothing else leaves the server: a bad request is answered, never raised.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import Final

TOGGLE_BIT_NOT_ALTERNATED: Final = 0x05030000
SDO_PROTOCOL_TIMED_OUT: Final = 0x05040000
COMMAND_SPECIFIER_NOT_VALID: Final = 0x05040001
INVALID_BLOCK_SIZE: Final = 0x05040002
INVALID_SEQUENCE_NUMBER: Final = 0x05040003
CRC_ERROR: Final = 0x05040004
OUT_OF_MEMORY: Final = 0x05040005
UNSUPPORTED_ACCESS: Final = 0x06010000
READ_OF_WRITE_ONLY: Final = 0x06010001
WRITE_TO_READ_ONLY: Final = 0x06010002
OBJECT_DOES_NOT_EXIST: Final = 0x06020000
OBJECT_NOT_MAPPABLE: Final = 0x06040041
DATA_TYPE_LENGTH_MISMATCH: Final = 0x06070010
DATA_TYPE_LENGTH_TOO_HIGH: Final = 0x06070012
DATA_TYPE_LENGTH_TOO_LOW: Final = 0x06070013
SUB_INDEX_DOES_NOT_EXIST: Final = 0x06090011
VALUE_RANGE_EXCEEDED: Final = 0x06090030
VALUE_TOO_HIGH: Final = 0x06090031
VALUE_TOO_LOW: Final = 0x06090032
GENERAL_ERROR: Final = 0x08000000
CANNOT_TRANSFER: Final = 0x08000020
CANNOT_TRANSFER_DEVICE_STATE: Final = 0x08000022
NO_DATA_AVAILABLE: Final = 0x08000024

ABORT_NAMES: Final[dict[int, str]] = {
    TOGGLE_BIT_NOT_ALTERNATED: "toggle bit not alternated",
    SDO_PROTOCOL_TIMED_OUT: "SDO protocol timed out",
    COMMAND_SPECIFIER_NOT_VALID: "client/server command specifier not valid or unknown",
    INVALID_BLOCK_SIZE: "invalid block size (block mode only)",
    INVALID_SEQUENCE_NUMBER: "invalid sequence number (block mode only)",
    CRC_ERROR: "CRC error (block mode only)",
    OUT_OF_MEMORY: "out of memory",
    UNSUPPORTED_ACCESS: "unsupported access to an object",
    READ_OF_WRITE_ONLY: "attempt to read a write only object",
    WRITE_TO_READ_ONLY: "attempt to write a read only object",
    OBJECT_DOES_NOT_EXIST: "object does not exist in the object dictionary",
    OBJECT_NOT_MAPPABLE: "object cannot be mapped to the PDO",
    DATA_TYPE_LENGTH_MISMATCH: "data type does not match, length of service parameter does not",
    DATA_TYPE_LENGTH_TOO_HIGH: "data type does not match, length of service parameter too high",
    DATA_TYPE_LENGTH_TOO_LOW: "data type does not match, length of service parameter too low",
    SUB_INDEX_DOES_NOT_EXIST: "sub-index does not exist",
    VALUE_RANGE_EXCEEDED: "invalid value for parameter (download only)",
    VALUE_TOO_HIGH: "value of parameter written too high (download only)",
    VALUE_TOO_LOW: "value of parameter written too low (download only)",
    GENERAL_ERROR: "general error",
    CANNOT_TRANSFER: "data cannot be transferred or stored to the application",
    CANNOT_TRANSFER_DEVICE_STATE: "data cannot be transferred because of the present device state",
    NO_DATA_AVAILABLE: "no data available",
}


class SdoAbort(Exception):
    """An object access refused with a CiA 301 abort code."""

    def __init__(self, code: int, detail: str = "") -> None:
        self.code = code
        name = ABORT_NAMES.get(code, "abort")
        super().__init__(f"SDO abort 0x{code:08X} ({name}){': ' + detail if detail else ''}")

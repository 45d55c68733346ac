"""CiA 301 pre-defined connection set: the COB-ID of every service, named once.

A function code base plus the node id gives a node's COB-ID (`TPDO1_BASE + node_id`); NMT and
SYNC are broadcast and carry no node id. `EMCY_BASE` equals `SYNC` by design of CiA 301: the
SYNC frame is the EMCY "of node 0".
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from typing import Final

NMT: Final = 0x000
SYNC: Final = 0x080
EMCY_BASE: Final = 0x080
TIME: Final = 0x100
TPDO1_BASE: Final = 0x180
RPDO1_BASE: Final = 0x200
TPDO2_BASE: Final = 0x280
RPDO2_BASE: Final = 0x300
TPDO3_BASE: Final = 0x380
RPDO3_BASE: Final = 0x400
TPDO4_BASE: Final = 0x480
RPDO4_BASE: Final = 0x500
SDO_TX_BASE: Final = 0x580  # server -> client (the node answers here)
SDO_RX_BASE: Final = 0x600  # client -> server (the node listens here)
HEARTBEAT_BASE: Final = 0x700

TPDO_BASES: Final = (TPDO1_BASE, TPDO2_BASE, TPDO3_BASE, TPDO4_BASE)
RPDO_BASES: Final = (RPDO1_BASE, RPDO2_BASE, RPDO3_BASE, RPDO4_BASE)

NODE_ID_MIN: Final = 1
NODE_ID_MAX: Final = 127
NODE_ID_MASK: Final = 0x7F
FUNCTION_CODE_MASK: Final = 0x780


class NodeIdError(ValueError):
    """A CANopen node id outside 1..127."""


def check_node_id(node_id: int) -> int:
    if not isinstance(node_id, int) or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise NodeIdError(f"CANopen node id must be {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id!r}")
    return node_id


def function_code(cob_id: int) -> int:
    """The function code bits of an 11-bit COB-ID (the service, without the node id)."""
    return cob_id & FUNCTION_CODE_MASK


def node_of(cob_id: int) -> int:
    """The node id bits of an 11-bit COB-ID."""
    return cob_id & NODE_ID_MASK

"""Sending from a host tool on the wire: a frame the TX queue has no room for is refused (python-
can raises `CanOperationError`), and a host counts that rather than letting it end the run."""

from __future__ import annotations

import can


def queued(bus: can.BusABC, arbitration_id: int, data: bytes | bytearray) -> bool:
    """Queue a standard data frame; False when the bus refused it (TX queue full)."""
    msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
    try:
        bus.send(msg)
    except can.CanError:
        return False
    return True

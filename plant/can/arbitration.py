"""Bitwise arbitration: of the frames offered when the bus goes idle, the lowest key wins.

A dominant bit (0) overwrites a recessive one (1), so comparing arbitration keys as integers
(see `bitstream.arbitration_key`) is comparing the arbitration fields bit by bit from the MSB:
lower identifiers win, a standard frame beats an extended one with the same base identifier, and
a data frame beats a remote frame with the same identifier. Two nodes offering the same key is a
configuration error on a real bus; here the node attached first goes first, deterministically.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from canbench.plant.can.controller import TxRequest


def wins(request: TxRequest, best: TxRequest | None) -> bool:
    """True if `request` beats `best`, the winner so far among the frames offered before it
    (in attachment order; None: it is the first)."""
    return best is None or request.key < best.key

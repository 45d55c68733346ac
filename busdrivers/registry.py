"""Which simulated world `can.Bus(interface="canbench", ...)` attaches to.

A process has one active world. Scripts that never create one get a default world the first
time they open a bus; benches and test fixtures install their own with `use_world`.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from canbench.plant.world import World

_lock = threading.Lock()
_active: World | None = None


def active_world() -> World:
    global _active
    with _lock:
        if _active is None:
            _active = World()
        return _active


@contextmanager
def use_world(world: World) -> Iterator[World]:
    """Make `world` the active one inside the block, restoring the previous one after."""
    global _active
    with _lock:
        previous, _active = _active, world
    try:
        yield world
    finally:
        with _lock:
            _active = previous

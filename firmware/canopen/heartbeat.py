"""Heartbeat (CiA 301 section 7.2.8.3.2.2): a producer that sends the NMT state every 0x1017 ms,
and a consumer that watches other nodes' heartbeats against the 0x1016 consumer times.

Both are polled from the device's communication task with the MCU's own clock, so a heartbeat
leaves at most one poll period late, as from a timer-driven firmware loop.

Consumer rule (CiA 301): monitoring of a node starts with the first heartbeat received from it;
when no heartbeat arrived for longer than the consumer time, a heartbeat event is raised once;
the next heartbeat from that node re-arms the watch.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable
from typing import Final

HEARTBEAT_LENGTH: Final = 1
CONSUMER_NODE_SHIFT: Final = 16
CONSUMER_NODE_MASK: Final = 0xFF
CONSUMER_TIME_MASK: Final = 0xFFFF
MS_PER_S: Final = 1000.0


class HeartbeatProducer:
    def __init__(self, send: Callable[[int], None], period_ms: int) -> None:
        self._send = send
        self._next_s: float | None = None
        self.period_s = 0.0
        self.set_period_ms(period_ms)

    def set_period_ms(self, period_ms: int) -> None:
        """0 disables the producer; a new period starts counting now (at the next poll)."""
        self.period_s = period_ms / MS_PER_S
        self._next_s = None

    def poll(self, now_s: float, state: int) -> None:
        if self.period_s <= 0.0:
            return
        if self._next_s is None:
            self._next_s = now_s + self.period_s
            return
        if now_s >= self._next_s:
            self._send(state)
            # keep the cadence; after a long gap restart from now instead of bursting
            self._next_s += self.period_s
            if self._next_s <= now_s:
                self._next_s = now_s + self.period_s


class _Watch:
    def __init__(
        self,
        node_id: int,
        timeout_s: float,
        last_s: float | None = None,
        lost: bool = False,
        last_state: int | None = None,
    ) -> None:
        self.node_id = node_id
        self.timeout_s = timeout_s
        self.last_s = last_s  # None: not heard yet (not monitored)
        self.lost = lost
        self.last_state = last_state


class HeartbeatConsumer:
    def __init__(self, on_lost: Callable[[int], None]) -> None:
        self._on_lost = on_lost
        self._watches: dict[int, _Watch] = {}
        self.events = 0

    def configure(self, entries: list[int]) -> None:
        """Entries as in 0x1016 sub 1..n; node id 0 or time 0 disables an entry."""
        self._watches = {}
        for value in entries:
            node_id = (value >> CONSUMER_NODE_SHIFT) & CONSUMER_NODE_MASK
            time_ms = value & CONSUMER_TIME_MASK
            if node_id and time_ms:
                self._watches[node_id] = _Watch(node_id, time_ms / MS_PER_S)

    @property
    def watched_nodes(self) -> tuple[int, ...]:
        return tuple(self._watches)

    def is_lost(self, node_id: int) -> bool:
        watch = self._watches.get(node_id)
        return watch is not None and watch.lost

    def on_heartbeat(self, node_id: int, state: int, now_s: float) -> None:
        watch = self._watches.get(node_id)
        if watch is not None:
            watch.last_s = now_s
            watch.lost = False
            watch.last_state = state

    def poll(self, now_s: float) -> None:
        for watch in self._watches.values():
            if watch.last_s is None or watch.lost:
                continue
            if now_s - watch.last_s > watch.timeout_s:
                watch.lost = True
                self.events += 1
                self._on_lost(watch.node_id)

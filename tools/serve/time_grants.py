"""Lockstep time grants: how far the served world may run, given what each client allowed.

As in co-simulation's time synchronisation (SIL Kit's virtual time sync, FMI's master), every
lockstep participant says how far it may go and virtual time advances to the least of them. A
client grants by blocking: `recv(timeout)` grants `timeout` of virtual time ending early at the
next frame it receives (wake on frame), `bus.advance(s)` grants `s` outright, and a `send` that
finds the TX queue full grants until the queue has room (wake on room). A lockstep client with no
grant holds time where it is: it is working on what it was given, and whatever it sends goes out
at this instant. Observers (loggers, viewers) are not in the table: they grant time freely.

The table is plain data guarded by the server's condition variable; the server asks it for the
horizon, runs the kernel to it (stopping early when a woken grant says so), then ends every grant
that was reached or woken.
"""

from __future__ import annotations

from dataclasses import dataclass

from canbench.plant.kernel import MAX_TIME_NS

UNBOUNDED = -1  # a grant's duration without end (`recv(None)`)


@dataclass
class Grant:
    until_ns: int
    wake: int  # serve_protocol.WAKE_* bits
    woken: bool = False


class TimeGrants:
    """The lockstep clients and their grants."""

    def __init__(self) -> None:
        self._grants: dict[int, Grant | None] = {}

    @property
    def lockstep_clients(self) -> int:
        return len(self._grants)

    def join(self, client: int) -> None:
        self._grants[client] = None  # holds time until it first grants

    def leave(self, client: int) -> None:
        self._grants.pop(client, None)

    def grant(self, client: int, now_ns: int, duration_ns: int, wake: int) -> None:
        """`client` lets time run `duration_ns` past `now_ns` (UNBOUNDED: without end)."""
        if client not in self._grants:
            return
        until = MAX_TIME_NS if duration_ns == UNBOUNDED else min(now_ns + duration_ns, MAX_TIME_NS)
        self._grants[client] = Grant(until, wake)

    def horizon_ns(self) -> int | None:
        """The least grant's end; None while some lockstep client holds time (no grant, or a
        woken one not yet ended), MAX_TIME_NS with no lockstep client at all."""
        horizon = MAX_TIME_NS
        for grant in self._grants.values():
            if grant is None or grant.woken:
                return None
            horizon = min(horizon, grant.until_ns)
        return horizon

    def holders(self) -> list[int]:
        """The lockstep clients that hold time now (no grant, or one to be ended)."""
        return [client for client, grant in self._grants.items() if grant is None or grant.woken]

    def wake(self, client: int, reason: int) -> bool:
        """A frame (or room) reached `client`: its grant ends here if it asked to be woken by
        that; True if it did."""
        grant = self._grants.get(client)
        if grant is None or grant.woken or not grant.wake & reason:
            return False
        grant.woken = True
        return True

    def end_due(self, now_ns: int) -> list[int]:
        """End every grant that is woken or reached at `now_ns`; the clients to tell."""
        ended = []
        for client, grant in self._grants.items():
            if grant is not None and (grant.woken or grant.until_ns <= now_ns):
                self._grants[client] = None
                ended.append(client)
        return ended

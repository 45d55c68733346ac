"""A quadrature decoder peripheral (x4): counts A/B edges, losing those above its rate limit.

The pin side is the encoder's signed edge index (every A or B transition is one edge). The
hardware counts each edge as it happens; an input filter limits how fast edges may come, so
when the shaft turns faster than `max_edge_rate_hz` allows, the excess edges are missed and the
count falls behind the true position, as on a real decoder.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable


class QuadratureDecoder:
    def __init__(
        self,
        edge_source: Callable[[], int],
        now_s: Callable[[], float],
        *,
        max_edge_rate_hz: float = 1.0e6,
        counter_bits: int = 32,
    ) -> None:
        if not max_edge_rate_hz > 0:
            raise ValueError(f"decoder edge rate must be positive, got {max_edge_rate_hz} Hz")
        self.edge_source = edge_source
        self.now_s = now_s
        self.max_edge_rate_hz = max_edge_rate_hz
        self._modulus = 1 << counter_bits
        self._half = self._modulus >> 1
        self.missed_edges = 0
        self.reset()

    def reset(self) -> None:
        self._last_edge = self.edge_source()
        self._last_s = self.now_s()
        self._count = 0
        self._fraction = 0.0

    def read(self) -> int:
        """The signed counter value, wrapping like a hardware register of `counter_bits`."""
        edge = self.edge_source()
        now = self.now_s()
        delta = edge - self._last_edge
        # the fraction of an edge the elapsed time allows is carried, not truncated away each
        # read (1 ms at 10 kHz is 9.999... edges in floating point)
        budget = self._fraction + self.max_edge_rate_hz * (now - self._last_s)
        allowed = int(budget)
        self._fraction = budget - allowed
        if abs(delta) > allowed:
            self.missed_edges += abs(delta) - allowed
            delta = allowed if delta > 0 else -allowed
        self._last_edge = edge
        self._last_s = now
        self._count = (self._count + delta) % self._modulus
        return self._count - self._modulus if self._count >= self._half else self._count

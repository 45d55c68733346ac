"""An independent watchdog: resets its MCU unless kicked at least once per timeout."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable

from canbench.plant.kernel import NS_PER_S, EventHandle, Kernel


class Watchdog:
    def __init__(self, kernel: Kernel, timeout_s: float, on_expire: Callable[[], None]) -> None:
        if not timeout_s > 0:
            raise ValueError(f"watchdog timeout must be positive, got {timeout_s} s")
        self.kernel = kernel
        self.timeout_ns = round(timeout_s * NS_PER_S)
        self.on_expire = on_expire
        self._last_kick_ns = kernel.now_ns
        self._check: EventHandle | None = None
        self._arm(self._last_kick_ns + self.timeout_ns)

    def kick(self) -> None:
        # Kicks only record the time; the single pending check re-arms itself lazily.
        self._last_kick_ns = self.kernel.now_ns

    def _arm(self, when_ns: int) -> None:
        self._check = self.kernel.call_at(when_ns, self._on_check)

    def _on_check(self) -> None:
        deadline = self._last_kick_ns + self.timeout_ns
        if self.kernel.now_ns >= deadline:
            self._check = None
            self.on_expire()
        else:
            self._arm(deadline)

    def stop(self) -> None:
        if self._check is not None:
            self._check.cancel()
            self._check = None

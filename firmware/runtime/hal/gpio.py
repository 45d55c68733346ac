"""A GPIO line, e.g. a drive's fault output or an enable input."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable


class GpioPin:
    def __init__(self, *, initial: bool = False, on_change: Callable[[bool], None] | None = None):
        self._initial = initial
        self.on_change = on_change
        self.level = initial

    def write(self, level: bool) -> None:
        if level != self.level:
            self.level = level
            if self.on_change is not None:
                self.on_change(level)

    def read(self) -> bool:
        return self.level

    def reset(self) -> None:
        self.write(self._initial)

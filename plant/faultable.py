"""The one fault interface of every part that can fail: sensors, CAN controllers, MCUs.

The fault injector (`canbench.tools.faults`) finds a target by name and talks to it only
through these three methods; `kind` is a fault kind or a sensor mode of the `--fault` grammar
and `options` the hardware keywords its grammar table gives (`sigma_v`, `off_s`, `channel`...).
Firmware applications never see a fault except through the hardware that carries it.
Named so that it does not clash with a protocol's own fault reset (the supervisor's CiA 402
`clear_fault`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

FaultOption = float | str


@runtime_checkable
class Faultable(Protocol):
    def check_fault(self, kind: str, **options: FaultOption) -> None:
        """Raise ValueError (one line: why) if this part cannot take that fault."""

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        """Start the fault now; returns what happened, for the run's summary."""

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        """End the fault (a part repaired, a lead reconnected); returns what happened."""


def refusal(kinds: tuple[str, ...], kind: str, what: str = "faults") -> str:
    """The reason a part refuses `kind`: the kinds it does take."""
    return f"takes {what} {', '.join(kinds)}, not {kind}"

"""A simulated world: one kernel (the single virtual clock) and the named wires that share it."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import threading
import weakref
from typing import Final

from canbench.plant.can.wire import CanWire
from canbench.plant.kernel import Kernel
from canbench.plant.realtime import RealtimePacer

DEFAULT_BITRATE_BPS: Final = 500_000
#: virtual seconds per wall second, at most, of a lockstep recv on a world whose buses more than
#: one thread uses (assumed: the canopen library answers within 0.3 s of wall time, so at 10x a
#: 1 s CiA 301 SDO timeout still leaves its client 0.1 s of wall time to act)
THREADED_LOCKSTEP_RATE: Final = 10.0


class World:
    """Everything that shares one clock: wires, and whatever nodes and plants run on the kernel."""

    def __init__(self, seed: int = 0, kernel: Kernel | None = None) -> None:
        self.kernel = kernel or Kernel(seed)
        self.wires: dict[str, CanWire] = {}
        self.pacer: RealtimePacer | None = None
        #: threads that used this world's python-can buses outside its events (the interface
        #: paces a lockstep recv while more than one of them is alive)
        self.bus_threads: weakref.WeakSet[threading.Thread] = weakref.WeakSet()
        self.threaded_lockstep_rate = THREADED_LOCKSTEP_RATE

    def wire(
        self,
        channel: str,
        bitrate_bps: int | None = None,
        data_bitrate_bps: int | None = None,
    ) -> CanWire:
        """The wire on `channel`, created on first use; asking for another bitrate is an error."""
        existing = self.wires.get(channel)
        if existing is None:
            existing = CanWire(
                self.kernel,
                name=channel,
                bitrate_bps=bitrate_bps or DEFAULT_BITRATE_BPS,
                data_bitrate_bps=data_bitrate_bps,
            )
            self.wires[channel] = existing
        elif bitrate_bps is not None and bitrate_bps != existing.bitrate_bps:
            raise ValueError(
                f"channel {channel!r} runs at {existing.bitrate_bps} bit/s, not {bitrate_bps}"
            )
        return existing

    @property
    def paced(self) -> bool:
        """True from `start_realtime` (a pacer in a background thread) until `stop_realtime`."""
        return self.pacer is not None and self.pacer.running

    def start_realtime(self, rate: float = 1.0, duration_s: float = float("inf")) -> RealtimePacer:
        if self.paced:
            raise ValueError("this world is already paced in real time")
        self.pacer = RealtimePacer(self.kernel, rate)
        self.pacer.start(duration_s)
        return self.pacer

    def stop_realtime(self) -> None:
        if self.pacer is not None:
            self.pacer.stop()

"""Bus statistics from a wire tap: frames by kind, bits, load over a sliding window, latency.

Bus load is the fraction of time the bus is busy (frames and error frames, each with the
intermission after it) over the last `window_s` of virtual time; its peak is the largest value
seen at any frame end. Latency is per identifier, from the moment the frame was queued in its
sender's mailbox to its end of frame. Error frames are counted with their lengths: the bits of
every error frame (superposed flags and delimiter) and how many dominant bits the flags made.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from canbench.plant.can.bitstream import INTERMISSION_BITS
from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind
from canbench.plant.kernel import NS_PER_S


class LatencyStats:
    def __init__(self, count: int = 0, total_ns: int = 0, min_ns: int = 0, max_ns: int = 0) -> None:
        self.count = count
        self.total_ns = total_ns
        self.min_ns = min_ns
        self.max_ns = max_ns

    def add(self, latency_ns: int) -> None:
        if self.count == 0 or latency_ns < self.min_ns:
            self.min_ns = latency_ns
        self.max_ns = max(self.max_ns, latency_ns)
        self.count += 1
        self.total_ns += latency_ns

    @property
    def mean_ns(self) -> float:
        return self.total_ns / self.count if self.count else 0.0


@dataclass
class BusStatistics:
    """Attach with `BusStatistics.attach(wire)`; read the fields at any time."""

    bitrate_bps: int
    window_s: float = 0.1
    data_frames: int = 0
    remote_frames: int = 0
    fd_frames: int = 0
    error_frames: int = 0
    bits: int = 0
    busy_ns: int = 0
    first_ns: int | None = None
    last_ns: int = 0
    peak_load: float = 0.0
    error_frame_bits: int = 0
    #: dominant bits of the superposed error flags (6..12; 0 for passive flags only) -> count
    error_flag_lengths: dict[int, int] = field(default_factory=dict)
    per_id_frames: dict[int, int] = field(default_factory=dict)
    latency: dict[int, LatencyStats] = field(default_factory=dict)
    _window: deque[tuple[int, int]] = field(default_factory=deque)
    _window_busy_ns: int = 0
    _window_ns: int = field(init=False)
    _intermission_ns: int = field(init=False)

    def __post_init__(self) -> None:
        self._window_ns = round(self.window_s * NS_PER_S)
        # rounded up to whole ns, as the wire times its bits (CanWire.bit_time_ns)
        self._intermission_ns = -(-INTERMISSION_BITS * NS_PER_S // self.bitrate_bps)

    @classmethod
    def attach(cls, wire: CanWire, window_s: float = 0.1) -> BusStatistics:
        if not window_s > 0:
            raise ValueError(f"bus-load window must be positive, got {window_s} s")
        stats = cls(bitrate_bps=wire.bitrate_bps, window_s=window_s)
        wire.add_tap(stats.on_event)
        return stats

    @property
    def frames(self) -> int:
        """Every completed frame (data, remote, FD), error frames excluded."""
        return self.data_frames + self.remote_frames

    def on_event(self, event: WireEvent) -> None:
        # busy time counts the frame (or error frame) and its intermission up to the bus idle
        busy_ns = event.end_ns - event.start_ns + self._intermission_ns
        if event.kind is WireEventKind.FRAME:
            frame = event.frame
            assert frame is not None  # a completed frame's event carries its fields
            if frame.is_remote_frame:
                self.remote_frames += 1
            else:
                self.data_frames += 1
            if frame.is_fd:
                self.fd_frames += 1
            arbitration_id = frame.arbitration_id
            self.per_id_frames[arbitration_id] = self.per_id_frames.get(arbitration_id, 0) + 1
            latency = self.latency.get(arbitration_id)
            if latency is None:
                latency = self.latency[arbitration_id] = LatencyStats()
            latency.add(event.end_ns - event.queued_ns)
        else:
            self.error_frames += 1
            self.error_frame_bits += event.error_frame_bits
            flags = event.flag_dominant_bits
            self.error_flag_lengths[flags] = self.error_flag_lengths.get(flags, 0) + 1
        if self.first_ns is None:
            self.first_ns = event.start_ns
        self.last_ns = event.end_ns
        self.bits += event.bits
        self.busy_ns += busy_ns
        self._slide(event.end_ns, busy_ns)

    def _slide(self, end_ns: int, busy_ns: int) -> None:
        window_ns = self._window_ns
        self._window.append((end_ns, busy_ns))
        self._window_busy_ns += busy_ns
        while self._window and self._window[0][0] <= end_ns - window_ns:
            self._window_busy_ns -= self._window.popleft()[1]
        if end_ns >= window_ns:
            self.peak_load = max(self.peak_load, min(1.0, self._window_busy_ns / window_ns))

    def load(self, now_ns: int) -> float:
        """Bus load over the window ending at `now_ns`."""
        window_ns = self._window_ns
        busy = sum(b for end, b in self._window if end > now_ns - window_ns)
        return min(1.0, busy / window_ns)

    def mean_load(self, duration_ns: int) -> float:
        """Average load over a run of `duration_ns`."""
        return min(1.0, self.busy_ns / duration_ns) if duration_ns > 0 else 0.0

    def as_dict(self, duration_ns: int) -> dict[str, object]:
        return {
            "frames": self.frames,
            "data_frames": self.data_frames,
            "remote_frames": self.remote_frames,
            "fd_frames": self.fd_frames,
            "error_frames": self.error_frames,
            "error_frame_bits": self.error_frame_bits,
            "error_flag_lengths": {str(k): v for k, v in sorted(self.error_flag_lengths.items())},
            "bits": self.bits,
            "bus_load": round(self.mean_load(duration_ns), 6),
            "peak_load": round(self.peak_load, 6),
            "load_window_s": self.window_s,
            "latency_us": {
                f"0x{can_id:03X}": {
                    "count": s.count,
                    "mean": round(s.mean_ns / 1000, 3),
                    "min": round(s.min_ns / 1000, 3),
                    "max": round(s.max_ns / 1000, 3),
                }
                for can_id, s in sorted(self.latency.items())
            },
        }


def node_errors(wire: CanWire, now_ns: int) -> dict[str, dict[str, object]]:
    """Per node of `wire`: its counters now, their peaks, and the time it spent error-passive
    and bus-off up to `now_ns`."""
    nodes: dict[str, dict[str, object]] = {}
    for controller in wire.controllers:
        counters = controller.counters
        passive_ns, bus_off_ns = counters.time_in_states_ns(now_ns)
        nodes[controller.name] = {
            "state": counters.state.value,
            "tec": counters.tec,
            "rec": counters.rec,
            "peak_tec": counters.peak_tec,
            "peak_rec": counters.peak_rec,
            "error_passive_s": passive_ns / NS_PER_S,
            "bus_off_s": bus_off_ns / NS_PER_S,
        }
    return nodes

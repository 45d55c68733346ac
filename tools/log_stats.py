"""Statistics of a recorded log: bus load over time, per-identifier rates, response latency.

A log holds each frame's end-of-frame time but not its length on the wire, so the bus time of a
frame is recomputed from its exact bitstream (`frame_bits`, stuff bits included) at the given
bitrate: the frame occupied the bus over [t_end - bits / bitrate, t_end]. Error frames occupy at
least ERROR_FRAME_BITS (the log does not say at which bit the frame was broken).

Latency from queueing to end of frame needs the sender's queue time, which a log does not hold;
what a log does give is the response latency of request/response pairs (end of request to end of
response): SDO requests 0x600+n and their answers 0x580+n are paired automatically, others are
named with `pairs`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can

from canbench.plant.can.bitstream import ERROR_FRAME_BITS, FrameError, frame_bits
from canbench.tools.log_reader import ReadReport, read_log

DEFAULT_BITRATE_BPS = 500_000
DEFAULT_WINDOW_S = 0.1
SDO_REQUEST_BASE = 0x600  # CiA 301 SDO client -> server
SDO_RESPONSE_BASE = 0x580  # CiA 301 SDO server -> client
NODE_ID_MAX = 127
#: a bin covering less than this fraction of its window is too short to count for the peak
MIN_PEAK_BIN_COVERAGE = 0.5
#: candump logs stamp to 1 us, and float Unix stamps resolve ~0.2 us
TIMESTAMP_RESOLUTION_S = 1e-6
#: bus-load bins at most: a window so short that a log needs more is refused, not allocated
MAX_LOAD_BINS = 100_000


class LogStatsError(ValueError):
    """Bad statistics options (bitrate, window, pair): one clear line."""


@dataclass(slots=True)
class IdStats:
    """Traffic of one identifier: count, bytes, periods between consecutive frames."""

    arbitration_id: int
    is_extended: bool
    frames: int = 0
    bits: int = 0
    first_s: float = 0.0
    last_s: float = 0.0
    period_sum_s: float = 0.0
    period_sq_sum_s2: float = 0.0
    period_min_s: float = math.inf
    period_max_s: float = 0.0

    def add(self, t_s: float, bits: int) -> None:
        if self.frames:
            period = t_s - self.last_s
            self.period_sum_s += period
            self.period_sq_sum_s2 += period * period
            self.period_min_s = min(self.period_min_s, period)
            self.period_max_s = max(self.period_max_s, period)
        else:
            self.first_s = t_s
        self.frames += 1
        self.bits += bits
        self.last_s = t_s

    @property
    def rate_hz(self) -> float | None:
        """Frames per second between the first and the last frame (None with one frame)."""
        span = self.last_s - self.first_s
        return (self.frames - 1) / span if self.frames > 1 and span > 0 else None

    @property
    def mean_period_s(self) -> float | None:
        return self.period_sum_s / (self.frames - 1) if self.frames > 1 else None

    @property
    def period_jitter_s(self) -> float | None:
        """Standard deviation of the period."""
        n = self.frames - 1
        if n < 2:
            return None
        mean = self.period_sum_s / n
        return math.sqrt(max(0.0, self.period_sq_sum_s2 / n - mean * mean))


@dataclass(slots=True)
class PairLatency:
    """End of request to end of its response, for one (request id, response id) pair."""

    request_id: int
    response_id: int
    latencies_s: list[float] = field(default_factory=list)
    unanswered: int = 0

    @property
    def count(self) -> int:
        return len(self.latencies_s)


@dataclass(slots=True)
class LogStats:
    bitrate_bps: int
    window_s: float
    start_s: float = 0.0
    end_s: float = 0.0
    frames: int = 0
    error_frames: int = 0
    bits: int = 0
    busy_s: float = 0.0
    bad_frames: int = 0
    per_id: dict[tuple[int, bool], IdStats] = field(default_factory=dict)
    #: busy seconds per window-long bin from start_s
    busy_bins_s: list[float] = field(default_factory=list)
    #: frames per bin, per identifier
    id_bins: dict[tuple[int, bool], list[int]] = field(default_factory=dict)
    latency: dict[tuple[int, int], PairLatency] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return max(0.0, self.end_s - self.start_s)

    @property
    def mean_load(self) -> float:
        return min(1.0, self.busy_s / self.duration_s) if self.duration_s > 0 else 0.0

    def load_series(self) -> list[tuple[float, float, float]]:
        """(bin start s from the log start, load 0..1, coverage 0..1) per bin."""
        series = []
        for index, busy in enumerate(self.busy_bins_s):
            last = index == len(self.busy_bins_s) - 1
            remaining = self.duration_s - index * self.window_s
            covered = remaining if last else min(self.window_s, remaining)
            coverage = min(1.0, max(0.0, covered) / self.window_s)
            load = min(1.0, busy / covered) if covered > 0 else 0.0
            series.append((index * self.window_s, load, coverage))
        return series

    @property
    def peak_load(self) -> float:
        full = [load for _, load, cov in self.load_series() if cov >= MIN_PEAK_BIN_COVERAGE]
        if not full:  # a log shorter than half a window: its mean is all there is
            return self.mean_load
        return max(full)


def parse_pair(text: str) -> tuple[int, int]:
    """'0x020:0x021' -> (0x020, 0x021)."""
    try:
        request, response = (int(part, 0) for part in text.split(":"))
    except ValueError:
        raise LogStatsError(
            f"a latency pair is REQUEST_ID:RESPONSE_ID such as 0x601:0x581, not {text!r}"
        ) from None
    return request, response


def compute_stats(
    messages: Iterable[can.Message],
    *,
    bitrate_bps: int = DEFAULT_BITRATE_BPS,
    window_s: float = DEFAULT_WINDOW_S,
    pairs: Sequence[tuple[int, int]] = (),
) -> LogStats:
    if not 0 < bitrate_bps <= 1_000_000:
        raise LogStatsError(f"bitrate must be 1..1000000 bit/s, got {bitrate_bps}")
    if not window_s > 0:
        raise LogStatsError(f"bus-load window must be positive, got {window_s} s")
    stats = LogStats(bitrate_bps=bitrate_bps, window_s=window_s)
    frames = list(messages)
    if not frames:
        return stats
    spans = [(msg, _bits(msg, stats)) for msg in frames]
    stats.start_s = min(msg.timestamp - bits / bitrate_bps for msg, bits in spans)
    stats.end_s = max(msg.timestamp for msg in frames)
    # a bin under TIMESTAMP_RESOLUTION_S past the last full one is rounding of the stamps, not time
    if not math.isfinite(stats.duration_s / window_s):
        raise LogStatsError(f"the log's timestamps span {stats.duration_s:g} s: no bus load")
    bin_count = max(1, math.ceil((stats.duration_s - TIMESTAMP_RESOLUTION_S) / window_s))
    if bin_count > MAX_LOAD_BINS:
        shortest = stats.duration_s / MAX_LOAD_BINS
        raise LogStatsError(
            f"a {window_s:g} s window cuts this {stats.duration_s:g} s log into {bin_count}"
            f" bins, more than {MAX_LOAD_BINS}: use --window {shortest:.3g} or longer"
        )
    stats.busy_bins_s = [0.0] * bin_count
    for msg, bits in spans:
        _add_frame(stats, msg, bits, bin_count)
    _pair_latencies(stats, frames, pairs)
    return stats


def _bits(msg: can.Message, stats: LogStats) -> int:
    if msg.is_error_frame:
        return ERROR_FRAME_BITS
    try:
        return frame_bits(
            msg.arbitration_id,
            bytes(msg.data),
            is_extended=msg.is_extended_id,
            is_remote=msg.is_remote_frame,
            dlc=msg.dlc if msg.is_remote_frame else None,
            is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch,
            error_state_indicator=msg.error_state_indicator,
        ).total_bits
    except FrameError:
        stats.bad_frames += 1  # a frame no controller sends: counted, not timed
        return 0


def _add_frame(stats: LogStats, msg: can.Message, bits: int, bin_count: int) -> None:
    end = msg.timestamp - stats.start_s
    busy = bits / stats.bitrate_bps
    stats.bits += bits
    stats.busy_s += busy
    _spread(stats.busy_bins_s, end - busy, end, stats.window_s)
    if msg.is_error_frame:
        stats.error_frames += 1
        return
    stats.frames += 1
    key = (msg.arbitration_id, msg.is_extended_id)
    per_id = stats.per_id.get(key)
    if per_id is None:
        per_id = stats.per_id[key] = IdStats(msg.arbitration_id, msg.is_extended_id)
        stats.id_bins[key] = [0] * bin_count
    per_id.add(msg.timestamp, bits)
    stats.id_bins[key][min(bin_count - 1, int(end / stats.window_s))] += 1


def _spread(bins: list[float], start: float, end: float, window_s: float) -> None:
    """Add the interval [start, end] to the bins it overlaps, in proportion."""
    first = max(0, int(start / window_s))
    last = min(len(bins) - 1, int(end / window_s))
    for index in range(first, last + 1):
        lo = max(start, index * window_s)
        hi = min(end, (index + 1) * window_s) if index < len(bins) - 1 else end
        if hi > lo:
            bins[index] += hi - lo


def _pair_latencies(
    stats: LogStats, frames: Sequence[can.Message], pairs: Sequence[tuple[int, int]]
) -> None:
    seen = {msg.arbitration_id for msg in frames if not msg.is_error_frame}
    chosen = list(pairs)
    for node_id in range(1, NODE_ID_MAX + 1):
        request, response = SDO_REQUEST_BASE + node_id, SDO_RESPONSE_BASE + node_id
        if request in seen and response in seen and (request, response) not in chosen:
            chosen.append((request, response))
    by_request = {request: response for request, response in chosen}
    by_response = {response: request for request, response in chosen}
    waiting: dict[int, float] = {}
    for request, response in chosen:
        stats.latency[(request, response)] = PairLatency(request, response)
    for msg in frames:
        if msg.is_error_frame or msg.is_extended_id:
            continue
        can_id = msg.arbitration_id
        if can_id in by_request:
            if can_id in waiting:
                stats.latency[(can_id, by_request[can_id])].unanswered += 1
            waiting[can_id] = msg.timestamp
        if can_id in by_response:
            request = by_response[can_id]
            sent = waiting.pop(request, None)
            if sent is not None:
                stats.latency[(request, can_id)].latencies_s.append(msg.timestamp - sent)
    for request in waiting:
        stats.latency[(request, by_request[request])].unanswered += 1


def log_stats(
    path: str | Path,
    *,
    bitrate_bps: int = DEFAULT_BITRATE_BPS,
    window_s: float = DEFAULT_WINDOW_S,
    pairs: Sequence[tuple[int, int]] = (),
    report: ReadReport | None = None,
) -> LogStats:
    """Statistics of the log at `path`; raises LogReadError for an unreadable file, and puts
    what the reader skipped into `report`."""
    frames = read_log(path, report)
    return compute_stats(frames, bitrate_bps=bitrate_bps, window_s=window_s, pairs=pairs)


def _id_text(can_id: int, extended: bool) -> str:
    return f"0x{can_id:08X}" if extended else f"0x{can_id:03X}"


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e3:.3f}"


def format_stats(
    stats: LogStats,
    names: Mapping[tuple[int, bool], str] | None = None,
    *,
    bitrate_source: str = "",
) -> str:
    """The statistics as plain aligned tables; `bitrate_source` says where the bitrate came
    from ("from the log's metadata (x.log.meta.json)")."""
    names = names or {}
    lines = [
        f"duration      {stats.duration_s:.6f} s",
        f"bitrate       {stats.bitrate_bps} bit/s {bitrate_source}".rstrip(),
        f"frames        {stats.frames}",
        f"error frames  {stats.error_frames}",
        f"bus load      {stats.mean_load * 100:.2f} % mean, {stats.peak_load * 100:.2f} % peak"
        f" ({stats.window_s:g} s windows)",
    ]
    if stats.bad_frames:
        lines.append(f"bad frames    {stats.bad_frames} (impossible on a CAN bus, not timed)")
    lines += ["", _id_table(stats, names)]
    if stats.latency:
        lines += ["", _latency_table(stats, names)]
    series = stats.load_series()
    if len(series) > 1:
        lines += ["", "bus load over time", f"{'from s':>10} {'load %':>8}"]
        lines += [f"{start:10.3f} {load * 100:8.2f}" for start, load, _ in series]
    return "\n".join(lines)


def _id_table(stats: LogStats, names: Mapping[tuple[int, bool], str]) -> str:
    header = (
        f"{'id':<11} {'message':<22} {'frames':>7} {'rate Hz':>9} {'period ms':>10}"
        f" {'min ms':>8} {'max ms':>8} {'jitter ms':>9} {'load %':>7}"
    )
    rows = [header]
    for key in sorted(stats.per_id):
        s = stats.per_id[key]
        load = s.bits / stats.bitrate_bps / stats.duration_s if stats.duration_s > 0 else 0.0
        rate = "-" if s.rate_hz is None else f"{s.rate_hz:.2f}"
        period_min = None if s.frames < 2 else s.period_min_s
        period_max = None if s.frames < 2 else s.period_max_s
        rows.append(
            f"{_id_text(*key):<11} {names.get(key, '-'):<22} {s.frames:>7} {rate:>9}"
            f" {_ms(s.mean_period_s):>10} {_ms(period_min):>8} {_ms(period_max):>8}"
            f" {_ms(s.period_jitter_s):>9} {load * 100:>7.2f}"
        )
    return "\n".join(rows)


def _latency_table(stats: LogStats, names: Mapping[tuple[int, bool], str]) -> str:
    rows = [
        f"{'request -> response':<24} {'count':>6} {'mean ms':>9} {'min ms':>8} {'max ms':>8}"
        f" {'unanswered':>10}"
    ]
    for (request, response), pair in sorted(stats.latency.items()):
        values = pair.latencies_s
        mean = sum(values) / len(values) if values else None
        label = f"{_id_text(request, False)} -> {_id_text(response, False)}"
        rows.append(
            f"{label:<24} {pair.count:>6} {_ms(mean):>9} {_ms(min(values, default=None)):>8}"
            f" {_ms(max(values, default=None)):>8} {pair.unanswered:>10}"
        )
    return "\n".join(rows)

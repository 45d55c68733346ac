"""A log's bitrate, learned without flags, and where it came from.

In order: `--bitrate` as given; the metadata sidecar a canbench run writes beside its log
(`x.log.meta.json`, checked against the log's size); the DBC's `Baudrate` attribute; inference
from the frames. Inference is exact for a log with back-to-back frames: the wire puts a frame
right after the previous one's intermission, so its end-of-frame stamp is later by exactly its
own length (`frame_bits`, stuff bits and intermission included) over the bitrate. No frame can
be shorter than its gap, so the true bitrate is the slowest standard one at which every frame
fits its gap, and back-to-back pairs meet it with equality (within the stamps' resolution). A
log without such pairs cannot tell: the caller says so and asks for `--bitrate`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from canbench.plant.can.bitstream import FrameError
from canbench.tools.log_reader import message_frame_bits

#: bitrates CAN buses run at (CiA 102 plus the common 83.333k and 800k); inference picks one
STANDARD_BITRATES_BPS = (
    10_000,
    20_000,
    50_000,
    83_333,
    100_000,
    125_000,
    250_000,
    500_000,
    800_000,
    1_000_000,
)
#: stamp resolution: candump writes 1 us, and a float Unix stamp resolves about 0.24 us
STAMP_TOLERANCE_S = 1.5e-6
MIN_BACK_TO_BACK = 3  # pairs that must meet a bitrate exactly for inference to name it
SIDECAR_SUFFIX = ".meta.json"
SIDECAR_KIND = "canbench log metadata"


class BitrateUnknown(ValueError):
    """Nothing tells a log's bitrate: one line asking for --bitrate."""


@dataclass(frozen=True)
class Bitrate:
    bitrate_bps: int
    source: str  # said to the user: "from the log's metadata (x.log.meta.json)"


def sidecar_path(log: Path) -> Path:
    """Where a run writes a log's metadata: beside it, `NAME.meta.json`."""
    return log.with_name(log.name + SIDECAR_SUFFIX)


def sidecar(log: Path, *, bitrate_bps: int, channel: str, epoch_s: float) -> dict[str, Any]:
    """The metadata a recorder writes once its log is complete (`log_bytes` is its size)."""
    return {
        "kind": SIDECAR_KIND,
        "version": 1,
        "log": log.name,
        "log_bytes": log.stat().st_size,
        "channel": channel,
        "bitrate_bps": bitrate_bps,
        "epoch_s": epoch_s,
    }


def read_sidecar(log: Path) -> dict[str, Any] | None:
    """The log's metadata if its sidecar exists, parses and matches the log's size."""
    path = sidecar_path(log)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict) or data.get("kind") != SIDECAR_KIND:
        return None
    try:
        if data.get("log_bytes") != log.stat().st_size:
            return None  # the log was changed or replaced after the run: not its metadata
    except OSError:
        return None
    rate = data.get("bitrate_bps")
    return data if isinstance(rate, int) and 0 < rate <= 1_000_000 else None


def dbc_bitrate(db: Any) -> int | None:
    """The DBC's bus bitrate (`BA_ "Baudrate"`, or cantools' bus), if it names exactly one."""
    rates = {bus.baudrate for bus in getattr(db, "buses", ()) if bus.baudrate}
    attribute = db.dbc.attributes.get("Baudrate") if getattr(db, "dbc", None) else None
    if attribute is not None and isinstance(attribute.value, int | float) and attribute.value > 0:
        rates.add(int(attribute.value))
    return rates.pop() if len(rates) == 1 else None


def infer_bitrate(messages: Sequence[can.Message]) -> tuple[int, int] | None:
    """(bitrate, back-to-back pairs that meet it) from frame spacing, or None."""
    pairs = list(_gaps(messages))
    if len(pairs) < MIN_BACK_TO_BACK:
        return None
    for rate in STANDARD_BITRATES_BPS:  # slowest first: the first that fits is the one
        if all(gap >= bits / rate - STAMP_TOLERANCE_S for gap, bits in pairs):
            exact = sum(1 for gap, bits in pairs if abs(gap - bits / rate) <= STAMP_TOLERANCE_S)
            return (rate, exact) if exact >= MIN_BACK_TO_BACK else None
    return None


def _gaps(messages: Sequence[can.Message]) -> list[tuple[float, int]]:
    """(end-to-end gap s, bits of the later frame) for consecutive frames with no error frame
    between them (an error frame's length on the wire depends on who flags it)."""
    out = []
    previous: can.Message | None = None
    for msg in messages:
        if msg.is_error_frame:
            previous = None
            continue
        bits = _bits(msg)
        if previous is not None and bits:
            gap = msg.timestamp - previous.timestamp
            if math.isfinite(gap) and gap > 0:
                out.append((gap, bits))
        previous = msg
    return out


def _bits(msg: can.Message) -> int:
    try:
        return message_frame_bits(msg).total_bits
    except FrameError:
        return 0


def learn_bitrate(
    log: Path,
    messages: Sequence[can.Message],
    *,
    given_bps: int | None = None,
    db: Any = None,
    dbc_name: str = "the DBC",
) -> Bitrate:
    """The log's bitrate and its source; raises BitrateUnknown when nothing tells."""
    if given_bps is not None:
        return Bitrate(given_bps, "from --bitrate")
    meta = read_sidecar(log)
    if meta is not None:
        return Bitrate(meta["bitrate_bps"], f"from the log's metadata ({sidecar_path(log).name})")
    from_dbc = dbc_bitrate(db) if db is not None else None
    if from_dbc is not None:
        return Bitrate(from_dbc, f"from the Baudrate of {dbc_name}")
    inferred = infer_bitrate(messages)
    if inferred is not None:
        rate, exact = inferred
        return Bitrate(rate, f"inferred from {exact} back-to-back frames")
    raise BitrateUnknown(
        f"cannot tell the bitrate of {log}: no metadata beside it ({sidecar_path(log).name}),"
        f" no Baudrate in {dbc_name}, no back-to-back frames to infer it from; give --bitrate"
    )

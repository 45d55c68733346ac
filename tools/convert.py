"""`canbench convert IN OUT`: a log from one format into another, frame for frame.

The input is read as untrusted (`log_reader`), so what it skips is counted and reported; the
output is written whole or not at all (`WireRecorder`'s writers, beside the path, renamed on
success), and the input's metadata sidecar, if it has one, follows the log.
"""

from __future__ import annotations

import errno
import json
from dataclasses import dataclass
from pathlib import Path

from canbench.tools.bitrate import read_sidecar, sidecar, sidecar_path
from canbench.tools.log_reader import ReadReport, read_log
from canbench.tools.output_files import OutputFile, atomic_output
from canbench.tools.output_paths import check_outputs
from canbench.tools.recorder import (
    DEFAULT_EPOCH_S,
    LogWriteError,
    open_writer,
    writes_error_frames,
)


@dataclass
class ConvertReport:
    frames: int
    read: ReadReport


def convert_log(source: Path, target: Path) -> ConvertReport:
    """Write every readable frame of `source` to `target` (format by extension)."""
    check_outputs({"log": target}, inputs={"log": source})
    meta = read_sidecar(source)
    report = ReadReport(source)
    metadata = {k: meta[k] for k in ("bitrate_bps", "channel", "epoch_s")} if meta else {}
    output = OutputFile(target)
    try:
        writer = open_writer(output.write_path, metadata.get("epoch_s", DEFAULT_EPOCH_S), metadata)
    except (ValueError, NotImplementedError) as exc:
        output.discard()
        raise LogWriteError(errno.EINVAL, f"cannot log to {target}: {exc}") from exc
    frames = 0
    try:
        errors = writes_error_frames(writer)
        for msg in read_log(source, report):
            if errors or not msg.is_error_frame:
                writer.on_message_received(msg)
                frames += 1
        writer.stop()
    except BaseException:
        writer.stop()
        output.discard()
        raise
    output.commit()
    if meta is not None and not output.in_place:
        with atomic_output(sidecar_path(target)) as partial:
            partial.write_text(json.dumps(sidecar(target, **metadata), indent=2) + "\n")
    return ConvertReport(frames, report)

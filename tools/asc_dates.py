"""ASC dates, the one place canbench touches python-can's ASC internals.

The ASC format has no time-zone field. python-can dates a header with the wall clock and its
trigger block with the first frame, in local time, and reads dates back as local time. canbench
writes both in UTC from the run's virtual epoch (so a seed's logs are byte-identical in every
time zone) and reads them back as UTC. Both overrides rest on python-can's private methods
`ASCWriter._format_header_datetime` and `ASCReader._datetime_to_timestamp`;
`hil_tests/test_asc_dates.py` checks them, so an upgrade that changes them fails there, loudly.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import TextIO

import can


class EpochAscWriter(can.ASCWriter):
    """An ASC writer dating its header and trigger block with the virtual epoch in UTC, and
    starting the trigger block at virtual time zero, so ASC timestamps count from it as the
    other formats' do."""

    def __init__(self, file: str | Path | TextIO, *, epoch_s: float) -> None:
        self._epoch_date = datetime.fromtimestamp(epoch_s, UTC)
        super().__init__(file)
        self.log_event("Start of measurement", epoch_s)  # opens the trigger block at the epoch

    def _format_header_datetime(self, dt: datetime) -> str:
        return super()._format_header_datetime(self._epoch_date)


def asc_start_s(reader: can.ASCReader) -> float:
    """The absolute instant an ASC file's relative stamps count from: its `date`, read as UTC
    (0.0 when the file has none or it does not parse)."""
    date = getattr(reader, "date", None)
    if not date:
        return 0.0
    try:
        local_s = reader._datetime_to_timestamp(date)  # python-can's parser, local time
    except ValueError:
        return 0.0
    return datetime.fromtimestamp(local_s).replace(tzinfo=UTC).timestamp()

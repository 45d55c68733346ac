"""A `.db` log written in the calling thread, in python-can's SQLite schema.

python-can's `SqliteWriter` writes from a background thread and, when stopped while its queue
holds more than one batch, leaves the rest unwritten (a run kept 1,002-2,004 of 2,113 frames, a
different count each time). This writer inserts rows as they come, in the same table and
columns (`can.SqliteReader` reads it), and commits on `stop()`: every frame, deterministically.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import can
from can.io.generic import MessageWriter

TABLE_NAME = "messages"
BATCH_ROWS = 1000  # rows per executemany: bounded memory, few round trips
_SCHEMA = f"""CREATE TABLE IF NOT EXISTS {TABLE_NAME} (
    ts REAL, arbitration_id INTEGER, extended INTEGER, remote INTEGER, error INTEGER,
    dlc INTEGER, data BLOB)"""
_INSERT = f"INSERT INTO {TABLE_NAME} VALUES (?, ?, ?, ?, ?, ?, ?)"


class SqliteLogWriter(MessageWriter):
    """Every message becomes one row of `messages`; `stop()` writes the last rows and commits."""

    def __init__(self, file: str | Path, **kwargs: Any) -> None:
        self._conn = sqlite3.connect(str(file))
        self._conn.execute(_SCHEMA)
        self._rows: list[tuple[float, int, bool, bool, bool, int, bytes]] = []
        self.num_frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        self._rows.append(
            (
                msg.timestamp,
                msg.arbitration_id,
                msg.is_extended_id,
                msg.is_remote_frame,
                msg.is_error_frame,
                msg.dlc,
                bytes(msg.data),
            )
        )
        if len(self._rows) >= BATCH_ROWS:
            self._flush()

    def _flush(self) -> None:
        try:
            self._conn.executemany(_INSERT, self._rows)
        except sqlite3.Error as exc:
            raise OSError(f"SQLite: {exc}") from exc
        self.num_frames += len(self._rows)
        self._rows.clear()

    def stop(self) -> None:
        if self._conn is None:
            return
        try:
            self._flush()
            self._conn.commit()
        finally:
            self._conn.close()
            self._conn = None  # type: ignore[assignment]

"""The sweep's journal: JSON lines, one row per finished trial, flushed as each arrives.

The first line is the header: the sweep's definition and the build that started it. Each later
line is one flat row. A sweep that is killed leaves every finished row readable (at worst a torn
last line, which reading skips and resuming cuts off), so `--resume` runs only the trials the
journal lacks. CSV and Parquet files are written from the journal at the end.

Output names: `--out s.jsonl` is the journal itself; `--out s.csv` or `--out s.parquet` keeps the
journal beside it as `s.jsonl`. Logs of failed trials go to `s.failed/trial-N.log`.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TextIO

JOURNAL_SUFFIX = ".jsonl"
TABLE_SUFFIXES = (".csv", ".parquet")
FORMAT = "canbench-sweep/1"


class JournalError(ValueError):
    """A journal or results file that cannot be used as asked: one line, exit 2."""


def journal_path(out: Path) -> Path:
    if out.suffix.lower() == JOURNAL_SUFFIX:
        return out
    if out.suffix.lower() in TABLE_SUFFIXES:
        return out.with_suffix(JOURNAL_SUFFIX)
    raise JournalError(f"--out {out}: expected a .jsonl, .csv or .parquet file")


def failed_logs_folder(out: Path) -> Path:
    return out.with_suffix(".failed")


class Journal:
    """An open journal, appended to; every row is flushed before `append` returns."""

    def __init__(self, path: Path, stream: TextIO) -> None:
        self.path = path
        self._stream = stream

    @classmethod
    def create(cls, path: Path, definition: Mapping[str, Any], build: Mapping[str, str]) -> Journal:
        stream = _open(path, "x")  # an existing journal fails here: never overwritten
        header = {"format": FORMAT, "definition": definition, "build": build}
        stream.write(json.dumps(header) + "\n")
        stream.flush()
        return cls(path, stream)

    @classmethod
    def resume(
        cls, path: Path, definition: Mapping[str, Any], build: Mapping[str, str]
    ) -> tuple[Journal, list[dict[str, Any]]]:
        """Reopen for appending; returns it and the rows it holds. The definition and the build
        must be the journal's own: rows of another sweep or code would not mix."""
        header, rows, good_bytes = read_journal(path)
        if header["definition"] != json.loads(json.dumps(definition)):
            raise JournalError(f"{path} holds another sweep's rows (definition differs)")
        for key in ("version", "commit"):
            if header["build"].get(key) != build.get(key):
                raise JournalError(
                    f"{path} was written by canbench {key} {header['build'].get(key)}, "
                    f"this is {build.get(key)}"
                )
        with path.open("r+b") as raw:  # cut a line torn by a kill
            raw.truncate(good_bytes)
        return cls(path, _open(path, "a")), rows

    def append(self, row: Mapping[str, Any]) -> None:
        self._stream.write(json.dumps(row) + "\n")
        self._stream.flush()

    def close(self) -> None:
        self._stream.close()


def _open(path: Path, mode: str) -> TextIO:
    try:
        return path.open(mode, encoding="utf-8")
    except OSError as exc:
        raise JournalError(f"cannot open journal {path}: {exc.strerror}") from None


def read_journal(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """Header, rows and the length in bytes of the complete lines."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise JournalError(f"cannot read {path}: {exc.strerror}") from None
    lines = data.split(b"\n")
    complete = lines[:-1]  # the part after the last newline is torn (or empty)
    try:
        header = json.loads(complete[0]) if complete else None
    except ValueError:
        header = None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise JournalError(f"{path} is not a canbench sweep journal")
    rows = []
    for line in complete[1:]:
        try:
            rows.append(json.loads(line))
        except ValueError:
            raise JournalError(f"{path}: a damaged row inside the journal") from None
    return header, rows, len(data) - len(lines[-1])


# -- tables ------------------------------------------------------------------------------------
def columns(rows: Iterable[Mapping[str, Any]]) -> list[str]:
    """Every field of any row, in first-seen order."""
    seen: dict[str, None] = {}
    for row in rows:
        seen.update(dict.fromkeys(row))
    return list(seen)


def _cell(value: Any) -> Any:
    """Lists become JSON text in tables: their length and element type vary between rows."""
    return json.dumps(value) if isinstance(value, list) else value


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    names = columns(rows)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=names, restval="", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if v is None else _cell(v) for k, v in row.items()})
    path.write_text(buffer.getvalue(), encoding="utf-8")


def write_parquet(rows: list[dict[str, Any]], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = columns(rows)
    table = pa.table({name: _arrow_column([row.get(name) for row in rows]) for name in names})
    pq.write_table(table, path)


def _arrow_column(values: list[Any]) -> Any:
    """One Arrow array; a column mixing ints and floats (a metric that came out whole in some
    rows) is stored as float, anything else mixed as JSON text."""
    import pyarrow as pa

    cells = [_cell(v) for v in values]
    kinds = {type(v) for v in cells if v is not None}
    if kinds <= {int, float} and float in kinds:
        cells = [None if v is None else float(v) for v in cells]
    elif len(kinds) > 1:
        cells = [None if v is None else json.dumps(v) for v in cells]
    return pa.array(cells)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a journal, a CSV or a Parquet file written by a sweep."""
    suffix = path.suffix.lower()
    if not path.is_file():
        raise JournalError(f"no sweep results at {path}")
    if suffix == JOURNAL_SUFFIX:
        return read_journal(path)[1]
    if suffix == ".csv":
        with path.open(encoding="utf-8", newline="") as stream:
            return [
                {k: (None if v == "" else v) for k, v in r.items()} for r in csv.DictReader(stream)
            ]
    if suffix == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise JournalError(
                "reading Parquet needs pyarrow: pip install 'canbench[cluster]'"
            ) from None
        return pq.read_table(path).to_pylist()
    raise JournalError(f"{path}: expected a .jsonl, .csv or .parquet file")


def trial_row(path: Path, trial: int) -> dict[str, Any]:
    for row in read_rows(path):
        if int(row["trial"]) == trial:
            return row
    raise JournalError(f"{path} has no trial {trial}")

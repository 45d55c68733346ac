"""Output files that are whole or absent: write beside the target, rename over it on success.

A log, summary or plot is written to a hidden partial file in the target's folder and renamed
onto the target only when it is complete (`os.replace` is atomic within one file system). An
input given again as an output (`replay victim.log --log victim.log`) is therefore read to its
end before anything replaces it, and a run that dies leaves the previous file untouched.

A target that is not a regular file (a device such as /dev/full or /dev/null, a pipe) cannot be
replaced by renaming: it is written in place.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PARTIAL_MARK = ".partial"


def is_special(path: Path) -> bool:
    """True for an existing target that is not a regular file (device, pipe, socket)."""
    try:
        return path.exists() and not path.is_file() and not path.is_dir()
    except OSError:
        return False


def partial_path(path: Path) -> Path:
    """The hidden sibling written first: `.NAME.partialPID` plus NAME's own suffixes, so
    writers that choose the format by extension (`.log.gz`, `.png`) choose the same one."""
    target = Path(os.path.realpath(path))
    suffixes = "".join(target.suffixes[-2:]) if target.suffix == ".gz" else target.suffix
    return target.with_name(f".{target.name}{PARTIAL_MARK}{os.getpid()}{suffixes}")


class OutputFile:
    """One output: `write_path` to write to, `commit()` to publish it, `discard()` to drop it."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.in_place = is_special(self.path)
        self.write_path = self.path if self.in_place else partial_path(self.path)
        self._done = False

    def commit(self) -> None:
        """Rename the finished partial file onto the target (nothing to do when in place)."""
        if self._done:
            return
        self._done = True
        if not self.in_place:
            os.replace(self.write_path, os.path.realpath(self.path))

    def discard(self) -> None:
        """Remove the partial file; the target keeps what it had before."""
        if self._done:
            return
        self._done = True
        if not self.in_place:
            with contextlib.suppress(OSError):  # never written, or on a read-only disk
                self.write_path.unlink()


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """`with atomic_output(p) as tmp:` write `tmp`; it becomes `p` only if the block succeeds."""
    output = OutputFile(path)
    try:
        yield output.write_path
    except BaseException:
        output.discard()
        raise
    output.commit()

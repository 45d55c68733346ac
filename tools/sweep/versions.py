"""What a worker runs: canbench's version, the core build and the git commit of its sources.

Rows record all three; a worker whose version or commit differs from the sweep's own is refused,
since its rows would not be re-runnable from this checkout. The core build (compiled or pure
Python) may differ: both write the same bytes (hil_tests/test_compiled_core.py).
"""

from __future__ import annotations

import functools
import importlib.metadata
import subprocess
from pathlib import Path

from canbench.tools.build_info import core_build

UNKNOWN = "unknown"
GIT_TIMEOUT_S = 5.0


@functools.cache
def package_version() -> str:
    try:
        return importlib.metadata.version("canbench")
    except importlib.metadata.PackageNotFoundError:
        return UNKNOWN


@functools.cache
def git_commit() -> str:
    """The commit of the sources this process imported, `+dirty` if they differ from it.

    Known only where canbench runs from a git checkout (an editable install); an installed
    copy says `unknown`, even inside a checkout's folder (a `.venv` there): its files are not
    the tracked ones.
    """
    here = Path(__file__).resolve()
    try:
        _git(here.parent, "ls-files", "--error-unmatch", here.name)
        head = _git(here.parent, "rev-parse", "HEAD")
        dirty = _git(here.parent, "status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return UNKNOWN
    return head + ("+dirty" if dirty else "")


def _git(folder: Path, *args: str) -> str:
    done = subprocess.run(
        ["git", "-C", str(folder), *args],
        capture_output=True,
        text=True,
        timeout=GIT_TIMEOUT_S,
        check=True,
    )
    return done.stdout.strip()


def build_identity() -> dict[str, str]:
    """The fields a row records about the code that produced it."""
    return {"version": package_version(), "core": core_build(), "commit": git_commit()}


def mismatch(expected: dict[str, str], actual: dict[str, str]) -> str | None:
    """Why a worker is refused (its version or commit differs), or None."""
    for key in ("version", "commit"):
        if expected.get(key) != actual.get(key):
            return f"worker runs canbench {key} {actual.get(key)}, the sweep {expected.get(key)}"
    return None

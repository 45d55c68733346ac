"""Output paths checked before anything runs: formats, folders that take a file, collisions.

Every command that writes files (`run`, `replay`, `stats`) names its outputs and inputs here
first, so a path that cannot work is one line and exit 2 before any simulated time passes, not
a lost summary after the run: an unknown log or plot format, a missing or read-only folder, a
directory in the way, an output that is also an input, two outputs that are the same file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Mapping
from importlib.util import find_spec
from pathlib import Path

from canbench.tools.bitrate import sidecar_path
from canbench.tools.output_files import is_special

#: a `.gz` log compresses one of these text formats (python-can's `Logger` refuses the others)
GZIP_FORMATS = (".asc", ".csv", ".log", ".trc", ".txt")
#: formats python-can writes only with an optional package installed
#: suffix -> (the package python-can needs for it, the canbench extra that brings it)
OPTIONAL_FORMAT_PACKAGES = {".mf4": ("asammdf", "mf4")}


class OutputPathError(ValueError):
    """An output path that cannot be written as asked: one clear line."""


def log_formats() -> list[str]:
    """Every log suffix a run can write (python-can's writers and registered plugins)."""
    from can.io.logger import MESSAGE_WRITERS, _update_writer_plugins

    _update_writer_plugins()
    return sorted(MESSAGE_WRITERS)


def log_format_problem(path: Path) -> str | None:
    """Why `path`'s suffix is no log format we can write, or None."""
    suffixes = [s.lower() for s in path.suffixes]
    formats = log_formats()
    if suffixes[-1:] == [".gz"]:
        inner = suffixes[-2] if len(suffixes) >= 2 else ""
        if inner not in GZIP_FORMATS:
            return f"gzip works on {', '.join(GZIP_FORMATS)} logs only, not {inner or 'none'!r}"
        return None
    suffix = path.suffix.lower()
    if suffix not in formats:
        known = ", ".join(formats)
        return f"unknown log format {suffix or '(no extension)'!r} (use one of {known})"
    package, extra = OPTIONAL_FORMAT_PACKAGES.get(suffix, (None, None))
    if package is not None and find_spec(package) is None:
        return (
            f"the {suffix} format needs the {package} package, which is not installed "
            f"(pip install 'canbench[{extra}]')"
        )
    return None


def plot_format_problem(path: Path) -> str | None:
    """Why matplotlib cannot save a figure as `path`, or None."""
    from matplotlib.backend_bases import FigureCanvasBase

    kinds = FigureCanvasBase.get_supported_filetypes()
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in kinds:
        return f"unknown plot format {suffix or '(no extension)'!r} (use one of {', '.join(kinds)})"
    return None


FORMAT_CHECKS = {"log": log_format_problem, "plot": plot_format_problem}


def check_outputs(
    outputs: Mapping[str, Path | None], inputs: Mapping[str, Path | None] | None = None
) -> None:
    """Raise OutputPathError for the first output (by role: "log", "summary", "plot", ...) that
    cannot be written, or that is an input or another output."""
    given = {role: Path(path) for role, path in outputs.items() if path is not None}
    if "log" in given and not is_special(given["log"]):  # the recorder's metadata beside it
        given["log metadata"] = sidecar_path(given["log"])
    for role, path in given.items():
        _check_one(role, path)
    seen: dict[tuple[object, ...], str] = {
        _identity(Path(path)): f"input {role}"
        for role, path in (inputs or {}).items()
        if path is not None
    }
    for role, path in given.items():
        key = _identity(path)
        if key in seen:
            raise OutputPathError(f"{role} {path} is the same file as the {seen[key]}")
        seen[key] = role


def _check_one(role: str, path: Path) -> None:
    check = FORMAT_CHECKS.get(role)
    problem = check(path) if check is not None else None
    if problem is not None:
        raise OutputPathError(f"cannot write {role} {path}: {problem}")
    if path.is_dir():
        raise OutputPathError(f"cannot write {role} {path}: it is a folder")
    if path.exists() and not path.is_file():
        return  # a device or a pipe (/dev/null, /dev/full) is written in place, as given
    folder = Path(os.path.realpath(path)).parent
    if not folder.is_dir():
        raise OutputPathError(f"cannot write {role} {path}: no folder {folder}")
    try:
        handle, probe = tempfile.mkstemp(dir=folder, prefix=".canbench-probe-")
    except OSError as exc:
        raise OutputPathError(f"cannot write {role} {path}: {exc.strerror}") from None
    os.close(handle)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def _identity(path: Path) -> tuple[object, ...]:
    """The same file under any name: device and inode when it exists, else its real path."""
    try:
        status = path.stat()
    except OSError:
        return ("path", os.path.realpath(path))
    return ("inode", status.st_dev, status.st_ino)

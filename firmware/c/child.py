"""Runs of C firmware in a child process: sanitizer and coverage builds, the hang guard.

An AddressSanitizer build cannot be loaded into an uninstrumented CPython unless the sanitizer's
runtime is preloaded, and a sanitizer error aborts the whole process: so the run happens in a
child (`python -m canbench.tools.cli firmware run ...` with the runtime in LD_PRELOAD), and the
parent turns what the child wrote into one line and exit 2. The child also arms the hang guard:
a call into the firmware that runs `hang_after_s` of wall time past its task's budget ends the
child with the task's name (hal_glue.c). Coverage builds run there too, so that gcov's counts
are written when the child exits.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from canbench.firmware.c.loader import CHILD_ENV, COPIES_ENV, HANG_ENV

HANG_MARKER: Final = "canbench-hang: "
ASAN_OPTIONS: Final = "detect_leaks=0:halt_on_error=1:abort_on_error=0:allocator_may_return_null=1"
UBSAN_OPTIONS: Final = "print_stacktrace=1:halt_on_error=1"
_REPORT_START = re.compile(
    r"==\d+==ERROR: (AddressSanitizer|UndefinedBehaviorSanitizer)|runtime error:"
)
_FIRST_FRAME = re.compile(r"#\d+ 0x[0-9a-f]+ in (\S+) (\S+?\.[ch]:\d+)")


class FirmwareRunError(ValueError):
    """A firmware run that failed: the sanitizer's finding, a hang, a crash. One line, exit 2."""


@dataclass(frozen=True)
class ChildResult:
    returncode: int
    stdout: str
    stderr: str


def sanitizer_runtime(compiler: list[str]) -> str:
    """The path of the compiler's libasan, for LD_PRELOAD."""
    result = subprocess.run(
        [*compiler, "-print-file-name=libasan.so"], capture_output=True, text=True, check=False
    )
    path = result.stdout.strip()
    if result.returncode != 0 or not os.path.isabs(path) or not os.path.exists(path):
        raise FirmwareRunError(f"{compiler[0]} has no AddressSanitizer runtime (libasan.so)")
    return path


def child_environment(manifest: dict[str, Any], hang_after_s: float) -> dict[str, str]:
    env = dict(os.environ)
    env[CHILD_ENV] = "1"
    env[HANG_ENV] = repr(hang_after_s)
    if manifest.get("asan"):
        env["LD_PRELOAD"] = sanitizer_runtime(list(manifest.get("compiler") or ["cc"]))
        env["ASAN_OPTIONS"] = ASAN_OPTIONS
        env["UBSAN_OPTIONS"] = UBSAN_OPTIONS
    return env


def run_child(argv: list[str], manifest: dict[str, Any], hang_after_s: float) -> ChildResult:
    """`canbench ARGV` in a child process prepared for this build."""
    env = child_environment(manifest, hang_after_s)
    with tempfile.TemporaryDirectory(prefix="canbench-firmware-") as copies:
        env[COPIES_ENV] = copies
        result = subprocess.run(
            [sys.executable, "-m", "canbench.tools.cli", *argv],
            capture_output=True,
            text=True,
            check=False,
            env=env,
        )
    return ChildResult(result.returncode, result.stdout, result.stderr)


def sanitizer_report(stderr: str) -> list[str]:
    """The sanitizer's first report: from its first line to its SUMMARY line."""
    lines = stderr.splitlines()
    for start, line in enumerate(lines):
        if _REPORT_START.search(line):
            for end in range(start, len(lines)):
                if lines[end].startswith("SUMMARY:"):
                    return lines[start : end + 1]
            return lines[start:]
    return []


def failure(result: ChildResult, sources: list[str], hang_after_s: float) -> str | None:
    """One line saying why the child failed, or None if it did not."""
    hang = [line for line in result.stderr.splitlines() if line.startswith(HANG_MARKER)]
    if hang:
        task = hang[-1][len(HANG_MARKER) :]
        return f"firmware task {task} hung: still running {hang_after_s} s past its budget"
    report = sanitizer_report(result.stderr)
    if report:
        return f"{_kind(report[0])} at {_where(report, sources)}"
    if result.returncode != 0:
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        last = lines[-1] if lines else f"exit status {result.returncode}"
        return f"the firmware run failed ({last.removeprefix('canbench: error: ')})"
    return None


def _kind(first_line: str) -> str:
    """ "AddressSanitizer: heap-buffer-overflow" (the addresses and registers left out)."""
    if "runtime error:" in first_line:
        return "UndefinedBehaviorSanitizer: " + first_line.split("runtime error:", 1)[1].strip()
    kind = first_line.split("ERROR: ", 1)[1].strip()
    return re.split(r" on (unknown )?address | at pc ", kind)[0]


def _where(report: list[str], sources: list[str]) -> str:
    """The first stack frame in the firmware's own sources (file:line in function)."""
    names = {Path(source).name for source in sources}
    for line in report:
        match = _FIRST_FRAME.search(line)
        if match and Path(match.group(2).rsplit(":", 1)[0]).name in names:
            return f"{match.group(2)} in {match.group(1)}"
    runtime_error = re.search(r"(\S+\.[ch]:\d+):\d+: runtime error", report[0])
    return runtime_error.group(1) if runtime_error else "no frame in the firmware's sources"

"""gcov's line counts of a `--coverage` firmware build, after one or more runs.

The counts (.gcda) are written beside the objects when the process that ran the firmware exits
(a coverage build runs in a child process, so each run adds its counts); `coverage_report`
asks gcov for each of the firmware's own sources (not the HAL glue) and prints, per file, the
lines executed out of the executable ones, then every line never executed with its text.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from canbench.firmware.c.child import FirmwareRunError
from canbench.firmware.c.loader import read_manifest

NEVER: str = "#####"
NOT_CODE: str = "-"


def _gcov(compiler: list[str]) -> str:
    """gcov matching the compiler (gcc-12 -> gcov-12), else the plain one."""
    name = Path(compiler[0]).name if compiler else "gcc"
    candidates = [name.replace("gcc", "gcov")] if "gcc" in name else []
    for candidate in [*candidates, "gcov"]:
        if shutil.which(candidate):
            return candidate
    raise FirmwareRunError("gcov not found on PATH: cannot read the coverage counts")


def _counts(gcov: str, obj: Path) -> list[tuple[str, int, str]]:
    """(count field, line number, text) of each source line, from `gcov -t`."""
    result = subprocess.run(
        [gcov, "-t", "-o", str(obj.parent), str(obj)], capture_output=True, text=True, check=False
    )
    if result.returncode != 0:
        raise FirmwareRunError(f"gcov failed on {obj.name}: {result.stderr.strip()[:200]}")
    rows = []
    for line in result.stdout.splitlines():
        parts = line.split(":", 2)
        if len(parts) == 3 and parts[1].strip().isdigit() and int(parts[1]) > 0:
            rows.append((parts[0].strip(), int(parts[1]), parts[2]))
    return rows


def coverage_report(build_dir: Path) -> str:
    manifest = read_manifest(build_dir)
    if not manifest.get("coverage"):
        raise FirmwareRunError(f"{build_dir}: not a --coverage build")
    sources = [str(s) for s in manifest.get("sources", [])]
    objects = [Path(build_dir) / o for o in manifest.get("objects", [])][: len(sources)]
    if not any(obj.with_suffix(".gcda").is_file() for obj in objects):
        raise FirmwareRunError(f"{build_dir}: no counts yet (run it: canbench firmware run DIR)")
    gcov = _gcov(list(manifest.get("compiler") or []))
    out: list[str] = []
    for source, obj in zip(sources, objects, strict=True):
        rows = _counts(gcov, obj) if obj.with_suffix(".gcda").is_file() else []
        code = [row for row in rows if row[0] != NOT_CODE]
        never = [row for row in code if row[0].startswith(NEVER)]
        done = len(code) - len(never)
        share = 100.0 * done / len(code) if code else 0.0
        out.append(f"{source}: {done} of {len(code)} lines executed ({share:.1f} %)")
        out += [f"  {number:5d} never: {text.rstrip()}" for _count, number, text in never]
    return "\n".join(out) + "\n"

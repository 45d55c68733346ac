"""Which modules mypyc compiles: those whose source carries `MARKER`, the line right after the
module docstring, so that whoever edits one sees the compiled core's rules apply to it
(CONTRIBUTING.md, "The compiled core"). There is no list anywhere else: setup.py loads this
file by its path (canbench is not installed while it builds) and the rules test
(hil_tests/test_compiled_rules.py) checks exactly the marked files. Standard library only, for
the same reason.
"""

from __future__ import annotations

from pathlib import Path

MARKER = '# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")'


def is_marked(source: str) -> bool:
    """True if the module's text carries the marker as a line of its own."""
    return MARKER in source.splitlines()


def marked_sources(root: Path, folders: list[str]) -> list[str]:
    """The marked modules under `folders` of `root`, as sorted POSIX paths relative to it."""
    found = [
        path.relative_to(root).as_posix()
        for folder in folders
        for path in (root / folder).rglob("*.py")
        if "__pycache__" not in path.parts and is_marked(path.read_text(encoding="utf-8"))
    ]
    return sorted(found)

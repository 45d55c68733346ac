"""The grammar table as text: the `--help` text and the fault kinds section of docs/FAULTS.md.

`python -m canbench.tools.faults docs/FAULTS.md` rewrites that section between its markers;
`hil_tests/test_fault_grammar.py` fails when the file and the table disagree.
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

from canbench.tools.faults.grammar import AT, EXAMPLES, KINDS, SENSOR, SENSOR_MODES, Key, Kind

BEGIN = "<!-- fault kinds: generated from canbench.tools.faults.grammar; do not edit -->"
END = "<!-- end of fault kinds -->"
WIDTH = 100
_HEAD = """\
fault specs (--fault SPEC, repeatable): KIND:TARGET[:FIELD...]; FIELD is key=value or a mode;
'@T' on any field means at=T; without a time a fault acts at once."""


def usage(kind: Kind) -> str:
    """`drop:WIRE [id=IDS] ...`: the kind, its target, its keys (required ones bare)."""
    target = kind.target[:-1].upper() + (":MODE" if kind.target == SENSOR else "")
    keys = [_field(key, key.name in kind.required) for key in kind.keys]
    return " ".join([f"{kind.name}:{target}", *keys])


def _field(key: Key, required: bool) -> str:
    text = "@T" if key.name == "at" else f"{key.name}={key.value.placeholder}"
    return text if required else f"[{text}]"


def _values() -> dict[str, str]:
    """Each value placeholder and its meaning, once."""
    found = {AT.value.placeholder: AT.value.meaning}
    for kind in KINDS.values():
        for key in kind.keys:
            found.setdefault(key.value.placeholder, key.value.meaning)
    return found


def help_text() -> str:
    """What `canbench run --help` shows after its usage line."""
    lines = [_HEAD]
    for kind in KINDS.values():
        lines += textwrap.wrap(usage(kind), WIDTH, initial_indent="  ", subsequent_indent="      ")
        lines.append(f"      {kind.summary}")
    modes = " | ".join(
        f"{m.name}" + "".join(f"[:{k}=]" for k in m.keys) for m in SENSOR_MODES.values()
    )
    lines += textwrap.wrap(f"MODE: {modes}", WIDTH, initial_indent="  ", subsequent_indent="      ")
    values = "; ".join(f"{name}: {meaning}" for name, meaning in _values().items())
    lines += textwrap.wrap(values, WIDTH, initial_indent="  ", subsequent_indent="  ")
    lines += textwrap.wrap("examples: " + "  ".join(EXAMPLES), WIDTH, subsequent_indent="    ")
    return "\n".join(lines)


def markdown() -> str:
    """The fault kinds section of docs/FAULTS.md: kinds, sensor modes, keys, values."""
    rows = ["| spec | what it does |", "| --- | --- |"]
    cell = _cell
    rows += [f"| `{cell(usage(kind))}` | {cell(kind.summary)} |" for kind in KINDS.values()]
    rows += ["", "| sensor mode | keys | what it does |", "| --- | --- | --- |"]
    for mode in SENSOR_MODES.values():
        keys = ", ".join(f"`{key}=`" for key in mode.keys) or "—"
        rows.append(f"| `{mode.name}` | {keys} | {mode.summary} |")
    rows += ["", "| key | of | value | meaning | default |", "| --- | --- | --- | --- | --- |"]
    for key, kinds in _keys().items():
        default = key.default or ("required" if _required(key, kinds) else "—")
        rows.append(
            f"| `{key.name}=` | {', '.join(kinds)} | {cell(key.value.placeholder)} |"
            f" {cell(key.meaning)} | {cell(default)} |"
        )
    rows += ["", "| value | meaning |", "| --- | --- |"]
    rows += [f"| {cell(name)} | {cell(meaning)} |" for name, meaning in _values().items()]
    return "\n".join([BEGIN, *rows, END])


def _cell(text: str) -> str:
    """Text for a Markdown table cell: a bar would end the cell."""
    return text.replace("|", "\\|")


def _keys() -> dict[Key, list[str]]:
    """Every distinct key and the kinds that take it."""
    found: dict[Key, list[str]] = {}
    for kind in KINDS.values():
        for key in kind.keys:
            found.setdefault(key, []).append(kind.name)
    return found


def _required(key: Key, kinds: list[str]) -> bool:
    return all(key.name in KINDS[name].required for name in kinds)


def with_section(document: str) -> str:
    """The document with its generated section replaced by the table's present text."""
    head, found, rest = document.partition(BEGIN)
    _, ended, tail = rest.partition(END)
    if not (found and ended):
        raise ValueError(f"the document has no {BEGIN!r} ... {END!r} section")
    return head + markdown() + tail


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m canbench.tools.faults DOC.md", file=sys.stderr)
        return 2
    path = Path(argv[0])
    try:
        path.write_text(with_section(path.read_text(encoding="utf-8")), encoding="utf-8")
    except (OSError, ValueError) as exc:
        print(f"reference: {exc}", file=sys.stderr)
        return 2
    return 0

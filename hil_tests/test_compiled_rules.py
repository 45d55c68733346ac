"""The compiled core's rules (CONTRIBUTING.md, "The compiled core", gives each rule's reason),
checked on exactly the modules that carry the marker line of `canbench.tools.compiled_core`:
the files setup.py hands to mypyc. Each rule is a function of parsed sources returning its
offences, and each is shown catching a deliberately broken example below, so that a rule that
finds nothing in the tree has been seen to find something.

Two parameter sets are built outside a constructor (each with its reason in `KNOWN`), so that
a new offence fails at once and a fixed one must leave the list (the test fails on a stale entry
too).
"""

from __future__ import annotations

import ast
import builtins
import functools
import re
from pathlib import Path

import pytest

from canbench.tools.compiled_core import MARKER, marked_sources

REPO = Path(__file__).resolve().parents[1]
LAYER_FOLDERS = ["plant", "firmware", "busdrivers", "tools", "hil_tests/pytest_plugin"]
UPPER_CASE = re.compile(r"_?[A-Z][A-Z0-9_]*")
#: functions that run once per object or per module: building objects there costs nothing per event
ONCE = {"<module>", "__init__", "__post_init__"}
#: bases a compiled class may have besides the compiled modules' own classes and exceptions
STANDARD_BASES = {"Enum", "IntEnum", "enum.Enum", "enum.IntEnum", "Protocol"}

Sources = dict[str, str]  # path: text


@functools.cache
def marked() -> Sources:
    return {
        path: (REPO / path).read_text(encoding="utf-8")
        for path in marked_sources(REPO, LAYER_FOLDERS)
    }


def parsed(sources: Sources) -> dict[str, ast.Module]:
    return {path: parse(text) for path, text in sources.items()}


@functools.cache
def parse(text: str) -> ast.Module:
    return ast.parse(text)


def scoped_nodes(tree: ast.Module):
    """Every node with the name of the innermost function around it (a class body runs once,
    where the class is defined, so it keeps the scope around it)."""

    def visit(node: ast.AST, scope: str):
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, ast.FunctionDef) else scope
            yield child, scope
            yield from visit(child, inner)

    yield from visit(tree, "<module>")


def is_dataclass(node: ast.ClassDef) -> bool:
    return any("dataclass" in ast.unparse(d) for d in node.decorator_list)


# --- the rules: each takes the parsed sources, returns its offences as "path: what" ---------


def marker_misplaced(sources: Sources) -> list[str]:
    """The marker is the line right after the module docstring, where an editor looks."""
    offences = []
    for path, tree in parsed(sources).items():
        first = tree.body[0] if tree.body else None
        if not (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)):
            offences.append(f"{path}: no module docstring")
        elif sources[path].splitlines()[first.end_lineno : first.end_lineno + 1] != [MARKER]:
            offences.append(f"{path}: the marker is not right after the docstring")
    return offences


def plain_constants(sources: Sources) -> list[str]:
    """Module-level UPPER_CASE names are Final (a C literal or static, not a dict lookup)."""
    offences = []
    for path, tree in parsed(sources).items():
        for node in tree.body:
            if isinstance(node, ast.Assign):
                names = [t.id for t in node.targets if isinstance(t, ast.Name)]
                value = node.value
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                if "Final" in ast.unparse(node.annotation):
                    continue
                names, value = [node.target.id], node.value
            else:
                continue
            is_typevar = isinstance(value, ast.Call) and ast.unparse(value.func) == "TypeVar"
            offences += [
                f"{path}: {name}" for name in names if UPPER_CASE.fullmatch(name) and not is_typevar
            ]
    return offences


def dataclasses_built_per_event(sources: Sources) -> list[str]:
    """A dataclass of the compiled modules is built only once per object or module: mypyc
    leaves a dataclass's generated __init__ interpreted."""
    classes = {
        node.name
        for tree in parsed(sources).values()
        for node in ast.walk(tree)
        if isinstance(node, ast.ClassDef) and is_dataclass(node)
    }
    return sorted(
        {
            f"{path}: {node.func.id} in {scope}"
            for path, tree in parsed(sources).items()
            for node, scope in scoped_nodes(tree)
            if isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in classes
            and scope not in ONCE
            and not scope.startswith("load_")
        }
    )


def round_calls(sources: Sources) -> list[str]:
    """No `round(x)` but once per object or module: compiled, it is a call through the builtins
    module (about 700 instructions); `round_half_even` gives the same int inline. `round(x, n)`
    (a float to n digits, for a report) has no inline counterpart and is left alone."""
    return sorted(
        {
            f"{path}: round in {scope}"
            for path, tree in parsed(sources).items()
            for node, scope in scoped_nodes(tree)
            if isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id == "round"
            and len(node.args) == 1
            and scope not in ONCE
        }
    )


def declared_slots(sources: Sources) -> list[str]:
    """No __slots__ and no dataclass(slots=True): native classes are slotted already, and slots
    on top corrupted the heap (the garbage collector crashed freeing an EventHandle)."""
    offences = []
    for path, tree in parsed(sources).items():
        for node in ast.walk(tree):
            if not isinstance(node, ast.ClassDef):
                continue
            assigned = {
                t.id
                for stmt in node.body
                if isinstance(stmt, ast.Assign | ast.AnnAssign)
                for t in (stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target])
                if isinstance(t, ast.Name)
            }
            by_decorator = any(
                isinstance(d, ast.Call)
                and any(k.arg == "slots" and ast.unparse(k.value) == "True" for k in d.keywords)
                for d in node.decorator_list
            )
            if "__slots__" in assigned or by_decorator:
                offences.append(f"{path}: {node.name}")
    return offences


def third_party_bases(sources: Sources) -> list[str]:
    """No base class from a library: mypyc builds without the libraries' types, so the base is
    Any to it; python-can's CanOperationError became a native class too small for an exception,
    and raising it corrupted the heap."""
    classes = [
        (path, node)
        for path, tree in parsed(sources).items()
        for node in ast.walk(tree)
        if isinstance(node, ast.ClassDef)
    ]
    own = {node.name for _, node in classes}

    def allowed(base: str) -> bool:
        builtin = getattr(builtins, base, None)
        is_exception = isinstance(builtin, type) and issubclass(builtin, BaseException)
        return base in own or base in STANDARD_BASES or is_exception

    return [
        f"{path}: {node.name}({ast.unparse(base)})"
        for path, node in classes
        for base in node.bases
        if not allowed(ast.unparse(base))
    ]


RULES = [
    marker_misplaced,
    plain_constants,
    dataclasses_built_per_event,
    round_calls,
    declared_slots,
    third_party_bases,
]

#: offences the rules allow, each with its reason: parameter sets, built while a node boots and
#: copied with `dataclasses.replace`, which needs a dataclass. A new offence fails at once, and
#: a fixed one must leave the list.
KNOWN = {
    "dataclasses_built_per_event": {
        # the object dictionary's entries, parsed from the EDS at boot and shifted by node id
        "firmware/canopen/object_dictionary.py: Entry in _entry",
        # a supervisor parameter set with some values changed, once per bench or test
        "firmware/supervisor/config.py: SupervisorConfig in with_changes",
    },
}


def broken(body: str) -> Sources:
    """A marked module, `body` below its docstring and marker."""
    return {"example.py": f'"""An example."""\n{MARKER}\n{body}'}


#: for each rule: a module that breaks it, with the offences expected, and the same module mended
EXAMPLES = {
    marker_misplaced: (
        {"example.py": f'"""An example."""\n\nimport math\n{MARKER}\n'},
        ["example.py: the marker is not right after the docstring"],
        broken("\nimport math\n"),
    ),
    plain_constants: (
        broken("T = TypeVar('T')\nNS_PER_S = 10**9\n_GAINS: tuple[int, ...] = (1, 2)\n"),
        ["example.py: NS_PER_S", "example.py: _GAINS"],
        broken(
            "T = TypeVar('T')\nNS_PER_S: Final = 10**9\n_GAINS: Final[tuple[int, ...]] = (1,)\n"
        ),
    ),
    dataclasses_built_per_event: (
        broken(
            "@dataclass\nclass Sample:\n    value: float\n\n"
            "class Sensor:\n    def __init__(self):\n        self.last = Sample(0.0)\n\n"
            "    def read(self, v):\n        return Sample(v)\n"
        ),
        ["example.py: Sample in read"],
        broken(
            "class Sample:\n    def __init__(self, value: float):\n        self.value = value\n\n"
            "class Sensor:\n    def read(self, v):\n        return Sample(v)\n"
        ),
    ),
    round_calls: (
        broken("SCALE: Final = round(2.5)\n\ndef code(v):\n    return round(v * 4095)\n"),
        ["example.py: round in code"],
        broken(
            "SCALE: Final = round(2.5)\n\ndef code(v):\n    return round_half_even(v * 4095)\n"
            "\ndef report(v):\n    return round(v, 3)\n"
        ),
    ),
    declared_slots: (
        broken(
            "class Event:\n    __slots__ = ('due_ns',)\n\n"
            "@dataclass(frozen=True, slots=True)\nclass Params:\n    rate_hz: float\n"
        ),
        ["example.py: Event", "example.py: Params"],
        broken(
            "class Event:\n    def __init__(self):\n        self.due_ns = 0\n\n"
            "@dataclass(frozen=True)\nclass Params:\n    rate_hz: float\n"
        ),
    ),
    third_party_bases: (
        broken("class TxQueueFull(can.CanOperationError):\n    pass\n"),
        ["example.py: TxQueueFull(can.CanOperationError)"],
        broken(
            "class TxQueueFull(RuntimeError):\n    pass\n\nclass Worse(TxQueueFull):\n    pass\n"
        ),
    ),
}


def test_the_marked_modules_are_the_simulation_core():
    sources = marked()
    assert "plant/kernel.py" in sources and "plant/can/wire.py" in sources
    assert not [path for path in sources if path.startswith(("tools/", "busdrivers/"))]


@pytest.mark.parametrize("rule", RULES, ids=lambda rule: rule.__name__)
def test_the_marked_modules_break_no_rule_anew(rule):
    new = set(rule(marked())) - KNOWN.get(rule.__name__, set())
    assert not sorted(new), f"{rule.__name__}: {rule.__doc__}"


@pytest.mark.parametrize("rule", RULES, ids=lambda rule: rule.__name__)
def test_a_known_offence_that_is_gone_leaves_the_list(rule):
    stale = KNOWN.get(rule.__name__, set()) - set(rule(marked()))
    assert not sorted(stale), "remove these from KNOWN: they are fixed"


@pytest.mark.parametrize("rule", RULES, ids=lambda rule: rule.__name__)
def test_each_rule_catches_a_broken_example_and_passes_it_mended(rule):
    example, offences, mended = EXAMPLES[rule]
    assert sorted(rule(example)) == offences
    assert rule(mended) == []

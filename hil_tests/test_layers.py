"""The layers of the architecture, as a contract over the in-project import graph (third-party
libraries are free): the plant (the world: clock, bodies, the wire) imports no layer above it;
the python-can adapters (`busdrivers`) stand on the plant only; firmware reaches the world only
through its runtime (`firmware.runtime`: the MCU, its HAL and timers, the seam to the wire and
the clock), so an application never reads the plant, and nothing in firmware imports the
python-can adapters or the tools. A broken example in the test shows each rule can fail."""

from __future__ import annotations

import ast
import subprocess
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("firmware", "plant", "busdrivers", "tools", "hil_tests")
RUNTIME = "firmware/runtime/"


def imports_of(source: str) -> list[str]:
    """The canbench modules a file imports (function-level imports included)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append(node.module)
        elif isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
    return [name for name in found if name.startswith("canbench.")]


def broken_rule(path: str, module: str) -> str | None:
    """Why `path` (relative to the checkout) may not import `module`, or None."""
    layer = path.split("/")[0]
    target = module.split(".")[1]
    if layer == "plant" and target in ("firmware", "busdrivers", "tools"):
        return "the plant imports no layer above it"
    if layer == "busdrivers" and target in ("firmware", "tools"):
        return "the python-can adapters stand on the plant only"
    if layer == "firmware" and target in ("busdrivers", "tools"):
        return "firmware never imports the python-can adapters or the tools"
    if layer == "firmware" and target == "plant" and not path.startswith(RUNTIME):
        return "firmware reaches the world only through firmware.runtime"
    return None


def violations(graph: dict[str, Iterable[str]]) -> list[str]:
    return [
        f"{path} imports {module}: {reason}"
        for path, modules in sorted(graph.items())
        for module in modules
        if (reason := broken_rule(path, module)) is not None
    ]


def project_graph() -> dict[str, list[str]]:
    listed = subprocess.run(
        ["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    files = [f for f in listed if f.split("/")[0] in LAYERS]
    return {f: imports_of((ROOT / f).read_text()) for f in files}


def test_the_project_keeps_its_layers():
    graph = project_graph()
    assert len(graph) > 150 and any(f.startswith(RUNTIME) for f in graph)
    assert violations(graph) == []


def test_each_rule_fails_on_a_broken_example():
    broken = {
        "plant/motors/dc_motor.py": ["canbench.firmware.drive.config"],
        "busdrivers/interface.py": ["canbench.tools.recorder"],
        "firmware/runtime/hal/can.py": ["canbench.busdrivers.interface"],
        "firmware/ckbot/module_app.py": ["canbench.plant.ckbot.servo_module"],
        "firmware/drive/app.py": ["canbench.firmware.runtime.mcu", "canbench.plant.kernel"],
    }
    found = violations(broken)
    assert len(found) == 5
    assert found[1] == (
        "firmware/ckbot/module_app.py imports canbench.plant.ckbot.servo_module: "
        "firmware reaches the world only through firmware.runtime"
    )
    allowed = {
        "firmware/runtime/mcu.py": ["canbench.plant.kernel", "canbench.plant.world"],
        "tools/benches/gripper.py": ["canbench.plant.world", "canbench.firmware.drive.node"],
        "firmware/drive/node.py": ["canbench.firmware.runtime.mcu"],
    }
    assert violations(allowed) == []


def test_function_level_imports_count_too():
    source = "def f():\n    from canbench.plant.kernel import Kernel\n    import canbench.tools.cli"
    assert imports_of(source) == ["canbench.plant.kernel", "canbench.tools.cli"]

"""The compiled core (`pip install .` builds the hot path with mypyc unless CANBENCH_PURE=1) is
in use where it can be built, and it runs exactly like the Python sources it is built from:
same seed, same bytes in the log.

The reference run imports the sources straight from this checkout, through a `canbench` tree
of links to the layer folders placed first on the path of a fresh interpreter.
"""

import ast
import importlib
import importlib.machinery
import os
import subprocess
import sys
import sysconfig
from pathlib import Path
from shutil import which

import pytest

import canbench.plant.kernel
from canbench.tools.build_info import core_is_compiled
from canbench.tools.compiled_core import marked_sources
from canbench.tools.runner import RunOptions, run_scenario

REPO = Path(__file__).resolve().parents[1]
RUNS = {"gripper": 1.5, "edge-roll": 0.4, "whole-arm": 0.3}
REFERENCE_RUN = (
    "import sys; from pathlib import Path;"
    "import canbench.plant.kernel as k;"
    "assert k.__file__.endswith('.py'), k.__file__;"
    "from canbench.tools.runner import RunOptions, run_scenario;"
    "run_scenario(RunOptions(sys.argv[1], float(sys.argv[2]), seed=4, log_path=Path(sys.argv[3])))"
)


def setup_constant(name: str):
    """A literal constant of setup.py (LAYERS), read without running setup.py."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == name:
            return ast.literal_eval(node.value)
    raise AssertionError(f"setup.py has no {name}")


def installed_from_this_checkout() -> bool:
    """An editable install: the sources themselves, not a copy in a site-packages (CI's venv
    lives inside the checkout, so being below REPO alone says nothing)."""
    path = Path(canbench.plant.kernel.__file__).resolve()
    return path.is_relative_to(REPO) and "site-packages" not in path.parts


def test_the_core_is_compiled_unless_asked_not_to_and_a_c_compiler_is_installed():
    if os.environ.get("CANBENCH_PURE") == "1":
        pytest.skip("CANBENCH_PURE=1 installs pure Python")
    if installed_from_this_checkout():
        pytest.skip("an editable install runs the sources (setup.py compiles none)")
    compiler = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if which(compiler) is None:
        pytest.skip(f"no C compiler ({compiler}): setup.py installs pure Python")
    assert core_is_compiled(), (
        "setup.py fell back to pure Python: see the pip install log (or set CANBENCH_PURE=1 "
        "here too if it was installed pure on purpose)"
    )


def test_exactly_the_marked_modules_are_compiled():
    # the marker line is the one record of the compiled set (setup.py reads it): a module that
    # carries it must be an extension in a compiled install, and no other module may be one
    if not core_is_compiled():
        pytest.skip("the core is not compiled here: the sources are what runs")
    layers = setup_constant("LAYERS")
    marked = set(marked_sources(REPO, list(layers.values())))
    extensions = set()
    for package, folder in layers.items():
        installed = Path(importlib.import_module(package).__file__).parent
        extensions |= {
            f"{folder}/{path.relative_to(installed).as_posix().split('.')[0]}.py"
            for suffix in importlib.machinery.EXTENSION_SUFFIXES
            for path in installed.rglob(f"*{suffix}")
        }
    assert extensions == marked


@pytest.mark.parametrize("bench", sorted(RUNS))
def test_the_compiled_core_writes_the_same_log_as_the_sources(tmp_path, bench):
    if not core_is_compiled():
        pytest.skip("the core is not compiled here: the sources are what runs")
    tree = tmp_path / "sources" / "canbench"
    tree.mkdir(parents=True)
    for package, folder in setup_constant("LAYERS").items():  # "canbench.plant": "plant"
        (tree / package.removeprefix("canbench.")).symlink_to(
            REPO / folder, target_is_directory=True
        )
    duration_s = RUNS[bench]
    reference = tmp_path / "sources.log"
    env = {**os.environ, "PYTHONPATH": str(tree.parent), "PYTHONDONTWRITEBYTECODE": "1"}
    subprocess.run(
        [sys.executable, "-c", REFERENCE_RUN, bench, str(duration_s), str(reference)],
        env=env,
        check=True,
        timeout=120,
    )
    compiled = tmp_path / "compiled.log"
    run_scenario(RunOptions(bench, duration_s, seed=4, log_path=compiled))
    assert compiled.read_bytes() == reference.read_bytes()

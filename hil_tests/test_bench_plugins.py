"""A bench from a package of its own: docs/BENCH_PLUGINS.md's example package is built in a
temporary folder, pip-installed offline into a folder of its own, and found by `canbench list`
and `canbench run` through the `canbench.scenarios` entry points."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from canbench.tools.scenarios import SCENARIOS, load_scenario

PAGE = Path(__file__).resolve().parents[1] / "docs" / "BENCH_PLUGINS.md"


def _block(language: str, after: str) -> str:
    text = PAGE.read_text().split(after, 1)[1]
    return re.search(rf"```{language}\n(.*?)```", text, flags=re.DOTALL).group(1)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, str]:
    """The example package installed into a target folder; the environment to run it in."""
    root = tmp_path_factory.mktemp("plugin")
    package = root / "pingpong-bench"
    package.mkdir()
    (package / "pyproject.toml").write_text(_block("toml", "`pyproject.toml`:"))
    (package / "pingpong_bench.py").write_text(_block("python", "`pingpong_bench.py`:"))
    target = root / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-build-isolation",
         "--no-deps", "--target", str(target), str(package)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    return {**os.environ, "PYTHONPATH": str(target)}


def canbench(env: dict[str, str], *argv: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "canbench.tools.cli", *argv]
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)


def test_the_builtin_benches_are_entry_points_too():
    assert set(SCENARIOS) >= {"demo", "edge-roll", "gripper", "whole-arm"}
    assert SCENARIOS["demo"] == "canbench.tools.scenarios.demo:DemoScenario"
    assert load_scenario("demo").name == "demo"


def test_an_installed_bench_package_is_listed_and_runs(installed, tmp_path):
    listing = canbench(installed, "list")
    assert listing.returncode == 0, listing.stderr
    assert "pingpong  (default duration 1 s)" in listing.stdout
    assert "--set period_s = 0.01" in listing.stdout
    summary = tmp_path / "out.json"
    run = canbench(installed, "run", "pingpong", "--duration", "0.5", "--summary", str(summary),
                   "--log", str(tmp_path / "out.log"), "--no-progress")  # fmt: skip
    assert run.returncode == 0, run.stderr
    result = json.loads(summary.read_text())
    assert result["scenario"] == "pingpong" and result["params"] == {"period_s": 0.01}
    # pings at 0, 10, ..., 500 ms; the last is still on the wire when the run ends
    assert result["result"] == {"pings": 51, "pongs": 50}
    assert result["bus"]["frames"] == 100 and (tmp_path / "out.log").is_file()


def test_without_the_package_the_bench_is_unknown_in_one_line():
    run = canbench(dict(os.environ), "run", "pingpong")
    assert run.returncode == 2
    assert run.stderr.strip().startswith("canbench: error: unknown scenario 'pingpong'")

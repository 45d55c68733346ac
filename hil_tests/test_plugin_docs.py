"""Every example of docs/PYTEST_PLUGIN.md runs as written: each python block is a test module
run through pytest with the plugin, and every test in it passes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

PAGE = Path(__file__).resolve().parents[1] / "docs" / "PYTEST_PLUGIN.md"
BLOCKS = re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.DOTALL)


def test_the_page_has_an_example_for_every_fixture():
    text = "\n".join(BLOCKS)
    for fixture in ("canbench_world", "canbench_bench", "canbench_faults", "canbench_checks",
                    "canbench_log", "canbench_c_firmware", "expect_frame",
                    "expect_signal"):  # fmt: skip
        assert fixture in text, fixture


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_each_example_of_the_plugin_page_passes(pytester, index):
    block = BLOCKS[index]
    pytester.makepyfile(**{f"test_example_{index}": block})
    # a process of its own: an example's imports (numpy through the plant) load once per process
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--canbench-bus-leaks=fail")
    tests = len(re.findall(r"^def test_", block, flags=re.MULTILINE))
    result.assert_outcomes(passed=tests)


def test_every_fixture_of_the_plugin_has_a_docstring(pytester):
    result = pytester.runpytest_subprocess("--fixtures", "-p", "no:cacheprovider")
    text = result.stdout.str()
    section = text.split("fixtures defined from canbench.pytest_plugin.plugin", 1)[1]
    assert "canbench_checks" in section and "no docstring available" not in section

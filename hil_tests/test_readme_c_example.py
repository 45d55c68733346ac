"""The README's C firmware example, kept as a real test (and the README kept equal to it)."""

from pathlib import Path

import pytest

from canbench.firmware.c.loader import CFirmware
from canbench.firmware.runtime.mcu import Mcu
from canbench.pytest_plugin import expect_frame

HEARTBEAT_C = Path(__file__).parent / "c_src" / "heartbeat.c"


def test_c_heartbeat_every_100_ms(canbench_world, canbench_c_firmware):
    build = canbench_c_firmware([HEARTBEAT_C])  # once per session; skipped without a compiler
    Mcu(canbench_world, "node5", CFirmware(build, config={"node_id": 5}))
    wire = canbench_world.wire("can0")
    first = expect_frame(wire, 0x705, within_s=0.2)
    second = expect_frame(wire, 0x705, within_s=0.2)
    assert second.timestamp - first.timestamp == pytest.approx(0.1, abs=1e-4)
    assert list(second.data) == [5]


def test_the_readme_shows_this_example():
    readme = (Path(__file__).parents[1] / "README.md").read_text(encoding="utf-8")
    assert HEARTBEAT_C.read_text(encoding="utf-8") in readme
    test_source = Path(__file__).read_text(encoding="utf-8")
    start = test_source.index("def test_c_heartbeat_every_100_ms")
    end = test_source.index("\n\n\ndef test_the_readme_shows_this_example")
    assert test_source[start:end] in readme

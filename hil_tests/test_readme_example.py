"""The README's example, kept as a real test: a user's own firmware node checked in virtual time."""

import re
from pathlib import Path

import can
import pytest

from canbench.firmware.runtime.mcu import Mcu
from canbench.pytest_plugin import expect_frame


class Heartbeat:  # your firmware: CANopen-style heartbeat 0x701, state 5, every 100 ms
    def __init__(self, mcu):
        beat = can.Message(arbitration_id=0x701, data=[5], is_extended_id=False)
        mcu.every(0.1, lambda: mcu.can.send(beat), name="heartbeat")

    def shutdown(self):
        pass


def test_heartbeat_every_100_ms(canbench_world):
    Mcu(canbench_world, "node1", Heartbeat)
    wire = canbench_world.wire("can0")
    first = expect_frame(wire, 0x701, within_s=0.2)
    second = expect_frame(wire, 0x701, within_s=0.2)
    assert second.timestamp - first.timestamp == pytest.approx(0.1, abs=1e-4)
    assert list(second.data) == [5]


def test_the_readmes_canopen_master_recipe_runs(capsys):
    """The README's "A CANopen master on one drive" block, run as written."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## A CANopen master on one drive", 1)[1]
    block = re.search(r"```python\n(.*?)```", section, flags=re.DOTALL).group(1)
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)
    assert namespace["node"].state == "OPERATION ENABLED"
    line = capsys.readouterr().out.strip().splitlines()[-1]
    torque = int(line.removeprefix("OPERATION ENABLED ").removesuffix(" per mille"))
    assert 0 < torque <= 200  # the roller turns (free, so back-EMF soon limits the current)

"""The CKBot module in C (firmware/ckbot_c) against the Python reference (firmware/ckbot).

One script of host frames (commands, SDO, NMT, SYNC, remote frames, a pot fault) is played to a
servo and a wheel module on the 250 kbit/s wire, once with the Python modules and once with the
C modules; the modules' frames must agree in identifier and data, and in time within one loop
period. Only the services the C module implements are in the script (it serves expedited SDO
only). The C module is built once per session into the session's build folder.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import can
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.ckbot.config import load_firmware_params
from canbench.firmware.ckbot.protocol import (
    COMMAND_BASE,
    NMT_ID,
    SDO_REQUEST_BASE,
    STATUS_BASE,
    sdo_download_request,
    sdo_upload_request,
)
from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params
from canbench.plant.ckbot.wheel_module import WheelModule, load_wheel_params
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.world import World
from canbench.tools.benches.ckbot_modules import servo_module_node, wheel_module_node
from hil_tests.ckbot_c_build import c_module_build  # noqa: F401 (autouse)

SERVO, WHEEL = 3, 9
PLANT_DT_S = 0.001
LOOP_PERIOD_S = load_firmware_params().module.loop_period_s


def cmd(value: int) -> bytes:
    return int(value).to_bytes(2, "little", signed=True)


def u16(value: int) -> bytes:
    return int(value).to_bytes(2, "little")


#: (time s, arbitration id, data, remote): the host's frames, the same for both firmwares
SCRIPT = [
    (1.20, SDO_REQUEST_BASE + SERVO, sdo_download_request(0x1802, 5, u16(20)), False),
    (1.21, SDO_REQUEST_BASE + WHEEL, sdo_download_request(0x1802, 5, u16(20)), False),
    (1.30, COMMAND_BASE + SERVO, cmd(3000), False),
    (1.30, COMMAND_BASE + WHEEL, cmd(4500), False),
    (1.80, COMMAND_BASE + SERVO, cmd(12000), False),  # clamped to 9000
    (2.00, COMMAND_BASE + SERVO, b"\x10", False),  # too short: EMCY 0x8210
    (2.10, COMMAND_BASE + SERVO, cmd(-4500) + b"\x00", False),  # too long: used, EMCY 0x8220
    (2.20, COMMAND_BASE + SERVO, cmd(-4500), False),  # the error reset
    (2.30, COMMAND_BASE + WHEEL, cmd(9500), False),  # refused: EMCY 0x6320
    (2.40, COMMAND_BASE + WHEEL, cmd(-2000), False),
    (2.50, SDO_REQUEST_BASE + SERVO, sdo_upload_request(0x1000), False),
    (2.51, SDO_REQUEST_BASE + SERVO, sdo_upload_request(0x1051), False),
    (2.52, SDO_REQUEST_BASE + WHEEL, sdo_upload_request(0x1051), False),
    (2.53, SDO_REQUEST_BASE + SERVO, sdo_upload_request(0x1234), False),
    (2.54, SDO_REQUEST_BASE + SERVO, sdo_upload_request(0x1018, 9), False),
    (2.55, SDO_REQUEST_BASE + SERVO, sdo_download_request(0x1051, 0, u16(5)), False),
    (2.56, SDO_REQUEST_BASE + SERVO, sdo_download_request(0x1017, 0, u16(10)), False),
    (2.57, SDO_REQUEST_BASE + SERVO, sdo_download_request(0x1017, 0, u16(500)), False),
    (2.58, SDO_REQUEST_BASE + WHEEL, sdo_upload_request(0x1057), False),
    (2.59, SDO_REQUEST_BASE + SERVO, sdo_download_request(0x1054, 0, u16(1600)), False),
    (2.60, SDO_REQUEST_BASE + SERVO, sdo_upload_request(0x1018, 2), False),
    (2.61, SDO_REQUEST_BASE + SERVO, b"\x40\x00\x10", False),  # short request: abort
    (2.62, SDO_REQUEST_BASE + SERVO, sdo_download_request(0x1057, 0, u16(12000)), False),
    (2.63, SDO_REQUEST_BASE + SERVO, sdo_upload_request(0x1071), False),
    (2.70, 0x080, b"", False),  # SYNC
    (2.71, 0x080, b"\x01", False),  # SYNC with a counter nobody configured: EMCY 0x8240
    (2.72, 0x080, b"", False),
    (2.80, STATUS_BASE + SERVO, b"", True),  # the status on request
    (3.00, NMT_ID, bytes([0x02, SERVO]), False),  # stop
    (3.10, COMMAND_BASE + SERVO, cmd(1000), False),  # refused in STOPPED
    (3.30, NMT_ID, bytes([0x80, 0]), False),  # every node pre-operational
    (3.40, NMT_ID, bytes([0x01, 0]), False),  # start
    (3.50, COMMAND_BASE + SERVO, cmd(1500), False),
    (4.00, NMT_ID, bytes([0x82, WHEEL]), False),  # reset communication
    (4.20, SDO_REQUEST_BASE + WHEEL, sdo_upload_request(0x1802, 5), False),
    (4.50, COMMAND_BASE + SERVO, cmd(9001), False),  # slack
    (5.20, SDO_REQUEST_BASE + SERVO, sdo_download_request(0x1070, 0, b"\x00"), False),
    (5.60, NMT_ID, bytes([0x81, SERVO]), False),  # reset node
]
POT_FAULT_AT_S = 4.8
END_S = 6.5


def play(firmware: str) -> list[can.Message]:
    """Run the script on one firmware; every frame the modules sent, in order."""
    world = World(11)
    world.wire("ckbot", 250_000)
    kernel = world.kernel
    servo = ServoModule(load_servo_params(), kernel.rng("servo"))
    wheel = WheelModule(load_wheel_params(), kernel.rng("wheel"))
    nodes = [
        servo_module_node(world, SERVO, servo, channel="ckbot", firmware=firmware),
        wheel_module_node(world, WHEEL, wheel, channel="ckbot", firmware=firmware),
    ]

    def step() -> None:
        servo.step(PLANT_DT_S)
        wheel.step(PLANT_DT_S)

    kernel.every(PLANT_DT_S, step, name="plants", priority=PRIORITY_PLANT)
    kernel.call_at(round(POT_FAULT_AT_S * 1e9), lambda: servo.potentiometer.inject_fault("open"))
    bus = CanbenchBus("ckbot", world=world, node_name="host")
    frames: list[can.Message] = []

    def until(time_s: float) -> None:
        while kernel.now_s < time_s:
            msg = bus.recv(time_s - kernel.now_s)
            if msg is not None:
                frames.append(msg)

    for time_s, arbitration_id, data, remote in SCRIPT:
        until(time_s)
        bus.send(
            can.Message(
                arbitration_id=arbitration_id,
                data=data,
                dlc=len(data),
                is_extended_id=False,
                is_remote_frame=remote,
            )
        )
    until(END_S)
    bus.shutdown()
    for node in nodes:
        node.mcu.hold_in_reset()
    return frames


@pytest.fixture(scope="module")
def played() -> dict[str, list[can.Message]]:
    return {firmware: play(firmware) for firmware in ("python", "c")}


def test_c_module_sends_the_reference_frames(played):
    python, c = played["python"], played["c"]
    assert [(m.arbitration_id, bytes(m.data)) for m in c] == [
        (m.arbitration_id, bytes(m.data)) for m in python
    ]


def test_c_module_frames_leave_within_one_loop_period(played):
    python, c = played["python"], played["c"]
    assert len(python) == len(c)
    worst_s = max(abs(a.timestamp - b.timestamp) for a, b in zip(python, c, strict=True))
    assert worst_s <= LOOP_PERIOD_S


def test_script_reaches_every_service(played):
    """The comparison means something: each service answered at least once."""
    ids = {m.arbitration_id for m in played["python"]}
    data = {(m.arbitration_id, bytes(m.data[:2])) for m in played["python"]}
    assert {0x700 + SERVO, 0x580 + SERVO, 0x380 + SERVO, 0x080 + SERVO, 0x380 + WHEEL} <= ids
    for code in (0x8210, 0x8220, 0x8240, 0x7300, 0x0000):
        assert (0x080 + SERVO, code.to_bytes(2, "little")) in data
    assert (0x080 + WHEEL, (0x6320).to_bytes(2, "little")) in data
    assert sum(m.arbitration_id == 0x700 + SERVO and m.data[0] == 0 for m in played["c"]) == 2


def test_servo_follows_a_c_command(played):
    """The status frames report the commanded angle being reached (the loop is closed)."""
    status = [m for m in played["c"] if m.arbitration_id == STATUS_BASE + SERVO]
    angles = [int.from_bytes(m.data[:2], "little", signed=True) for m in status]
    at_1_7_s = [a for m, a in zip(status, angles, strict=True) if 1.65 < m.timestamp < 1.75]
    assert at_1_7_s and all(math.isclose(a, 3000, abs_tol=100) for a in at_1_7_s)


CHILD_PLAY = """
import importlib.util, sys
spec = importlib.util.spec_from_file_location("script", sys.argv[1])
script = importlib.util.module_from_spec(spec)
sys.modules["script"] = script
spec.loader.exec_module(script)
c, python = script.play("c"), script.play("python")
same = [(m.arbitration_id, bytes(m.data)) for m in c] == [
    (m.arbitration_id, bytes(m.data)) for m in python
]
print("frames", len(c), "same" if same else "different")
"""


def test_c_module_under_the_sanitizers_sends_the_same_frames(canbench_c_firmware):
    """The script again, the C module built with --asan (ASan and UBSan) in a child process."""
    from canbench.firmware import ckbot_c
    from canbench.firmware.c.child import child_environment, sanitizer_report
    from canbench.firmware.c.loader import read_manifest

    build = canbench_c_firmware(ckbot_c.sources(), asan=True)
    env = child_environment(read_manifest(build), hang_after_s=5.0)
    env[ckbot_c.BUILD_ENV] = str(build)
    result = subprocess.run(
        [sys.executable, "-c", CHILD_PLAY, str(Path(__file__))],
        capture_output=True, text=True, check=False, env=env,
    )  # fmt: skip
    assert sanitizer_report(result.stderr) == []
    assert result.returncode == 0, result.stderr[-2000:]
    words = result.stdout.split()
    assert words[0] == "frames" and int(words[1]) > 300 and words[2] == "same"

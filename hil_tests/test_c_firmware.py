"""C firmware on the MCU runtime: the HAL header's services, the build, the loader.

The node under test is hil_tests/c_src/echo_node.c, built once per session by the plugin's
`canbench_c_firmware` fixture.
"""

from __future__ import annotations

import io
import struct
import subprocess
import sys
from pathlib import Path

import can
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.c.build import NO_COMPILER, BuildOptions, FirmwareBuildError, build_firmware
from canbench.firmware.c.loader import CFirmware, FirmwareLoadError
from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.pwm import PwmOutput
from canbench.firmware.runtime.mcu import Hal, Mcu
from canbench.plant.world import World

SOURCES = Path(__file__).with_name("c_src")
ECHO = SOURCES / "echo_node.c"
TICK_ID = 0x321


@pytest.fixture
def echo_build(canbench_c_firmware):
    return canbench_c_firmware([ECHO])


class Node:
    """The echo node with an ADC and a PWM on pins the test sets and reads, and a host bus."""

    def __init__(self, build: Path, seed: int = 0, name: str = "echo") -> None:
        self.world = World(seed)
        self.sense_v = 1.1
        self.pwm_volts: list[float] = []
        hal = Hal(
            adc={"sense": AdcChannel(lambda: self.sense_v)},
            pwm={"motor": PwmOutput(self.pwm_volts.append, supply_v=12.0)},
        )
        self.firmware = CFirmware(build, config={"step_id": 7})
        self.mcu = Mcu(self.world, name, self.firmware, hal=hal)
        self.bus = CanbenchBus("can0", world=self.world, node_name="host")

    def collect(self, seconds: float) -> list[can.Message]:
        kernel = self.world.kernel
        end_ns = kernel.now_ns + round(seconds * 1e9)
        frames = []
        while kernel.now_ns < end_ns:
            msg = self.bus.recv((end_ns - kernel.now_ns) / 1e9)
            if msg is not None:
                frames.append(msg)
        return frames

    def close(self) -> None:
        self.bus.shutdown()
        self.mcu.hold_in_reset()


def ticks(frames: list[can.Message]) -> list[tuple[int, int]]:
    return [struct.unpack("<II", bytes(m.data)) for m in frames if m.arbitration_id == TICK_ID]


def test_task_runs_at_its_period_in_virtual_time(echo_build):
    node = Node(echo_build)
    frames = [m for m in node.collect(0.1) if m.arbitration_id == TICK_ID]
    assert [count for count, _ in ticks(frames)] == list(range(1, 11))
    gaps = [b.timestamp - a.timestamp for a, b in zip(frames, frames[1:], strict=False)]
    assert gaps == pytest.approx([0.01] * 9, abs=1e-4)  # frame ends: stuff bits vary
    node.close()


def test_static_ram_starts_fresh_at_every_boot(echo_build):
    node = Node(echo_build)
    node.collect(0.05)
    node.mcu.reset("test")
    after = ticks(node.collect(0.05))
    # boot at 51 ms: .bss zeroed, .data as the image defines it (cb_main adds one boot)
    assert after[-5:] == [(count, 101) for count in range(1, 6)]
    assert node.firmware.boots == 2
    node.close()


def test_two_mcus_of_one_build_keep_their_own_ram(echo_build):
    node = Node(echo_build)
    other = Mcu(node.world, "other", CFirmware(echo_build))
    node.collect(0.035)
    counts = [count for count, _ in ticks(node.collect(0.01))]
    assert counts == [5, 5]  # the tick at 40 ms: each node counts its own
    other.hold_in_reset()
    node.close()


def test_rx_interrupt_with_acceptance_filter_echoes(echo_build):
    node = Node(echo_build)
    node.collect(0.005)
    node.bus.send(can.Message(arbitration_id=0x205, data=b"\x01\x02", is_extended_id=False))
    node.bus.send(can.Message(arbitration_id=0x305, data=b"\x03", is_extended_id=False))
    echoes = [m for m in node.collect(0.01) if m.arbitration_id != TICK_ID]
    assert [(m.arbitration_id, bytes(m.data)) for m in echoes] == [(0x305, b"\x01\x02")]
    node.close()


def test_adc_to_pwm_through_the_hal(echo_build):
    node = Node(echo_build)
    node.sense_v = 1.65
    node.collect(0.015)
    counts = round(1.65 / 3.3 * 4095)
    duty = round(counts * 3.3 / 4095 / 3.3 * 1000) / 1000
    assert node.pwm_volts[-1] == pytest.approx(duty * 12.0)
    node.close()


def test_log_config_and_random_are_seeded(echo_build):
    lines = []
    for _ in range(2):
        node = Node(echo_build, seed=4)
        node.collect(1.0)
        lines.append(node.firmware.log_lines)
        node.close()
    assert lines[0] == lines[1]
    assert lines[0][0] == (0.0, "boot, cause 0")
    assert lines[0][1][1].startswith("tick 100 at 990000000 ns, random ")
    other = Node(echo_build, seed=5)
    other.collect(1.0)
    assert other.firmware.log_lines[1] != lines[0][1]
    other.close()


def test_watchdog_reset_is_the_reset_cause(echo_build):
    node = Node(echo_build)
    node.collect(0.02)
    node.mcu.tasks[0].stop()  # the tick task (which kicks) stops: the watchdog bites
    node.collect(0.1)
    assert node.mcu.resets[0].reason == "watchdog"
    assert (pytest.approx(0.07, abs=0.011), "boot, cause 1") in node.firmware.log_lines
    node.close()


def test_compile_error_is_the_compilers_first_error(tmp_path):
    bad = tmp_path / "bad.c"
    bad.write_text('#include "canbench_hal.h"\nvoid cb_main(void) { cb_every(); }\n')
    result = subprocess.run(
        [sys.executable, "-m", "canbench.tools.cli", "firmware", "build", str(bad), "-o",
         str(tmp_path / "out")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if "no C compiler" in result.stderr:
        pytest.skip(result.stderr.strip())
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("canbench: error: ") and "bad.c:2:" in lines[0]
    assert "error: too few arguments to function" in lines[0]


def test_no_compiler_is_one_line(tmp_path):
    env = {"PATH": str(tmp_path), "CC": "no-such-cc"}
    result = subprocess.run(
        [sys.executable, "-m", "canbench.tools.cli", "firmware", "build", str(ECHO), "-o",
         str(tmp_path / "out")],
        capture_output=True, text=True, check=False, env=env,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr == f"canbench: error: {NO_COMPILER}\n"


def test_bad_inputs_are_one_line_errors(tmp_path):
    with pytest.raises(FirmwareBuildError, match="not a C source"):
        build_firmware([tmp_path / "x.txt"], tmp_path)
    with pytest.raises(FirmwareBuildError, match="expected NAME"):
        (tmp_path / "a.c").write_text("")
        build_firmware([tmp_path / "a.c"], tmp_path, BuildOptions(defines=("1x",)))
    with pytest.raises(FirmwareLoadError, match="not a C firmware build"):
        CFirmware(tmp_path / "nothing")


# -- child-process runs: sanitizer, hang guard, coverage ---------------------------------------
OOB = SOURCES / "oob_node.c"


def bug_line() -> int:
    lines = OOB.read_text().splitlines()
    return next(n for n, line in enumerate(lines, 1) if "the bug" in line)


def cli(argv: list[str], capsys) -> tuple[int, str, str]:
    from canbench.tools.cli import main

    out = io.StringIO()
    code = main(argv, out=out)
    return code, out.getvalue(), capsys.readouterr().err


def test_out_of_bounds_write_fails_the_run_with_the_sanitizers_report(canbench_c_firmware, capsys):
    build = canbench_c_firmware([OOB], asan=True)
    code, out, err = cli(["firmware", "run", str(build), "--duration", "0.01"], capsys)
    assert code == 2
    where = f"oob_node.c:{bug_line()} in tick"
    last = err.strip().splitlines()[-1]
    assert last.startswith("canbench: error: AddressSanitizer: heap-buffer-overflow at ")
    assert last.endswith(where)
    assert "WRITE of size 4" in err and "SUMMARY: AddressSanitizer: heap-buffer-overflow" in err
    assert out.splitlines()[-1].endswith("node: tick 4")  # the log up to the fault


def test_a_sanitizer_build_is_not_loaded_into_this_interpreter(canbench_c_firmware):
    build = canbench_c_firmware([OOB], asan=True)
    with pytest.raises(FirmwareLoadError, match="runs in a child process"):
        CFirmware(build)


def test_a_hanging_task_stops_the_run_with_its_name(canbench_c_firmware, capsys):
    build = canbench_c_firmware([OOB], defines=["CB_TEST_HANG"])
    argv = ["firmware", "run", str(build), "--child", "--hang-after", "0.3", "--duration", "0.01"]
    code, out, err = cli(argv, capsys)
    assert code == 2
    assert (
        err
        == "canbench: error: firmware task node:tick hung: still running 0.3 s past its budget\n"
    )
    assert out.splitlines()[-1].endswith("node: tick 4")


def test_coverage_counts_the_firmwares_lines(canbench_c_firmware, capsys):
    build = canbench_c_firmware([ECHO], coverage=True)
    code, _out, _err = cli(["firmware", "run", str(build), "--duration", "0.5"], capsys)
    assert code == 0
    code, report, _err = cli(["firmware", "coverage", str(build)], capsys)
    assert code == 0
    lines = report.splitlines()
    assert lines[0].startswith(f"{ECHO}: ") and "lines executed" in lines[0]
    never = {int(line.split()[0]) for line in lines[1:]}
    source = ECHO.read_text().splitlines()
    echo_line = next(n for n, text in enumerate(source, 1) if "echo.id = frame->id" in text)
    tick_line = next(n for n, text in enumerate(source, 1) if "counter++;" in text)
    assert echo_line in never  # nothing was sent to it
    assert tick_line not in never

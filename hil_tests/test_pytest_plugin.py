"""The canbench pytest plugin, used the way a user's test suite uses it (through pytester)."""

import re
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

USER_TESTS = """
import can
import pytest
from canbench.pytest_plugin import expect_frame, expect_signal


@pytest.mark.canbench_bench("demo", rate_hz=50.0)
def test_sensor_and_echo(canbench_bench):
    bench = canbench_bench()
    sensor = expect_frame(bench.wire, "DemoSensor", within_s=0.05)
    echo = expect_frame(bench, 0x021, within_s=0.01)
    assert bytes(echo.data) == bytes(sensor.data)
    assert bench.params["rate_hz"] == 50.0  # from the marker
    peak = expect_signal(bench.wire, "DemoSensor", "sample", (990, 1000), within_s=1.0)
    assert 990 <= peak <= 1000
    assert bench.now_s < 1.0


def test_corrupted_frames_are_resent(canbench_bench, canbench_faults):
    bench = canbench_bench("demo")
    canbench_faults.corrupt(0x020, count=3)
    bench.run_for(0.2)
    assert bench.wire.error_frames == 3
    assert bench.result()["echoes"] == bench.result()["sensor_frames"]


def test_dropped_echo_never_reaches_a_tool(canbench_bench, canbench_faults):
    bench = canbench_bench("demo")
    tool = bench.bus("tool")
    canbench_faults.drop(0x021, receivers=["tool"])
    assert expect_frame(tool, 0x020, within_s=0.05).arbitration_id == 0x020
    with pytest.raises(AssertionError, match=r"no frame 0x021 received by tool within 0.1 s"):
        expect_frame(tool, 0x021, within_s=0.1)


def test_a_plain_world(canbench_world, canbench_log):
    path = canbench_log(canbench_world.wire("can0"))
    with can.Bus(interface="canbench", channel="can0") as a, can.Bus(
        interface="canbench", channel="can0"
    ) as b:
        a.send(can.Message(arbitration_id=0x55, data=b"x", is_extended_id=False))
        assert expect_frame(b, 0x55, within_s=0.01).data == b"x"
    assert path.parent.is_dir()
"""


def test_user_tests_using_the_fixtures_pass(pytester):
    pytester.makepyfile(test_user=USER_TESTS)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=4)


FAILING = """
import pytest


@pytest.mark.canbench_bench("demo")
def test_echo_count(canbench_bench):
    bench = canbench_bench()
    bench.run_for(0.1)
    assert bench.result()["echoes"] == 0


@pytest.mark.canbench_bench("demo")
def test_passes(canbench_bench):
    bench = canbench_bench()
    bench.run_for(0.1)
    assert bench.result()["echoes"] > 0
    (bench.log_path.parent / "log_of_the_passing_test").write_text(str(bench.log_path))
"""


def _log_paths(text: str) -> list[Path]:
    return [Path(p) for p in re.findall(r"^(/\S+\.log)$", text, flags=re.MULTILINE)]


def test_a_failing_test_keeps_its_log_and_names_it(pytester, tmp_path):
    pytester.makepyfile(test_failing=FAILING)
    copies = tmp_path / "ci-logs"
    result = pytester.runpytest("-p", "no:cacheprovider", f"--canbench-log-dir={copies}")
    result.assert_outcomes(passed=1, failed=1)
    output = result.stdout.str()
    assert "canbench wire logs" in output
    (log,) = _log_paths(output)
    assert "test_echo_count" in str(log)
    lines = log.read_text().splitlines()
    assert len(lines) == 20  # 0.1 s of demo: 10 sensor frames and 10 echoes
    assert all(" can0 02" in line for line in lines)  # only the demo's 0x020 and 0x021
    (copy,) = copies.iterdir()
    assert copy.read_text() == log.read_text() and "test_echo_count" in copy.name
    (note,) = pytester.path.parent.glob("**/log_of_the_passing_test")
    assert not Path(note.read_text()).exists()  # a passing test's log is not kept


def test_keep_logs_keeps_passing_logs_too(pytester):
    pytester.makepyfile(test_failing=FAILING)
    result = pytester.runpytest("-p", "no:cacheprovider", "--canbench-keep-logs", "-k", "passes")
    result.assert_outcomes(passed=1)
    (note,) = pytester.path.parent.glob("**/log_of_the_passing_test")
    assert Path(note.read_text()).stat().st_size > 0


MARKED = """
import pytest


@pytest.mark.canbench_bench("demo")
def test_on_demo(canbench_bench):
    assert canbench_bench().name == "demo"


@pytest.mark.canbench_bench("no_such_bench")
def test_on_a_bench_not_built_yet(canbench_bench):
    raise AssertionError("must not run")


def test_without_a_bench():
    pass
"""


def test_a_bench_that_is_not_registered_is_an_error_with_its_name(pytester):
    pytester.makepyfile(test_marked=MARKED)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*bench 'no_such_bench' is not registered*"])


def test_select_the_tests_of_one_bench(pytester):
    pytester.makepyfile(test_marked=MARKED)
    result = pytester.runpytest("-p", "no:cacheprovider", "--canbench-bench=demo")
    result.assert_outcomes(passed=1, deselected=2)
    unknown = pytester.runpytest("-p", "no:cacheprovider", "--canbench-bench=nope")
    assert unknown.ret == pytest.ExitCode.USAGE_ERROR
    unknown.stderr.fnmatch_lines(["*unknown bench 'nope'*"])


LEAKY = """
import can
from canbench.firmware.runtime.mcu import Mcu


class Idle:
    def __init__(self, mcu):
        pass

    def shutdown(self):
        pass


def test_leaks_a_bus(canbench_world):
    can.Bus(interface="canbench", channel="can0")


def test_firmware_peripherals_are_not_leaks(canbench_world):
    Mcu(canbench_world, "node", Idle)
    canbench_world.kernel.run_for(0.01)


def test_closes_its_bus(canbench_world):
    with can.Bus(interface="canbench", channel="can0"):
        pass
"""


def test_a_leaked_bus_warns_by_default(pytester):
    pytester.makepyfile(test_leaky=LEAKY)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=3, warnings=1)
    result.stdout.fnmatch_lines(
        ["*CanbenchBusLeakWarning: 1 CanbenchBus left open by*leaks_a_bus*"]
    )


def test_a_leaked_bus_fails_when_asked(pytester):
    pytester.makepyfile(test_leaky=LEAKY)
    result = pytester.runpytest("-p", "no:cacheprovider", "--canbench-bus-leaks=fail")
    result.assert_outcomes(passed=3, errors=1)
    result.stdout.fnmatch_lines(["*ERROR at teardown of test_leaks_a_bus*"])


EXPECT_FAILS = """
from canbench.pytest_plugin import expect_frame, expect_signal


def test_frame(canbench_bench):
    expect_frame(canbench_bench("demo").wire, 0x7FF, within_s=0.05)


def test_signal(canbench_bench):
    expect_signal(canbench_bench("demo").wire, "DemoSensor", "sample", (2000, 3000), by_s=0.5)
"""


def test_expectations_fail_with_what_was_seen(pytester):
    pytester.makepyfile(test_expect=EXPECT_FAILS)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(failed=2)
    result.stdout.fnmatch_lines(
        [
            "*no frame 0x7FF on wire can0 within 0.05 s (virtual t=0.000000..0.050000 s);"
            " seen 0x020 x5, 0x021 x5*",
            "*DemoSensor.sample never satisfied 2000 <= value <= 3000 by t=0.5 s*"
            "50 frames, last value*range seen [[]0, *]*",
        ]
    )


def test_fault_specs_reach_the_bench(pytester):
    pytester.makepyfile(
        test_spec="""
def test_spec(canbench_bench, canbench_faults):
    bench = canbench_bench("demo")
    canbench_faults.inject("corrupt:can0:id=0x021:count=2")
    bench.run_for(0.1)
    assert bench.wire.error_frames == 2
    assert set(canbench_faults.fault_targets()["wires"]) == {"can0"}
"""
    )
    pytester.runpytest("-p", "no:cacheprovider").assert_outcomes(passed=1)

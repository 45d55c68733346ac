"""Every parameter, duration and fault spec is checked before any simulated time passes: one
line on stderr, exit 2, no log written. Each parameter's declared range is where the bench
works, shown by a run at each end."""

import io
import json
import math

import pytest

from canbench.tools.cli import main
from canbench.tools.runner import RunOptions, run_scenario
from canbench.tools.scenario import CLOCK_END_S, Parameter, ScenarioError
from canbench.tools.scenarios import load_scenario, scenario_names


def refused(tmp_path, capsys, *argv):
    """Run the CLI with a log; assert exit 2, one error line, and no log file: nothing ran."""
    log = tmp_path / "run.log"
    code = main(["run", *argv, "--duration", "0.05", "--log", str(log)], out=io.StringIO())
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("canbench: error: "), err
    assert not log.exists()
    return lines[0]


@pytest.mark.parametrize(
    "setting",
    [
        "mass_kg=nan",
        "friction=nan",
        "friction=inf",
        "friction=0",
        "plant_rate_hz=nan",
        "plant_rate_hz=inf",
        "plant_rate_hz=1e308",
        "plant_rate_hz=999",
        "plant_rate_hz=4001",
        "sync_hz=nan",
        "sync_hz=49",
        "sync_hz=501",
        "sync_hz=1000",
        "x_mm=nan",
        "x_mm=inf",
        "x_mm=1e300",
        "y_mm=-1000",
        "angle_deg=-inf",
        "angle_deg=1e300",
        "hold_s=nan",
        "cycle_period_s=-1",
        "x_mm=\uff11\uff10",  # full-width "10"
        "noise=maybe",
    ],
)
def test_gripper_parameters_out_of_the_working_range_are_refused(tmp_path, capsys, setting):
    line = refused(tmp_path, capsys, "gripper", "--set", setting)
    assert repr(setting.split("=")[0]) in line


@pytest.mark.parametrize("setting", ["jitter_s=nan", "jitter_s=inf", "rate_hz=-inf"])
def test_demo_parameters_that_are_not_finite_are_refused(tmp_path, capsys, setting):
    refused(tmp_path, capsys, "demo", "--set", setting)


def test_a_parameter_given_twice_is_refused_not_last_wins(tmp_path, capsys):
    line = refused(tmp_path, capsys, "gripper", "--set", "mass_kg=0.1", "--set", "mass_kg=0.2")
    assert "given twice" in line


def test_an_unknown_parameter_is_refused(tmp_path, capsys):
    assert "no parameter 'mass'" in refused(tmp_path, capsys, "gripper", "--set", "mass=1")


@pytest.mark.parametrize("duration", ["1e300", "inf", "nan", str(2 * CLOCK_END_S)])
def test_a_duration_past_the_clocks_end_is_refused(capsys, duration):
    code = main(["run", "demo", "--duration", duration], out=io.StringIO())
    assert code == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.parametrize(
    ("spec", "why"),
    [
        ("reset:sensor@1e300", "clock's end"),
        ("drop:can0:from=1e300", "clock's end"),
        ("delay:can0:by=1e300", "clock's end"),
        ("reset:sensor@\uff11", "ASCII"),  # full-width "1"
        ("drop:can0:id=\uff11\uff12\uff13", "ASCII"),
        ("babble:can0:id=0x800", "11-bit"),
        ("spoof:can0:id=0x800:after=0x20:data=00", "11-bit"),
        ("drop:can0:receivers=nobody", "no receiver named 'nobody'"),
        ("drift:sensor:ppm=-1000000", "ppm"),
        ("drift:sensor:ppm=nan", "finite"),
        ("corrupt:can0:p=nan", "[0, 1]"),
        ("sensor:pot:noisy:sigma=-1", "not negative"),
        ("babble:can0:id=0x10:dlc=9", "at most 8"),
        ("spoof:can0:id=0x21:after=0x20:data=zz", "not a valid value"),
        ("spoof:can0:id=0x21:after=0x20:data=000102030405060708", "at most 8"),
        ("spoof:can0:id=0x21:after=0x20", "needs data="),
    ],
)
def test_bad_fault_specs_are_refused_before_the_run(tmp_path, capsys, spec, why):
    line = refused(tmp_path, capsys, "demo", "--fault", spec)
    assert why in line, line


def test_an_extended_babbler_needs_ext_yes(tmp_path):
    summary = run_scenario(
        RunOptions("demo", duration_s=0.01, faults=("babble:can0:id=0x800:ext=yes:period=1ms",))
    )
    assert "babbler1 floods 0x800" in summary["faults"][0]["action"]


def test_every_number_parameter_declares_a_finite_range():
    for name in scenario_names():
        for parameter in load_scenario(name).parameters:
            if parameter.numeric and parameter.choices is None:
                assert math.isfinite(parameter.minimum) and math.isfinite(parameter.maximum)
    with pytest.raises(TypeError, match="finite range"):
        Parameter("speed", 1.0, "no range")
    with pytest.raises(TypeError, match="needs a kind"):
        Parameter("x", None, "unset and untyped", minimum=0.0, maximum=1.0)


def test_an_unset_parameter_is_null_in_the_summary_and_no_value_is_nan(tmp_path):
    path = tmp_path / "summary.json"
    run_scenario(RunOptions("gripper", duration_s=0.05, summary_path=path))

    def no_constants(name):
        raise AssertionError(f"{name} in strict JSON")

    summary = json.loads(path.read_text(), parse_constant=no_constants)
    assert summary["params"]["x_mm"] is None and summary["params"]["angle_deg"] is None
    with pytest.raises(ScenarioError, match="finite"):
        run_scenario(RunOptions("gripper", duration_s=0.05, params={"x_mm": math.nan}))


@pytest.mark.parametrize("setting", [{"sync_hz": 50.0}, {"sync_hz": 500.0}])
def test_the_gripper_grasps_at_each_end_of_its_sync_range(setting):
    result = run_scenario(RunOptions("gripper", params=setting))["result"]
    assert result["grasped"] and result["phase"] == "FIRM"
    assert all(count == 0 for count in result["rejected_frames"].values())


@pytest.mark.parametrize("setting", [{"plant_rate_hz": 1000.0}, {"plant_rate_hz": 4000.0}])
def test_the_gripper_grasps_at_each_end_of_its_plant_rate_range(setting):
    result = run_scenario(RunOptions("gripper", params=setting))["result"]
    assert result["grasped"] and result["phase"] == "FIRM" and result["reason"] == "NONE"


@pytest.mark.parametrize(
    "setting",
    [
        {"x_mm": -20.0},
        {"x_mm": 20.0},
        {"y_mm": 30.0},
        {"angle_deg": -180.0},
        {"angle_deg": 180.0},
        {"friction": 0.1},
        {"friction": 2.0},
        {"mass_kg": 0.01},
        {"mass_kg": 1.0},
    ],
)
def test_the_gripper_grasps_at_each_end_of_its_pose_ranges(setting):
    result = run_scenario(RunOptions("gripper", params=setting))["result"]
    assert result["grasped"], result


def test_an_object_at_the_top_of_its_range_is_reported_out_of_reach():
    # the range reaches past the jaw so that the envelope's sweep can show where the gripper
    # rightly says NO_OBJECT (its bar group starts up to 110 mm out)
    result = run_scenario(RunOptions("gripper", params={"y_mm": 110.0}))["result"]
    assert result["phase"] == "FAILED" and result["reason"] == "NO_OBJECT"


def test_a_demo_at_its_top_rate_counts_the_full_tx_queue_instead_of_raising():
    summary = run_scenario(RunOptions("demo", duration_s=0.5, params={"rate_hz": 5000.0}))
    result = summary["result"]
    assert result["tx_queue_full"]["responder"] > 0
    assert result["echoes"] + result["tx_queue_full"]["responder"] <= result["sensor_frames"]
    assert summary["bus"]["peak_load"] > 0.99


@pytest.mark.parametrize(
    "setting",
    [
        {"rate_hz": 0.1},
        {"bitrate_bps": 10_000},
        {"bitrate_bps": 1_000_000, "rate_hz": 5000.0},
        {"jitter_s": 0.0},
        {"jitter_s": 0.01},
    ],
)
def test_the_demo_echoes_every_sensor_frame_at_each_end_of_its_ranges(setting):
    result = run_scenario(RunOptions("demo", duration_s=2.0, params=setting))["result"]
    # the last sensor frame may still be on its way back when the run ends
    assert result["sensor_frames"] - result["echoes"] in (0, 1)
    assert result["tx_queue_full"] == {"sensor": 0, "responder": 0}


def _edge_roll_ends() -> list[dict]:
    """Every number parameter of edge-roll at its minimum and its maximum, one at a time."""
    scenario = load_scenario("edge-roll")
    ends = []
    for p in scenario.parameters:
        if p.minimum is not None and p.name != "distance_m":
            ends += [{p.name: p.minimum}, {p.name: p.maximum}]
    return ends + [{"distance_m": 0.1}]


@pytest.mark.parametrize("setting", _edge_roll_ends(), ids=lambda s: ",".join(map(str, s.items())))
def test_edge_roll_runs_cleanly_at_each_end_of_its_ranges(setting):
    """At each end the bench runs to its end with every frame accepted and says truly whether
    the object stayed (the plant's h against the planner's band), with a reason when not."""
    params = {"distance_m": 0.15, **setting}
    result = run_scenario(RunOptions("edge-roll", duration_s=60.0, params=params))["result"]
    assert set(result["rejected_frames"].values()) == {0}
    assert set(result["module_errors"].values()) == {0}
    assert result["driver_done"] or not result["object_kept"]
    if result["object_kept"]:
        assert result["distance_with_object_m"] == pytest.approx(params["distance_m"], abs=0.01)
    else:
        assert result["lost_reason"] and result["lost_at_distance_m"] is not None


def _whole_arm_ends() -> list[dict]:
    """Every number parameter of whole-arm at its minimum and its maximum, one at a time."""
    ends = []
    for p in load_scenario("whole-arm").parameters:
        if p.numeric and p.choices is None:
            ends += [{p.name: p.minimum}, {p.name: p.maximum}]
    return [dict(t) for t in dict.fromkeys(tuple(e.items()) for e in ends)]  # x: one point


@pytest.mark.parametrize("setting", _whole_arm_ends(), ids=lambda s: ",".join(map(str, s.items())))
def test_whole_arm_grasps_at_each_end_of_its_ranges(setting):
    """At each end the two-arm bench plans, squeezes until the arms stop on the object and
    holds it, every module accepting every frame."""
    result = run_scenario(RunOptions("whole-arm", duration_s=10.0, params=setting))["result"]
    assert result["planned"] and result["termination"].startswith("stopped moving")
    assert result["object_held"] and result["modules_dropped"] == []
    assert set(result["rejected_frames"].values()) == {0}

"""Physical checks of the CKBot servo and wheel module plants (no firmware, no CAN)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canbench.plant.ckbot.gearmotor import DriveCommandError
from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params
from canbench.plant.ckbot.wheel_module import WheelModule, load_wheel_params

DT_S = 0.001
PARAMS = load_servo_params()
LIMIT_RAD = PARAMS.joint.joint_limit_rad


def make_servo(angle_rad: float = 0.0, seed: int = 1) -> ServoModule:
    return ServoModule(PARAMS, np.random.default_rng(seed), initial_angle_rad=angle_rad)


def p_loop_duty(module: ServoModule, target_rad: float, gain_per_rad: float = 8.0) -> float:
    """An ideal P position loop on the pot voltage, as firmware would close it."""
    angle_rad = PARAMS.potentiometer.angle_rad(module.pot_voltage_v())
    return float(np.clip(gain_per_rad * (target_rad - angle_rad), -1.0, 1.0))


def test_assumed_figures_are_rc_servo_class() -> None:
    gear = PARAMS.gearmotor
    assert 1.5 <= gear.stall_torque_nm <= 2.0
    assert gear.no_load_speed_rad_s * 60 / (2 * math.pi) == pytest.approx(60.0, rel=0.01)
    assert 0.3 < gear.gear_efficiency <= 1.0
    # electrical dynamics may be neglected: L/R well below the 1 ms step
    assert gear.electrical_time_constant_s < 0.2 * DT_S


@pytest.mark.parametrize(("angle_deg", "volts"), [(-90.0, 1.5), (0.0, 2.0), (90.0, 2.5)])
def test_pot_maps_joint_angle_to_volts(angle_deg: float, volts: float) -> None:
    module = make_servo(math.radians(angle_deg))
    samples = [module.pot_voltage_v() for _ in range(200)]
    assert np.mean(samples) == pytest.approx(volts, abs=0.001)
    assert PARAMS.potentiometer.ideal_voltage_v(math.radians(angle_deg)) == pytest.approx(volts)


@pytest.mark.parametrize("target_deg", [-60.0, 0.0, 35.0, 80.0])
def test_p_loop_settles_at_commanded_angle(target_deg: float) -> None:
    module = make_servo(math.radians(-10.0))
    target_rad = math.radians(target_deg)
    for _ in range(3000):
        module.set_drive(p_loop_duty(module, target_rad))
        module.step(DT_S)
    assert module.state.angle_rad == pytest.approx(target_rad, abs=math.radians(1.0))
    assert abs(module.state.speed_rad_s) < 0.05


def test_output_torque_never_exceeds_limit() -> None:
    module = make_servo()
    limit_nm = PARAMS.gearmotor.torque_limit_nm
    torques = []
    for k in range(4000):
        # full duty from rest, then reversed against an opposing external torque, then stalled
        duty = 1.0 if k < 1500 else -1.0
        module.set_drive(duty)
        module.step(DT_S, external_torque_nm=0.8 if k >= 1500 else 0.0)
        torques.append(module.state.motor_torque_nm)
    assert max(abs(t) for t in torques) <= limit_nm + 1e-12
    assert max(abs(t) for t in torques) == pytest.approx(limit_nm)  # the limit is reached


def test_no_load_speed_is_the_speed_limit() -> None:
    module = make_servo(-LIMIT_RAD)
    speeds = []
    for _ in range(400):
        module.set_drive(1.0)
        module.step(DT_S)
        speeds.append(module.state.speed_rad_s)
    no_load = PARAMS.gearmotor.no_load_speed_rad_s
    assert max(speeds) <= no_load
    assert max(speeds) > 0.95 * no_load


def test_joint_limits_hold_under_drive_and_external_torque() -> None:
    module = make_servo()
    for _ in range(5000):
        module.set_drive(1.0)
        module.step(DT_S, external_torque_nm=1.0)
        assert abs(module.state.angle_rad) <= LIMIT_RAD
    assert module.state.at_stop
    assert module.state.angle_rad == pytest.approx(LIMIT_RAD)
    assert module.pot_voltage_v() == pytest.approx(2.5, abs=0.005)
    # at the stop the motor stalls: torque at the current limit, speed zero
    assert module.state.motor_torque_nm == pytest.approx(PARAMS.gearmotor.torque_limit_nm)
    assert module.state.speed_rad_s == 0.0


def test_slack_module_is_backdriven() -> None:
    module = make_servo()
    module.go_slack()
    for _ in range(500):
        module.step(DT_S, external_torque_nm=0.2)
    assert module.state.angle_rad > math.radians(10.0)
    assert module.state.motor_torque_nm == 0.0
    assert module.state.current_a == 0.0


def test_slack_module_holds_against_torque_below_friction() -> None:
    module = make_servo()
    module.go_slack()
    for _ in range(500):
        module.step(DT_S, external_torque_nm=0.5 * PARAMS.gearmotor.friction_torque_nm)
    assert module.state.angle_rad == 0.0


def test_powered_module_resists_backdriving_harder_than_slack() -> None:
    slack, braked = make_servo(), make_servo()
    slack.go_slack()
    braked.set_drive(0.0, enabled=True)
    for _ in range(300):
        slack.step(DT_S, external_torque_nm=0.3)
        braked.step(DT_S, external_torque_nm=0.3)
    assert 0.0 < braked.state.angle_rad < 0.5 * slack.state.angle_rad


def test_current_sense_reports_motor_torque() -> None:
    module = make_servo(LIMIT_RAD)
    module.set_drive(0.5)
    module.step(DT_S)  # stalled against the +90 deg stop
    volts = np.mean([module.current_sense_v() for _ in range(200)])
    current_a = PARAMS.current_sense.current_a(volts)
    gear = PARAMS.gearmotor
    torque_nm = current_a * gear.gear_ratio * gear.gear_efficiency * gear.torque_constant_nm_a
    assert torque_nm == pytest.approx(0.5 * gear.stall_torque_nm, rel=0.02)


def test_implicit_step_is_stable_at_coarse_dt() -> None:
    module = make_servo()
    for _ in range(200):
        module.set_drive(p_loop_duty(module, 0.5, gain_per_rad=2.0))
        module.step(0.02)  # 20 ms, above the mechanical time constant
        assert abs(module.state.speed_rad_s) <= PARAMS.gearmotor.no_load_speed_rad_s
    assert module.state.angle_rad == pytest.approx(0.5, abs=0.02)


def test_pot_fault_hooks() -> None:
    module = make_servo(0.3)
    module.potentiometer.inject_fault("open")
    assert module.pot_voltage_v() == PARAMS.potentiometer.open_circuit_v
    module.potentiometer.inject_fault("noisy")
    noisy = np.std([module.pot_voltage_v() for _ in range(500)])
    module.potentiometer.remove_fault("noisy")
    clean = np.std([module.pot_voltage_v() for _ in range(500)])
    assert noisy > 10 * clean


def test_pot_noise_is_reproducible_from_the_seed() -> None:
    first = [make_servo(0.1, seed=7).pot_voltage_v() for _ in range(3)]
    second = [make_servo(0.1, seed=7).pot_voltage_v() for _ in range(3)]
    assert first == second


@pytest.mark.parametrize("duty", [1.5, -1.01, float("nan")])
def test_duty_outside_range_is_rejected(duty: float) -> None:
    with pytest.raises(DriveCommandError):
        make_servo().set_drive(duty)


def test_wheel_module_runs_continuously_at_duty_speed() -> None:
    params = load_wheel_params()
    wheel = WheelModule(params, np.random.default_rng(3))
    wheel.set_drive(0.5)
    for _ in range(5000):
        wheel.step(DT_S)
    gear = params.gearmotor
    # steady state on the torque line: tau_stall * d - c * w = friction + b * w
    expected = (gear.stall_torque_nm * 0.5 - gear.friction_torque_nm) / (
        gear.back_emf_damping_nm_s_rad + gear.viscous_damping_nm_s_rad
    )
    assert wheel.state.speed_rad_s == pytest.approx(expected, rel=1e-3)
    assert wheel.state.angle_rad > 2 * math.pi * 5  # well past any joint limit
    revolutions = wheel.state.angle_rad / (2 * math.pi)
    assert wheel.encoder_count() == pytest.approx(revolutions * 1024, abs=1)
    # full-duty no-load speed matches the +-9000 / 45 = 200 rpm motor-mode command range
    assert gear.no_load_speed_rad_s * 60 / (2 * math.pi) == pytest.approx(200.0, rel=0.01)

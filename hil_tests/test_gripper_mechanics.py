"""Physical behaviour of the scrollic gripper plant (plant/gripper)."""

import itertools
import math

import numpy as np
import pytest

from canbench.plant.gripper import GripperPlant, ObjectSpec, ObjectSpecError, load_gripper_config

DT_S = 1e-3


@pytest.fixture(scope="module")
def config():
    return load_gripper_config()


def run(plant: GripperPlant, duration_s: float, volts=None, dt_s: float = DT_S) -> list:
    if volts is not None:
        plant.set_motor_voltages(*volts)
    history = []
    for _ in range(round(duration_s / dt_s)):
        plant.step(dt_s)
        history.append(plant.truth)
    return history


@pytest.mark.parametrize("dt_s", [DT_S, DT_S / 2])  # pymunk at every 2nd / 4th plant step
def test_positive_squeeze_voltage_closes_symmetrically_and_raises_the_pot(config, dt_s):
    plant = GripperPlant(config, None, np.random.default_rng(0))
    g = config.geometry
    assert plant.truth.opening_width_m == pytest.approx(g.full_opening_m)
    v_open = plant.pot.wiper_voltage_v()
    run(plant, 0.3, (3.0, 0.0, 0.0), dt_s)
    truth = plant.truth
    assert truth.opening_width_m < g.full_opening_m - 0.01
    assert truth.squeeze_speed_rad_s > 0.0
    m = plant.mechanics
    assert m.left_finger.position.x == pytest.approx(-m.right_finger.position.x, abs=1e-6)
    # the pot follows the width relation of the geometry
    assert g.width_from_squeeze_angle_m(truth.squeeze_angle_rad) == pytest.approx(
        truth.opening_width_m, abs=1e-5
    )
    assert plant.pot.wiper_voltage_v() > v_open + 0.1
    # free running speed: Kt (V - Ke w)/R = b w + tau_c (+ guide friction is the same tau_c)
    p = config.squeeze_motor
    expected = (p.torque_constant_nm_a * 3.0 / p.resistance_ohm - p.coulomb_friction_nm) / (
        p.viscous_friction_nm_s_rad + p.electrical_damping_nm_s_rad
    )
    assert truth.squeeze_speed_rad_s == pytest.approx(expected, rel=0.02)
    # negative voltage opens again
    run(plant, 0.3, (-3.0, 0.0, 0.0))
    assert plant.truth.squeeze_speed_rad_s < 0.0


def test_currents_advance_every_plant_step_the_mechanism_every_solver_period(config):
    plant = GripperPlant(config, None, np.random.default_rng(0))
    plant.set_motor_voltages(3.0, 2.0, 2.0)
    dt_s = config.solver.solver_period_s / 2
    truths = []
    for _ in range(8):
        plant.step(dt_s)
        truths.append(plant.truth)
    assert plant.mechanics.solver_steps == 4
    currents = [t.squeeze_current_a for t in truths]
    assert all(later != earlier for earlier, later in itertools.pairwise(currents))
    # pymunk stepped at the 2nd, 4th... plant step, not at the one after; in between, the
    # motors' shafts (and the sensors on them) turn on at the last solver step's speed
    for moved, held in zip(truths[1:-1:2], truths[2::2], strict=True):
        assert held.opening_width_m == moved.opening_width_m
        assert held.left_roller_speed_rad_s == moved.left_roller_speed_rad_s
        assert held.left_roller_angle_rad == pytest.approx(
            moved.left_roller_angle_rad + moved.left_roller_speed_rad_s * dt_s, abs=1e-12
        )
    widths = [t.opening_width_m for t in truths[1::2]]
    assert all(later < earlier for earlier, later in itertools.pairwise(widths))


def test_closing_without_object_stops_at_the_closed_clearance(config):
    plant = GripperPlant(config, None, np.random.default_rng(0))
    run(plant, 1.5, (6.0, 0.0, 0.0))
    assert plant.truth.opening_width_m == pytest.approx(
        config.geometry.closed_clearance_m, abs=2e-4
    )
    assert abs(plant.truth.squeeze_speed_rad_s) < 0.05


def sphere_width_m(config, diameter_m: float, y_m: float) -> float:
    # roller centre at distance R + r from the object's centre, at the roller height
    g = config.geometry
    reach = g.roller_radius_m + 0.5 * diameter_m
    dy = min(abs(y_m - g.lower_roller_height_m), abs(y_m - g.upper_roller_height_m))
    return 2.0 * (math.sqrt(reach**2 - dy**2) - g.roller_radius_m)


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        (ObjectSpec("cube", size_m=0.040, y_m=0.040), 0.040),
        (ObjectSpec("sphere", size_m=0.060, y_m=0.040), None),
        (ObjectSpec("polyhedron16", size_m=0.050, y_m=0.040), None),
    ],
)
def test_closing_on_an_object_stops_the_fingers_at_its_width(config, spec, expected):
    if expected is None:
        if spec.shape == "sphere":
            expected = sphere_width_m(config, spec.size_m, spec.y_m)
        else:  # 16-gon: rollers meet its facets, i.e. its inscribed disc
            expected = sphere_width_m(config, spec.size_m * math.cos(math.pi / 16), spec.y_m)
    plant = GripperPlant(config, spec, np.random.default_rng(0))
    # contact at about 1 s; the fingers' impact overlap is pushed out within half a second
    history = run(plant, 1.5, (3.0, 0.0, 0.0))
    final = history[-1]
    assert final.opening_width_m == pytest.approx(expected, abs=1.5e-3)
    assert abs(final.squeeze_speed_rad_s) < 0.05  # stalled on the object
    assert final.contacts.left_upper and final.contacts.right_upper
    # the object is held, not squeezed out of the jaw
    x_m, y_m, _ = final.object_pose
    assert abs(x_m) < 2e-3 and y_m == pytest.approx(spec.y_m, abs=3e-3)
    # a stalled motor carries the current its voltage sets: i = V / R
    assert final.squeeze_current_a == pytest.approx(
        3.0 / config.squeeze_motor.resistance_ohm, rel=0.02
    )


def test_positive_roller_voltage_turns_rollers_inward_and_counts_up(config):
    plant = GripperPlant(config, None, np.random.default_rng(0))
    left0, right0 = plant.left_encoder.edge_index(), plant.right_encoder.edge_index()
    run(plant, 0.2, (0.0, 3.0, 3.0))
    m = plant.mechanics
    # left inward: upper clockwise, lower counter-clockwise; right mirrored
    assert m.left_rollers.upper.angular_velocity < 0 < m.left_rollers.lower.angular_velocity
    assert m.right_rollers.lower.angular_velocity < 0 < m.right_rollers.upper.angular_velocity
    # the unity spur gear: equal speed, opposite direction
    assert m.left_rollers.upper.angular_velocity == pytest.approx(
        -m.left_rollers.lower.angular_velocity, rel=1e-6
    )
    truth = plant.truth
    assert truth.left_roller_speed_rad_s > 0 and truth.right_roller_speed_rad_s > 0
    edges = config.encoder.edges_per_rev
    assert plant.left_encoder.edge_index() - left0 == math.floor(
        truth.left_roller_angle_rad / (2 * math.pi) * edges
    )
    assert plant.right_encoder.edge_index() > right0 + 100
    assert plant.left_current.output_voltage_v() > config.roller_current_sensor.offset_v


def test_inward_rollers_draw_an_object_from_outside_toward_the_palm(config):
    g = config.geometry
    spec = ObjectSpec("sphere", size_m=0.060, x_m=0.004, y_m=0.075)  # ~70 % above the rollers
    assert spec.y_m - g.upper_roller_height_m - g.roller_radius_m > -0.5 * spec.radius_m
    plant = GripperPlant(config, spec, np.random.default_rng(0))
    run(plant, 0.3, (1.5, 0.0, 0.0))
    history = run(plant, 3.5, (1.5, 3.0, 3.0))
    final = history[-1]
    x_m, y_m, _ = final.object_pose
    assert y_m < spec.y_m - 0.025  # drawn in by more than 25 mm
    assert g.lower_roller_height_m < y_m < g.upper_roller_height_m  # held between the pairs
    assert abs(x_m) < 2e-3
    # the gripper opened to let it in (the squeeze motor was backdriven)
    assert any(t.squeeze_speed_rad_s < -0.5 for t in history)
    # firm grasp: the counter-rotating pairs stall on the object
    assert abs(final.left_roller_speed_rad_s) < 0.1 and abs(final.right_roller_speed_rad_s) < 0.1


def test_outward_rollers_push_the_object_away(config):
    spec = ObjectSpec("sphere", size_m=0.060, y_m=0.070)
    plant = GripperPlant(config, spec, np.random.default_rng(0))
    run(plant, 0.3, (1.5, 0.0, 0.0))
    run(plant, 2.0, (1.5, -3.0, -3.0))
    assert plant.truth.object_pose[1] > spec.y_m + 0.01


@pytest.mark.parametrize(("y_m", "direction"), [(0.075, -1.0), (0.045, +1.0)])
def test_squeezing_backdrives_the_unpowered_rollers(config, y_m, direction):
    # The paper's sensing step: closing on the object turns the unpowered rollers through the
    # contact forces, inward if the object is inside the workspace (it slides toward the palm,
    # between the roller pairs), outward if it is mostly outside (it is squeezed out).
    spec = ObjectSpec("sphere", size_m=0.050, x_m=0.01, y_m=y_m)
    plant = GripperPlant(config, spec, np.random.default_rng(0))
    history = run(plant, 1.6, (3.0, 0.0, 0.0))
    first = next(i for i, t in enumerate(history) if t.contacts.right_upper)
    # the object sits off-centre: the right finger touches first and pushes it along the table
    assert not history[first].contacts.left_upper
    both = next(
        i for i, t in enumerate(history) if t.contacts.left_upper and t.contacts.right_upper
    )
    squeezed = history[both:]
    assert max(direction * t.left_roller_angle_rad for t in squeezed) > 0.05
    assert max(direction * t.right_roller_angle_rad for t in squeezed) > 0.05
    assert max(-direction * (t.object_pose[1] - y_m) for t in squeezed) > 2e-3


@pytest.mark.parametrize(
    "spec",
    [
        ObjectSpec("polyhedron12", size_m=0.05, y_m=0.075, angle_rad=0.2),
        ObjectSpec("cone", size_m=0.05, y_m=0.07),
        ObjectSpec("bar", size_m=0.09, thickness_m=0.01, y_m=0.07, angle_rad=1.2),
        ObjectSpec("polygon", vertices_m=((0, 0), (0.04, 0), (0.05, 0.03), (0.01, 0.04)), y_m=0.07),
    ],
)
def test_every_shape_is_stable_in_a_grasp(config, spec):
    plant = GripperPlant(config, spec, np.random.default_rng(0))
    run(plant, 0.3, (1.5, 0.0, 0.0))
    history = run(plant, 1.5, (1.5, 2.0, 2.0))
    for t in history:
        x_m, y_m, _ = t.object_pose
        assert math.isfinite(x_m) and abs(x_m) < 0.1 and -0.01 < y_m < 0.3
        assert config.geometry.closed_clearance_m - 1e-3 < t.opening_width_m
        assert t.opening_width_m < config.geometry.full_opening_m + 1e-3


def test_bad_object_specs_raise():
    with pytest.raises(ObjectSpecError):
        ObjectSpec("torus")
    with pytest.raises(ObjectSpecError):
        ObjectSpec("polygon", vertices_m=((0, 0), (1, 1), (1, 0), (0, 1)))  # self-crossing
    with pytest.raises(ObjectSpecError):
        ObjectSpec("sphere", mass_kg=0.0)

"""Emulated sensors (plant/sensors): what the pins show, and their fault hooks."""

import math

import numpy as np
import pytest

from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
from canbench.plant.gripper import load_gripper_config
from canbench.plant.sensors.current_sensor import (
    CurrentSensor,
    CurrentSensorParams,
)
from canbench.plant.sensors.encoder import (
    EncoderParams,
    QuadratureEncoder,
)
from canbench.plant.sensors.potentiometer import Potentiometer, PotentiometerParams


def quantize(volts: float, vref_v: float = 3.3, bits: int = 12) -> int:
    """What a 12-bit ADC makes of the pin (the real one is the firmware HAL's peripheral)."""
    full = (1 << bits) - 1
    return min(full, max(0, round(volts / vref_v * full)))


@pytest.fixture
def config():
    return load_gripper_config()


def quiet_pot(config, noise_sigma_v=0.0) -> Potentiometer:
    p = config.potentiometer
    params = PotentiometerParams(
        p.supply_v, p.electrical_travel_rad, p.offset_v, noise_sigma_v, p.floating_v
    )
    return Potentiometer(params, np.random.default_rng(1))


# -- potentiometer -----------------------------------------------------------------------------
def test_pot_reading_is_monotonic_in_opening_width_over_the_full_stroke(config):
    g = config.geometry
    pot = quiet_pot(config, config.potentiometer.noise_sigma_v)
    widths, counts = [], []
    for theta in np.linspace(0.0, g.squeeze_stroke_rad, 200):
        pot.set_shaft_angle(g.pot_angle_rad(theta))
        widths.append(g.width_from_squeeze_angle_m(theta))
        counts.append(np.mean([quantize(pot.wiper_voltage_v()) for _ in range(16)]))
    assert widths[0] == pytest.approx(g.full_opening_m)
    assert widths[-1] == pytest.approx(g.closed_clearance_m)
    # closing (width falling) raises the reading, strictly, with margin over the noise
    assert all(np.diff(counts) > 0)
    # the whole stroke stays on the track: no dead-band reading inside it
    assert counts[0] > 0 and counts[-1] < 4095


def test_pot_maps_angle_linearly_and_floats_in_the_dead_band(config):
    pot = quiet_pot(config)
    p = pot.params
    pot.set_shaft_angle(math.pi)  # mid-track
    assert pot.wiper_voltage_v() == pytest.approx(0.5 * p.supply_v)
    pot.set_shaft_angle(p.track_start_rad + 0.25 * p.electrical_travel_rad + 2 * math.pi)
    assert pot.wiper_voltage_v() == pytest.approx(0.25 * p.supply_v)  # single turn: wraps
    pot.set_shaft_angle(0.5 * p.track_start_rad)  # in the dead band at the wrap
    assert pot.wiper_voltage_v() == p.floating_v


def test_pot_faults(config):
    pot = quiet_pot(config)
    pot.set_shaft_angle(math.pi)
    pot.inject_fault("open")
    assert pot.wiper_voltage_v() == pot.params.floating_v
    pot.inject_fault("noisy", sigma_v=0.1)
    samples = [pot.wiper_voltage_v() for _ in range(2000)]
    assert np.std(samples) == pytest.approx(0.1, rel=0.1)
    pot.remove_fault("noisy")
    assert pot.wiper_voltage_v() == pytest.approx(0.5 * pot.params.supply_v)


def test_pot_noise_is_seeded(config):
    def samples(seed):
        pot = Potentiometer(config.potentiometer, np.random.default_rng(seed))
        pot.set_shaft_angle(2.0)
        return [pot.wiper_voltage_v() for _ in range(5)]

    assert samples(7) == samples(7)
    assert samples(7) != samples(8)


# -- encoder -----------------------------------------------------------------------------------
@pytest.mark.parametrize("revolutions", [1, 3, -2])
def test_encoder_counts_4_lines_per_revolution(config, revolutions):
    lines = config.encoder.lines_per_rev
    encoder = QuadratureEncoder(config.encoder, np.random.default_rng(0))
    now = [0.0]
    decoder = QuadratureDecoder(encoder.edge_index, lambda: now[0], max_edge_rate_hz=1e6)
    dt_s = 1e-3
    # 2 rev/s: 4000 edges/s, a few edges per sample
    steps = round(abs(revolutions) / 2.0 / dt_s)
    for k in range(1, steps + 1):
        encoder.set_shaft_angle(math.copysign(2 * math.pi * 2.0 * k * dt_s, revolutions))
        now[0] = k * dt_s
        position = decoder.read()
    assert encoder.edge_index() == 4 * lines * revolutions
    assert position == 4 * lines * revolutions
    assert decoder.missed_edges == 0


def test_encoder_ab_levels_follow_gray_code():
    encoder = QuadratureEncoder(EncoderParams(lines_per_rev=1), np.random.default_rng(0))
    seen = []
    for quarter in range(9):
        encoder.set_shaft_angle((quarter + 0.5) * math.pi / 2)
        seen.append(encoder.ab_levels())
    assert seen[:5] == [(0, 0), (0, 1), (1, 1), (1, 0), (0, 0)]
    # exactly one of A, B changes per edge
    for before, after in zip(seen, seen[1:], strict=False):
        assert sum(a != b for a, b in zip(before, after, strict=True)) == 1


def test_decoder_misses_edges_above_its_rate(config):
    lines = config.encoder.lines_per_rev
    encoder = QuadratureEncoder(config.encoder, np.random.default_rng(0))
    now = [0.0]
    decoder = QuadratureDecoder(encoder.edge_index, lambda: now[0], max_edge_rate_hz=10_000.0)
    dt_s = 1e-3
    speed_rev_s = 10.0  # 20 000 edges/s, twice what the decoder can count
    for k in range(1, 101):
        encoder.set_shaft_angle(2 * math.pi * speed_rev_s * k * dt_s)
        now[0] = k * dt_s
        position = decoder.read()
    true_edges = encoder.edge_index()
    assert true_edges == 4 * lines * 1
    assert position == pytest.approx(10_000.0 * 0.1, abs=1)
    assert decoder.missed_edges == true_edges - position


def test_encoder_faults(config):
    encoder = QuadratureEncoder(config.encoder, np.random.default_rng(3))
    encoder.set_shaft_angle(1.0)
    before = encoder.edge_index()
    encoder.inject_fault("disconnect")
    encoder.set_shaft_angle(5.0)
    assert encoder.edge_index() == before and encoder.ab_levels() == encoder.ab_levels()
    encoder.remove_fault("disconnect")
    encoder.set_shaft_angle(6.0)
    lost = config.encoder.edges_per_rev * (5.0 - 1.0) / (2 * math.pi)
    assert encoder.edge_index() == pytest.approx(config.encoder.edge_index_of(6.0) - lost, abs=2)

    # missing edges: about the given fraction, reproducible with the seed
    def run(seed):
        enc = QuadratureEncoder(config.encoder, np.random.default_rng(seed))
        enc.inject_fault("missing-edges", fraction=0.25)
        for k in range(1, 1001):
            enc.set_shaft_angle(k * 0.01)
        return enc.edge_index()

    true_index = config.encoder.edge_index_of(10.0)
    assert run(4) == run(4)
    assert run(4) == pytest.approx(0.75 * true_index, rel=0.05)


# -- current sensor ----------------------------------------------------------------------------
def test_current_sensor_gain_offset_and_rails(config):
    p = config.squeeze_current_sensor
    quiet = CurrentSensorParams(p.supply_v, p.gain_v_per_a, p.offset_v, 0.0)
    sensor = CurrentSensor(quiet, np.random.default_rng(0))
    sensor.set_current(0.0)
    assert sensor.output_voltage_v() == pytest.approx(p.offset_v)
    sensor.set_current(2.0)
    assert sensor.output_voltage_v() == pytest.approx(p.offset_v + 2.0 * p.gain_v_per_a)
    assert quiet.current_from_voltage_a(sensor.output_voltage_v()) == pytest.approx(2.0)
    sensor.set_current(-3.0)
    assert sensor.output_voltage_v() < p.offset_v
    sensor.set_current(1e3)
    assert sensor.output_voltage_v() == p.supply_v
    sensor.set_current(-1e3)
    assert sensor.output_voltage_v() == 0.0


def test_current_sensor_noise_and_faults(config):
    sensor = CurrentSensor(config.roller_current_sensor, np.random.default_rng(5))
    sensor.set_current(1.0)
    samples = [sensor.output_voltage_v() for _ in range(2000)]
    assert np.std(samples) == pytest.approx(config.roller_current_sensor.noise_sigma_v, rel=0.1)
    sensor.inject_fault("stuck", value_v=1.0)
    sensor.set_current(-2.0)
    assert sensor.output_voltage_v() == 1.0
    sensor.inject_fault("saturated", rail="low")
    assert sensor.output_voltage_v() == 0.0
    sensor.remove_fault("saturated")
    assert sensor.output_voltage_v() < config.roller_current_sensor.offset_v

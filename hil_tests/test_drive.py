"""The DD drive on a real plant motor: torque tracking, estimator, and the safety reactions.

Each test wires one drive MCU (built by `build_drive`) to one plant `DcMotor` with its sensors,
stepped at 10 kHz on the kernel, and plays the supervisor with raw CANopen frames: SYNC at
200 Hz, heartbeat 0x710 every 50 ms, RPDO1 commands.
"""

from __future__ import annotations

import struct

import can
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.canopen import cob_id
from canbench.firmware.drive.cia402 import Cia402, State
from canbench.firmware.drive.config import load_drive_config
from canbench.firmware.drive.estimator import ConstantVelocityKalman
from canbench.firmware.drive.node import DrivePins, build_drive
from canbench.firmware.drive.safety import EMCY_OVER_CURRENT, Fault
from canbench.firmware.supervisor.canopen_master import cia402_state
from canbench.plant.gripper.config import load_gripper_config
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.motors.dc_motor import DcMotor
from canbench.plant.motors.params import load_amplifier_params, load_motor_params
from canbench.plant.sensors.current_sensor import CurrentSensor
from canbench.plant.sensors.encoder import QuadratureEncoder
from canbench.plant.sensors.potentiometer import Potentiometer
from canbench.plant.world import World

PLANT_DT_S = 1e-4
SYNC_PERIOD_S = 0.005
HEARTBEAT_PERIOD_S = 0.05
SUPERVISOR = 0x10
EMCY = struct.Struct("<HBBhH")
NODES = {"squeeze": 1, "left": 2, "right": 3}


class MotorRig:
    """One plant motor and its sensors; `load(angle, speed)` is the external torque (N m)."""

    def __init__(self, world: World, instance: str, load=None) -> None:
        cfg = load_gripper_config()
        squeeze = instance == "squeeze"
        self.geometry = cfg.geometry
        self.motor = DcMotor(load_motor_params("squeeze" if squeeze else "roller"))
        rng = world.kernel.rng
        sensor_params = cfg.squeeze_current_sensor if squeeze else cfg.roller_current_sensor
        self.current_sensor = CurrentSensor(sensor_params, rng(f"rig.{instance}.current"))
        self.pot = Potentiometer(cfg.potentiometer, rng("rig.pot")) if squeeze else None
        self.encoder = None if squeeze else QuadratureEncoder(cfg.encoder, rng("rig.encoder"))
        self.load = load or (lambda angle, speed: 0.0)
        self.volts = 0.0
        self.bridge_on = False  # the drive's enable line: low at reset
        self.clamp_v = load_amplifier_params().freewheel_clamp_v
        self.max_abs_current_a = 0.0
        self._sense()
        pins = DrivePins(
            motor_volts=self._set_volts,
            current_sense_v=self.current_sensor.output_voltage_v,
            pot_v=self.pot.wiper_voltage_v if self.pot else None,
            encoder_edges=self.encoder.edge_index if self.encoder else None,
            bridge_enable=self._set_bridge,
        )
        self.mcu = build_drive(world, instance, pins)
        world.kernel.every(PLANT_DT_S, self._step, priority=PRIORITY_PLANT, name="rig")

    def _set_volts(self, volts: float) -> None:
        self.volts = volts

    def _set_bridge(self, enabled: bool) -> None:
        self.bridge_on = enabled

    def _sense(self) -> None:
        s = self.motor.state
        self.current_sensor.set_current(s.current_a)
        if self.pot is not None:
            self.pot.set_shaft_angle(self.geometry.pot_angle_rad(s.angle_rad))
        if self.encoder is not None:
            self.encoder.set_shaft_angle(s.angle_rad)

    def _step(self) -> None:
        s = self.motor.state
        load = self.load(s.angle_rad, s.speed_rad_s)
        if self.bridge_on:
            self.motor.step(self.volts, load, PLANT_DT_S)
        else:
            self.motor.step_open(self.clamp_v, load, PLANT_DT_S)
        self.max_abs_current_a = max(self.max_abs_current_a, abs(s.current_a))
        self._sense()


class Supervisor:
    """The CANopen master side, raw frames on its own bus."""

    def __init__(self, world: World, node_id: int) -> None:
        self.world = world
        self.kernel = world.kernel
        self.node_id = node_id
        self.bus = CanbenchBus("can0", world=world, bitrate=1_000_000, node_name="supervisor")
        self.frames: list[tuple[float, can.Message]] = []
        world.wire("can0").add_tap(self._tap)
        self.sync = self.bus.send_periodic(self._msg(cob_id.SYNC, b""), SYNC_PERIOD_S)
        self.heartbeat = self.bus.send_periodic(
            self._msg(cob_id.HEARTBEAT_BASE + SUPERVISOR, b"\x05"), HEARTBEAT_PERIOD_S
        )

    @staticmethod
    def _msg(arbitration_id: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)

    def _tap(self, event) -> None:
        if event.msg is not None:
            self.frames.append((event.end_ns / 1e9, event.msg))

    def command(self, controlword: int, torque_permille: int = 0) -> None:
        payload = struct.pack("<Hh", controlword, torque_permille)
        self.bus.send(self._msg(cob_id.RPDO1_BASE + self.node_id, payload))
        self.kernel.run_for(2 * SYNC_PERIOD_S)

    def enable(self, torque_permille: int = 0) -> None:
        self.bus.send(self._msg(cob_id.NMT, bytes([0x01, self.node_id])))
        self.kernel.run_for(0.01)
        for controlword in (0x06, 0x07):
            self.command(controlword)
        self.command(0x0F, torque_permille)

    def sdo_write(self, index: int, sub: int, fmt: str, value: int) -> None:
        data = struct.pack("<" + fmt, value)
        command = 0x23 | (4 - len(data)) << 2
        payload = struct.pack("<BHB", command, index, sub) + data.ljust(4, b"\0")
        self.bus.send(self._msg(cob_id.SDO_RX_BASE + self.node_id, payload))
        self.kernel.run_for(0.005)

    def emcys(self, since_s: float = 0.0) -> list[tuple[float, tuple]]:
        cob = cob_id.EMCY_BASE + self.node_id
        return [
            (t, EMCY.unpack(bytes(m.data)))
            for t, m in self.frames
            if m.arbitration_id == cob and t >= since_s
        ]

    def tpdos(self, base: int, fmt: str, since_s: float) -> list[tuple]:
        cob = base + self.node_id
        return [
            struct.unpack(fmt, bytes(m.data))
            for t, m in self.frames
            if m.arbitration_id == cob and t >= since_s
        ]

    def close(self) -> None:
        self.sync.stop()
        self.heartbeat.stop()
        self.bus.shutdown()


class Bench:
    def __init__(self, instance: str, load=None) -> None:
        self.world = World(11)
        self.kernel = self.world.kernel
        self.config = load_drive_config(instance)
        self.supervisor = Supervisor(self.world, NODES[instance])
        self.rig = MotorRig(self.world, instance, load)
        self.kernel.run_for(0.06)  # boot, first supervisor heartbeats heard

    @property
    def app(self):
        return self.rig.mcu.app

    def mean_true_current_a(self, duration_s: float) -> float:
        samples = []
        task = self.kernel.every(
            PLANT_DT_S, lambda: samples.append(self.rig.motor.state.current_a), name="probe"
        )
        self.kernel.run_for(duration_s)
        task.stop()
        return sum(samples) / len(samples)

    def close(self) -> None:
        self.rig.mcu.hold_in_reset()
        self.supervisor.close()


@pytest.fixture
def make_bench():
    benches = []

    def make(instance: str, load=None) -> Bench:
        benches.append(Bench(instance, load))
        return benches[-1]

    yield make
    for bench in benches:
        bench.close()


def held_rotor(angle_rad: float, speed_rad_s: float) -> float:
    """A stiff, damped load: the rotor barely moves (an object firmly held)."""
    return -50.0 * angle_rad - 0.05 * speed_rad_s


def viscous_load(angle_rad: float, speed_rad_s: float) -> float:
    return -1.0e-3 * speed_rad_s


# -- the current loop ------------------------------------------------------------------------------
@pytest.mark.parametrize("instance", ["squeeze", "left"])
def test_current_loop_holds_the_commanded_torque_on_a_held_rotor(make_bench, instance):
    bench = make_bench(instance, held_rotor)
    bench.supervisor.enable(400)
    start = bench.kernel.now_s
    expected_a = 0.4 * bench.config.rated_current_a  # i = 0.4 tau_rated / Kt
    assert bench.mean_true_current_a(0.1) == pytest.approx(expected_a, rel=0.02)
    torque_actual = [t for _, t, _ in bench.supervisor.tpdos(cob_id.TPDO1_BASE, "<Hhi", start)]
    assert sum(torque_actual) / len(torque_actual) == pytest.approx(400, abs=15)
    assert bench.app.state is State.OPERATION_ENABLED
    assert bench.app.faults == 0


def test_torque_step_settles_within_a_few_loop_ticks(make_bench):
    bench = make_bench("left", held_rotor)
    bench.supervisor.enable(0)
    bench.supervisor.bus.send(
        can.Message(arbitration_id=0x202, data=struct.pack("<Hh", 0x0F, 500), is_extended_id=False)
    )
    rig, target_a = bench.rig, 0.5 * bench.config.rated_current_a
    assert bench.kernel.run_until(lambda: rig.motor.state.current_a > 0.1, 0.02)
    bench.kernel.run_for(0.002)  # four ticks of the 2 kHz loop
    assert rig.motor.state.current_a == pytest.approx(target_a, rel=0.05)
    assert rig.max_abs_current_a < 1.15 * target_a  # no wild overshoot


def contact_after_free_travel(angle_rad: float, speed_rad_s: float) -> float:
    """Free travel for 0.02 rad, then a compliant, damped contact that stops the rotor within
    a few milliseconds, as an object does when the fingers reach it."""
    squeeze = angle_rad - 0.02
    return -1.5 * squeeze - 0.01 * speed_rad_s if squeeze > 0.0 else 0.0


def test_the_current_stays_at_the_torque_limit_while_a_contact_stops_the_motor(make_bench):
    # at speed the PI's integral carries back-EMF the lagging Kalman speed misses; the contact
    # takes it away within milliseconds. The foldback takes a measured excess beyond the limit
    # and its noise band out at the next tick, so it lasts a few ticks, not the integral's time
    # (without the foldback: 19 ms beyond the band, 12 % over the limit)
    bench = make_bench("squeeze", contact_after_free_travel)
    bench.supervisor.sdo_write(0x6072, 0, "H", 300)  # max torque, before enabling
    rig, config = bench.rig, bench.config
    samples: list[tuple[float, float]] = []
    task = bench.kernel.every(
        PLANT_DT_S,
        lambda: samples.append((rig.motor.state.current_a, rig.motor.state.speed_rad_s)),
        name="probe",
    )
    bench.supervisor.enable(1000)
    bench.kernel.run_for(0.15)
    task.stop()
    limit_a = 0.3 * config.rated_current_a
    above_a = limit_a + config.current_limit_band_sigmas * config.current_noise_a
    currents = [current for current, _ in samples]
    speeds = [speed for _, speed in samples]
    assert max(speeds) > 10.0 and abs(speeds[-1]) < 0.1  # it ran, then the contact held it
    assert sum(currents[-200:]) / 200 == pytest.approx(limit_a, rel=0.02)
    longest = run = 0
    for current in currents:
        run = run + 1 if current > above_a else 0
        longest = max(longest, run)
    assert longest * PLANT_DT_S <= 0.005
    still = max(k for k, speed in enumerate(speeds) if abs(speed) > 0.5)
    assert max(currents[still:]) <= above_a  # once the rotor is still, the limit and its band


def test_free_rotor_accelerates_as_torque_over_inertia_and_the_kalman_speed_follows(make_bench):
    bench = make_bench("left", viscous_load)
    bench.supervisor.enable(100)  # 0.06 N m, on since the SYNC after the command
    p, state = bench.rig.motor.params, bench.rig.motor.state
    torque = 0.1 * bench.config.rated_torque_nm
    damping = p.viscous_friction_nm_s_rad + 1.0e-3  # motor bearings + the load
    w1 = state.speed_rad_s
    bench.kernel.run_for(0.005)
    w2 = state.speed_rad_s
    # J dw/dt = tau - tau_c - (b + c) w
    expected = (torque - p.coulomb_friction_nm - damping * 0.5 * (w1 + w2)) / p.rotor_inertia_kg_m2
    assert (w2 - w1) / 0.005 == pytest.approx(expected, rel=0.1)
    bench.kernel.run_for(0.3)  # steady speed: tau = tau_c + (b + c) w
    steady = (torque - p.coulomb_friction_nm) / damping
    true_speed = state.speed_rad_s
    assert true_speed == pytest.approx(steady, rel=0.05)
    velocity = bench.supervisor.tpdos(cob_id.TPDO2_BASE, "<ih", bench.kernel.now_s - 0.02)
    reported_rad_s = velocity[-1][0] / bench.config.encoder_counts_per_rad
    assert reported_rad_s == pytest.approx(true_speed, rel=0.03)


def test_profile_torque_mode_ramps_at_the_torque_slope(make_bench):
    bench = make_bench("left", held_rotor)
    bench.supervisor.sdo_write(0x6060, 0, "b", 4)
    bench.supervisor.sdo_write(0x6087, 0, "I", 1000)  # per mille per second
    bench.supervisor.enable(0)
    bench.supervisor.command(0x0F, 500)  # applied on reception in mode 4
    start = bench.kernel.now_s
    bench.kernel.run_for(0.2 - (bench.kernel.now_s - start))
    rated_a = bench.config.rated_current_a
    # after ~0.2 s at 1000 per mille/s: about 200 per mille, far from the 500 target
    assert bench.rig.motor.state.current_a == pytest.approx(0.2 * rated_a, abs=0.03 * rated_a)


# -- safety reactions ------------------------------------------------------------------------------
def test_heartbeat_loss_reaches_the_safe_state_within_three_periods_with_emcy_8130(make_bench):
    bench = make_bench("right", held_rotor)
    bench.supervisor.enable(300)
    bench.supervisor.heartbeat.stop()
    bench.kernel.run_for(0.001)  # a beat already queued still goes out
    beats = [t for t, m in bench.supervisor.frames if m.arbitration_id == 0x700 + SUPERVISOR]
    last_beat_s = beats[-1]
    rig = bench.rig
    assert bench.kernel.run_until(lambda: bench.app.state is State.FAULT, 0.5)
    safe_s = bench.kernel.now_s
    assert safe_s - last_beat_s <= 3 * HEARTBEAT_PERIOD_S + 0.010  # + fault-reaction ramp
    assert safe_s - last_beat_s > 3 * HEARTBEAT_PERIOD_S  # not before the consumer time
    bench.kernel.run_for(0.01)
    assert rig.volts == 0.0 and abs(rig.motor.state.current_a) < 0.05
    (t, (code, register, source, detail, _)), *_ = bench.supervisor.emcys()
    assert (code, source, detail) == (0x8130, 6, SUPERVISOR)
    assert register & 0x11 == 0x11  # generic + communication
    assert t <= safe_s


def test_fault_reset_only_once_the_heartbeat_is_back(make_bench):
    bench = make_bench("left", held_rotor)
    bench.supervisor.enable(0)
    bench.supervisor.heartbeat.stop()
    bench.kernel.run_for(0.3)
    assert bench.app.state is State.FAULT
    bench.supervisor.command(0x00)
    bench.supervisor.command(0x80)  # fault reset while still lost: refused
    assert bench.app.state is State.FAULT
    bench.supervisor.heartbeat.start()
    bench.kernel.run_for(0.1)
    bench.supervisor.command(0x00)
    bench.supervisor.command(0x80)
    assert bench.app.state is State.SWITCH_ON_DISABLED
    codes = [emcy[0] for _, emcy in bench.supervisor.emcys()]
    assert codes == [0x8130, 0x0000]


def test_pot_open_circuit_is_reported_and_the_torque_stays_tame(make_bench):
    bench = make_bench("squeeze", held_rotor)
    bench.supervisor.enable(300)
    rig = bench.rig
    rig.max_abs_current_a = 0.0
    injected_s = bench.kernel.now_s
    rig.pot.inject_fault("open")
    assert bench.kernel.run_until(lambda: bench.app.state is State.FAULT, 0.1)
    assert bench.kernel.now_s - injected_s <= bench.config.pot_fault_debounce_s + 0.01
    bench.kernel.run_for(0.002)  # the EMCY on the wire
    (_, (code, _, source, detail_mv, _)), *_ = bench.supervisor.emcys(injected_s)
    assert (code, source) == (0x7300, 1)
    assert detail_mv < 150  # the floating wiper reads about 0 V
    assert rig.max_abs_current_a < 1.1 * 0.3 * bench.config.rated_current_a
    bench.kernel.run_for(0.01)
    assert rig.volts == 0.0


@pytest.mark.parametrize("sigma_v", [0.05, 0.3])  # the fault spec's default, the matrix's
def test_a_noisy_pot_is_reported_before_the_noise_becomes_torque(make_bench, sigma_v):
    bench = make_bench("squeeze", held_rotor)
    bench.supervisor.enable(300)
    rig, config = bench.rig, bench.config
    rig.max_abs_current_a = 0.0
    injected_s = bench.kernel.now_s
    rig.pot.inject_fault("noisy", sigma_v=sigma_v)
    assert bench.kernel.run_until(lambda: bench.app.faults, 0.2)
    detecting_peak_a = rig.max_abs_current_a
    assert bench.kernel.run_until(lambda: bench.app.state is State.FAULT, 0.01)
    # the block under way, then one whole block, at the 1 kHz estimator rate, plus one period
    bound_s = (2 * config.pot_noise_window_samples + 1) * config.estimator_period_s
    assert bench.kernel.now_s - injected_s <= bound_s
    bench.kernel.run_for(0.002)  # the EMCY on the wire
    (_, (code, _, source, _, _)), *_ = bench.supervisor.emcys(injected_s)
    assert (code, source) == (0x7300, 1)
    assert [fault.name for _, fault in bench.app.fault_log] == ["POT"]
    # meanwhile the noisy angle fed the Kalman speed, hence the back-EMF feedforward: with the
    # wiper at 0.29 V next to the band's low edge (the clipped samples bias the estimate), 0.3 V
    # of noise took the current to 1.8 x its demand (1.1 x at 0.05 V), inside the motor's rating
    demand_a = 0.3 * config.rated_current_a
    assert detecting_peak_a < min(2.0 * demand_a, config.rated_current_a)
    bench.kernel.run_for(0.01)
    assert rig.volts == 0.0


def test_full_torque_reversals_across_the_stroke_are_no_pot_noise(make_bench):
    """Plant noise (2 mV) and the hardest motion the squeeze motor can make: peak torque
    reversed every 0.1 s, the shaft swinging between about 0.4 and 8.7 rad at up to the 88 rad/s
    the supply allows (pot 0.3 to 1.8 V, inside its band). Not a single implausible step."""
    bench = make_bench("squeeze", viscous_load)
    bench.supervisor.enable(0)
    check, motor = bench.app.pot_check, bench.rig.motor.state
    hits, speeds, angles = [], [], []

    def probe() -> None:
        hits.append(check._hits)
        speeds.append(abs(motor.speed_rad_s))
        angles.append(motor.angle_rad)

    task = bench.kernel.every(1e-3, probe, name="probe")
    for k in range(12):
        torque = -1000 if k % 2 else 1000
        bench.supervisor.bus.send(
            can.Message(
                arbitration_id=0x201, data=struct.pack("<Hh", 0x0F, torque), is_extended_id=False
            )
        )
        bench.kernel.run_for(0.1)
    task.stop()
    assert max(speeds) > 80.0 and max(angles) - min(angles) > 7.0
    assert max(hits) == 0
    assert bench.app.faults == 0
    assert bench.app.state is State.OPERATION_ENABLED


def test_a_disconnected_encoder_is_caught_by_the_back_emf_rule(make_bench):
    bench = make_bench("left", viscous_load)
    bench.supervisor.enable(80)
    bench.kernel.run_for(0.2)
    assert bench.rig.motor.state.speed_rad_s > 10.0
    injected_s = bench.kernel.now_s
    bench.rig.encoder.inject_fault("disconnect")
    assert bench.kernel.run_until(lambda: bench.app.state is State.FAULT, 0.2)
    assert bench.kernel.now_s - injected_s <= 2 * bench.config.encoder_check_window_s + 0.005
    bench.kernel.run_for(0.002)  # the EMCY on the wire
    (_, (code, _, source, _, _)), *_ = bench.supervisor.emcys(injected_s)
    assert (code, source) == (0x7305, 2)


def test_missing_encoder_edges_at_speed_are_caught_before_the_torque_strays(make_bench):
    bench = make_bench("left", viscous_load)
    bench.supervisor.enable(80)  # 0.4 A, about 34 rad/s
    bench.kernel.run_for(0.3)
    rig, config = bench.rig, bench.config
    assert rig.motor.state.speed_rad_s > 25.0
    rig.max_abs_current_a = 0.0
    injected_s = bench.kernel.now_s
    rig.encoder.inject_fault("missing-edges", fraction=0.5)
    assert bench.kernel.run_until(lambda: bench.app.faults, 0.2)
    detecting_peak_a = rig.max_abs_current_a  # after the report the zero-volt bridge brakes
    assert bench.kernel.run_until(lambda: bench.app.state is State.FAULT, 0.01)
    # the window under way, then `encoder_shortfall_windows` whole windows short, one 1 ms tick
    window_s = config.encoder_check_window_s
    bound_s = (config.encoder_shortfall_windows + 1) * window_s + 0.002
    assert bench.kernel.now_s - injected_s <= bound_s
    bench.kernel.run_for(0.002)  # the EMCY on the wire
    (_, (code, _, source, _, _)), *_ = bench.supervisor.emcys(injected_s)
    assert (code, source) == (0x7305, 2)
    # meanwhile the Kalman saw half the speed and the back-EMF feedforward fell short; the
    # current stayed within 1.5 x its demand (1.3 x measured)
    assert detecting_peak_a < 1.5 * 0.08 * config.rated_current_a
    assert [fault.name for _, fault in bench.app.fault_log] == ["ENCODER"]


def test_a_roller_reversing_at_high_torque_is_no_encoder_fault(make_bench):
    """Normal motion at its hardest: +-60 % torque reversed every 50 ms, the roller swinging
    through the floor of the check both ways. The edges keep up with the back-EMF in every
    window: not one window falls short."""
    bench = make_bench("right", viscous_load)
    bench.supervisor.enable(0)
    check, motor = bench.app.encoder_check, bench.rig.motor.state
    short, speeds = [], []

    def probe() -> None:
        short.append(check._short_windows)
        speeds.append(abs(motor.speed_rad_s))

    task = bench.kernel.every(1e-3, probe, name="probe")
    for k in range(20):
        torque = 600 if k % 2 else -600
        bench.supervisor.bus.send(
            can.Message(
                arbitration_id=0x203, data=struct.pack("<Hh", 0x0F, torque), is_extended_id=False
            )
        )
        bench.kernel.run_for(0.05)
    task.stop()
    assert max(speeds) > 50.0  # well above the 5 rad/s floor
    assert max(short) == 0
    assert bench.app.faults == 0
    assert bench.app.state is State.OPERATION_ENABLED


def test_a_held_rotor_with_high_current_is_not_an_encoder_fault(make_bench):
    bench = make_bench("right", held_rotor)
    bench.supervisor.enable(900)  # 4.5 A, rotor still: no edges, but no back-EMF either
    bench.kernel.run_for(0.5)
    assert bench.app.faults == 0
    assert bench.app.state is State.OPERATION_ENABLED


@pytest.mark.parametrize(
    ("fault", "kwargs", "source"),
    [
        ("stuck", {}, 3),
        ("saturated", {"rail": "high"}, 4),
        ("saturated", {"rail": "low"}, 4),
    ],
)
def test_current_sensor_faults_cut_the_bridge(make_bench, fault, kwargs, source):
    bench = make_bench("left", held_rotor)
    bench.supervisor.enable(400)
    rig = bench.rig
    rig.max_abs_current_a = 0.0
    injected_s = bench.kernel.now_s
    rig.current_sensor.inject_fault(fault, **kwargs)
    assert bench.kernel.run_until(lambda: bench.app.state is State.FAULT, 0.05)
    detect_s = bench.kernel.now_s - injected_s
    assert detect_s <= bench.config.current_stuck_samples * bench.config.fast_period_s + 0.001
    assert rig.volts == 0.0  # no ramp: the current measurement is not trusted
    bench.kernel.run_for(0.002)  # the EMCY on the wire
    (_, (code, _, emcy_source, _, _)), *_ = bench.supervisor.emcys(injected_s)
    assert (code, emcy_source) == (0x7300, source)
    assert rig.max_abs_current_a < bench.config.over_current_a  # the torque never went wild


def test_back_driven_motor_trips_over_current(make_bench):
    bench = make_bench("right", lambda angle, speed: 1.5)  # something drags the roller hard
    bench.supervisor.enable(0)
    assert bench.kernel.run_until(lambda: bench.app.state is State.FAULT, 0.2)
    (_, (code, register, source, detail_ma, _)), *_ = bench.supervisor.emcys()
    assert (code, source) == (0x2310, 5)
    assert register & 0x03 == 0x03  # generic + current
    assert abs(detail_ma) >= 0.8 * bench.config.over_current_a * 1000


# -- the estimator ---------------------------------------------------------------------------------
def test_steady_gain_filter_matches_the_full_filterpy_filter_once_converged():
    config = load_drive_config("left")
    args = (config.estimator_period_s, config.kalman_q_rad2_s3, config.position_noise_rad)
    steady = ConstantVelocityKalman(*args, full=False)
    full = ConstantVelocityKalman(*args, full=True)
    # a shaft at 12 rad/s seen through the x4 encoder (quantised to one count)
    counts_per_rad = config.encoder_counts_per_rad
    for k in range(2000):
        angle = 12.0 * k * config.estimator_period_s
        z = int(angle * counts_per_rad) / counts_per_rad
        steady.step(z)
        full.step(z if k % 50 else None)  # the full filter also survives missing samples
    assert full.speed_rad_s == pytest.approx(12.0, rel=0.02)
    assert steady.speed_rad_s == pytest.approx(full.speed_rad_s, rel=0.02)
    assert steady.position_rad == pytest.approx(full.position_rad, abs=2.0 / counts_per_rad)


@pytest.mark.parametrize("state", list(State))
@pytest.mark.parametrize("extra_bits", [0, 0x1E90])  # voltage, warning, target, limit, cst
def test_the_supervisor_reads_each_statusword_the_drive_reports(state, extra_bits):
    machine = Cia402(on_state=lambda previous, new: None, fault_resettable=lambda: True)
    machine.state = state
    decoded = cia402_state(machine.statusword_base | extra_bits)
    assert decoded is not None and decoded.value == state.name.replace("_", " ").lower()


# -- safe stops at top speed -----------------------------------------------------------------------
# Each test spins a free motor (roller or squeeze, no load) to the speed its full torque command
# reaches against its own back-EMF, then takes one transition by controlword, by option code or
# by a lost master heartbeat. With the bridge off the motor's terminals float (plant/motors,
# freewheeling diodes): no current flows while the back-EMF stays under the supply, so a stop
# must never trip over-current, and the current must never exceed the drive's limit.
SPIN_S = 0.04  # to top speed: a few mechanical time constants (J R / Kt Ke, 4-6 ms)
AFTER_S = 0.08
#: the squeeze motor's stroke is 16 rad, its pot leaves the valid band beyond: ramps steeper
#: than the default torque slope keep the test inside it
FAST_SLOPE_PERMILLE_S = 50_000


def spun(instance: str, options: dict[int, int], heartbeat_loss: bool) -> Bench:
    """A drive whose free motor runs at top speed; with `heartbeat_loss` the master's
    heartbeat stopped first, so that the loss is detected while the motor runs flat out."""
    bench = Bench(instance)
    for index, code in options.items():
        bench.supervisor.sdo_write(index, 0, "h", code)
    if instance == "squeeze":
        bench.supervisor.sdo_write(0x6087, 0, "I", FAST_SLOPE_PERMILLE_S)
    bench.supervisor.enable(0)
    if heartbeat_loss:
        bench.supervisor.heartbeat.stop()  # lost 100-150 ms from now (three 50 ms periods)
        bench.kernel.run_for(0.06)
    bench.supervisor.command(0x0F, 1000)
    bench.kernel.run_for(SPIN_S)
    return bench


def top_speed_rad_s(bench: Bench) -> float:
    c = bench.config
    return c.supply_v / c.back_emf_v_s_rad


# (name, option writes, action, expected state, bridge on after)
TRANSITIONS = [
    ("disable voltage (9)", {}, ("cw", 0x00), State.SWITCH_ON_DISABLED, False),
    ("shutdown (8), 605B=0", {}, ("cw", 0x06), State.READY_TO_SWITCH_ON, False),
    ("shutdown (8), 605B=1 ramp", {0x605B: 1}, ("cw", 0x06), State.READY_TO_SWITCH_ON, False),
    ("disable operation (5), 605C=1 ramp", {}, ("cw", 0x07), State.SWITCHED_ON, False),
    ("disable operation (5), 605C=0", {0x605C: 0}, ("cw", 0x07), State.SWITCHED_ON, False),
    ("quick stop (11), 605A=2", {}, ("cw", 0x02), State.SWITCH_ON_DISABLED, False),
    ("quick stop (11), 605A=0", {0x605A: 0}, ("cw", 0x02), State.SWITCH_ON_DISABLED, False),
    ("quick stop (11), 605A=1", {0x605A: 1}, ("cw", 0x02), State.SWITCH_ON_DISABLED, False),
    ("quick stop (11), 605A=6 stays", {0x605A: 6}, ("cw", 0x02), State.QUICK_STOP_ACTIVE, True),
    ("heartbeat lost, 6007=1 fault, 605E=2", {}, ("heartbeat",), State.FAULT, False),
    ("heartbeat lost, 605E=0", {0x605E: 0}, ("heartbeat",), State.FAULT, False),
    ("heartbeat lost, 605E=1", {0x605E: 1}, ("heartbeat",), State.FAULT, False),
    ("heartbeat lost, 6007=2", {0x6007: 2}, ("heartbeat",), State.SWITCH_ON_DISABLED, False),
    ("heartbeat lost, 6007=3", {0x6007: 3}, ("heartbeat",), State.SWITCH_ON_DISABLED, False),
]


@pytest.mark.parametrize("instance", ["left", "squeeze"])
@pytest.mark.parametrize(
    ("name", "options", "action", "expected", "bridge_after"),
    TRANSITIONS,
    ids=[t[0] for t in TRANSITIONS],
)
def test_a_stop_at_top_speed_never_trips_and_never_brakes(
    instance, name, options, action, expected, bridge_after
):
    heartbeat = action[0] == "heartbeat"
    bench = spun(instance, options, heartbeat)
    try:
        rig, app = bench.rig, bench.app
        rig.max_abs_current_a = 0.0
        since_s = bench.kernel.now_s
        if heartbeat:
            assert bench.kernel.run_until(lambda: app.state is not State.OPERATION_ENABLED, 0.15)
        else:
            bench.supervisor.command(action[1])
        speed = rig.motor.state.speed_rad_s
        assert speed > 0.85 * top_speed_rad_s(bench)  # the stop began flat out
        # within the heartbeat timeout, or the slow-down ramp (0x6087: 0.1 s from full torque)
        assert bench.kernel.run_until(lambda: app.state is expected, 0.25), app.state
        bench.kernel.run_for(AFTER_S)
        assert app.state is expected
        assert rig.bridge_on is bridge_after
        assert not app.faults & Fault.OVER_CURRENT.value.flag
        emcys = [code for _, (code, *_) in bench.supervisor.emcys(since_s)]
        assert EMCY_OVER_CURRENT not in emcys
        assert rig.max_abs_current_a <= bench.config.rated_current_a  # the 0x6072 limit
        # no current the drive did not intend: zero with the bridge off, or held at zero
        assert abs(rig.motor.state.current_a) < 0.05
        # and no braking: the motor coasts down on its own friction, it is not stopped
        assert rig.motor.state.speed_rad_s > 0.3 * speed
    finally:
        bench.close()


def test_an_unsupported_option_code_is_refused_by_the_sdo_server():
    bench = Bench("left")
    try:
        node = NODES["left"]
        bench.supervisor.sdo_write(0x605A, 0, "h", 3)  # "current limit": not supported
        answers = [
            bytes(m.data)
            for _, m in bench.supervisor.frames
            if m.arbitration_id == 0x580 + node and m.data[0] == 0x80
        ]
        assert answers and struct.unpack("<I", answers[-1][4:8])[0] == 0x06090030
        o = bench.app.cia402.options  # the EDS defaults, the quick stop one unchanged
        defaults = (o.quick_stop, o.shutdown, o.disable_operation, o.fault_reaction)
        assert defaults + (o.abort_connection,) == (2, 0, 1, 2, 1)
    finally:
        bench.close()


def test_back_emf_above_the_supply_brakes_through_the_diodes_only():
    # a roller driven by the object faster than its own top speed: with the bridge off the
    # diodes conduct once Ke w exceeds the supply; below it nothing flows
    bench = Bench("left", lambda angle, speed: 0.25 if speed < 260.0 else 0.0)
    try:
        rig = bench.rig
        bench.kernel.run_for(0.5)
        c = bench.config
        w = rig.motor.state.speed_rad_s
        assert c.back_emf_v_s_rad * w > rig.clamp_v  # driven past the clamp
        expected_a = (rig.clamp_v - c.back_emf_v_s_rad * w) / c.resistance_ohm
        assert rig.motor.state.current_a == pytest.approx(expected_a, rel=0.05)
        assert not rig.bridge_on
    finally:
        bench.close()

"""The fault API: the `--fault` grammar, and each fault acting where hardware would fail."""

import can
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
from canbench.firmware.runtime.mcu import Mcu
from canbench.plant.can.babbler import BabblingNode
from canbench.plant.can.fault_confinement import RECOVERY_SEQUENCE_BITS, RECOVERY_SEQUENCES
from canbench.plant.can.faults import FaultKind
from canbench.plant.can.stats import BusStatistics
from canbench.plant.can.wire import WireEventKind
from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params
from canbench.plant.gripper.config import load_gripper_config
from canbench.plant.sensors.current_sensor import CurrentSensor
from canbench.plant.sensors.encoder import QuadratureEncoder
from canbench.plant.sensors.potentiometer import Potentiometer
from canbench.plant.world import World
from canbench.tools.faults import (
    FAULT_SPEC_HELP,
    AdcLead,
    DecoderLead,
    FaultInjector,
    FaultSpecError,
    apply_faults,
    parse_fault,
)
from canbench.tools.runner import RunOptions, run_scenario
from canbench.tools.scenarios.demo import ECHO_ID, SENSOR_ID, DemoScenario

HEARTBEAT_ID = 0x71  # the test node's "I am alive" frame
BOOT_ID = 0x70  # the test node's boot announcement, data = boot number


# -- the grammar ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "kind", "target", "mode", "options"),
    [
        ("corrupt:can0:p=0.01", "corrupt", "can0", None, {"p": 0.01}),
        (
            "drop:can0:id=0x181:from=1.0:to=2.0",
            "drop",
            "can0",
            None,
            {"id": frozenset({0x181}), "from": 1.0, "to": 2.0},
        ),
        ("delay:can0:id=0x080:by=0.002", "delay", "can0", None, {"id": {0x80}, "by": 0.002}),
        ("delay:can0:by=2ms", "delay", "can0", None, {"by": 0.002}),
        ("babble:can0:id=0x000:from=2", "babble", "can0", None, {"id": {0}, "from": 2.0}),
        ("bus-off:drive_left@1.5", "bus-off", "drive_left", None, {"at": 1.5}),
        (
            "disconnect:supervisor@2.0:for=0.5",
            "disconnect",
            "supervisor",
            None,
            {"at": 2.0, "for": 0.5},
        ),
        ("reset:drive_squeeze@3.0", "reset", "drive_squeeze", None, {"at": 3.0}),
        (
            "brown-out:drive_right@1.0:for=0.2",
            "brown-out",
            "drive_right",
            None,
            {"at": 1.0, "for": 0.2},
        ),
        ("hold-reset:drive_left", "hold-reset", "drive_left", None, {}),
        (
            "overrun:supervisor:by=0.002@1.0",
            "overrun",
            "supervisor",
            None,
            {"by": 0.002, "at": 1.0},
        ),
        ("drift:drive_left:ppm=200", "drift", "drive_left", None, {"ppm": 200.0}),
        ("drift:drive_left:ppm=-35.5", "drift", "drive_left", None, {"ppm": -35.5}),
        ("sensor:pot_squeeze:open@2.0", "sensor", "pot_squeeze", "open", {"at": 2.0}),
        ("sensor:encoder_left:disconnect@1.0", "sensor", "encoder_left", "disconnect", {"at": 1.0}),
        (
            "sensor:i_left:saturated:rail=low@500ms",
            "sensor",
            "i_left",
            "saturated",
            {"rail": "low", "at": 0.5},
        ),
        (
            "drop:can0:id=0x700-0x703,0x80:p=0.5",
            "drop",
            "can0",
            None,
            {"id": {0x80, 0x700, 0x701, 0x702, 0x703}, "p": 0.5},
        ),
    ],
)
def test_the_documented_specs_parse_to_their_kind_target_and_options(
    text, kind, target, mode, options
):
    spec = parse_fault(text)
    assert (spec.kind, spec.target, spec.mode) == (kind, target, mode)
    assert dict(spec.options) == options


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("", "empty fault spec"),
        ("explode:can0", "unknown fault kind 'explode'"),
        ("drop", "needs a target"),
        ("drop:can0:p=1.5", "p=1.5: must be in [0, 1]"),
        ("drop:can0:p=often", "not a valid value"),
        ("delay:can0:id=0x80", "delay needs by="),
        ("delay:can0:by=0", "by=0: must be positive"),
        ("babble:can0", "babble needs id="),
        ("babble:can0:id=0x10,0x20", "babble takes one id in id="),
        ("drop:can0:colour=red", "drop has no option 'colour'"),
        ("drop:can0:from=2:to=1", "ends before it starts"),
        ("drop:can0:to=2:for=1", "to= or for=, not both"),
        ("drop:can0:id=0x20000000", "identifiers are 0..0x1FFFFFFF"),
        ("drop:can0:id=0x7FF-0x700", "runs upward"),
        ("drop:can0::p=0.1", "empty field"),
        ("reset:node@-1", "must not be negative"),
        ("reset:node@soon", "not a valid value"),
        ("reset:node@1@2", "at given twice"),
        ("brown-out:node@1", "brown-out needs for="),
        ("drift:node:ppm=20@1", "no @T"),
        ("sensor:pot", "need one mode"),
        ("sensor:pot:melted", "unknown sensor mode 'melted'"),
        ("sensor:pot:open:noisy", "two modes"),
        ("sensor:pot:open:sigma=0.1", "sigma= goes with mode noisy"),
        ("bus-off:node:often", "takes key=value options"),
    ],
)
def test_a_bad_spec_is_one_clear_line(text, reason):
    with pytest.raises(FaultSpecError) as caught:
        parse_fault(text)
    message = str(caught.value)
    assert reason in message
    assert "\n" not in message


def test_the_help_text_names_every_kind_and_sensor_mode():
    for word in ("drop", "corrupt", "delay", "babble", "bus-off", "disconnect", "reset"):
        assert word in FAULT_SPEC_HELP
    for word in ("brown-out", "hold-reset", "overrun", "drift", "missing-edges", "saturated"):
        assert word in FAULT_SPEC_HELP
    assert max(len(line) for line in FAULT_SPEC_HELP.splitlines()) <= 100


# -- aiming -----------------------------------------------------------------------------------
CLOSERS = []  # what a test opened: shut down after it, so no bus leaks into the next test


@pytest.fixture(autouse=True)
def _close_what_was_opened():
    yield
    while CLOSERS:
        CLOSERS.pop()()


def demo(seed=0, **params):
    world = World(seed=seed)
    scenario = DemoScenario(world, params)
    CLOSERS.append(scenario.close)
    return world, scenario


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("corrupt:can7:p=0.1", "no wire named 'can7' (wires: can0)"),
        ("bus-off:nobody@1", "no node named 'nobody' (nodes: responder, sensor)"),
        ("reset:sensor@1", "node 'sensor' takes faults bus-off, disconnect, not reset"),
        ("sensor:pot:open", "no sensor named 'pot'"),
        ("drop:can0:sender=ghost", "no node named 'ghost' on can0"),
    ],
)
def test_a_spec_aimed_at_nothing_fails_before_the_run(text, reason):
    _, scenario = demo()
    with pytest.raises(FaultSpecError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        apply_faults(scenario, [text])


def test_a_fault_in_the_past_is_refused():
    world, scenario = demo()
    world.kernel.run_for(1.0)
    with pytest.raises(FaultSpecError, match="already passed"):
        apply_faults(scenario, ["bus-off:sensor@0.5"])


def test_the_runner_refuses_a_bad_spec_with_a_scenario_error():
    with pytest.raises(FaultSpecError, match="unknown fault kind"):
        run_scenario(RunOptions("demo", 0.1, faults=("melt:can0",)))


# -- wire faults ------------------------------------------------------------------------------
def test_one_percent_corruption_costs_retransmissions_not_frames():
    summary = run_scenario(RunOptions("demo", 5.0, faults=("corrupt:can0:p=0.01",)))
    result, bus = summary["result"], summary["bus"]
    assert 4 <= bus["error_frames"] <= 40  # ~1 % of ~1000 attempts
    assert result["echoes"] == result["sensor_frames"]  # every frame retransmitted and answered
    assert summary["faults"][0]["spec"] == "corrupt:can0:p=0.01"


def test_a_drop_window_loses_exactly_the_frames_it_struck():
    world, scenario = demo()
    injector = apply_faults(scenario, ["drop:can0:id=0x020:from=0.5:to=1.0"])
    world.kernel.run_for(2.0)
    fault = injector.frame_faults[0]
    dropped = scenario.primary_wire.faults.applied[fault]
    assert 49 <= dropped <= 51  # 100 Hz for 0.5 s
    assert scenario.echoes == scenario.counter - dropped


def test_a_delay_holds_the_chosen_frames_in_their_sender():
    world, scenario = demo()
    stats = BusStatistics.attach(scenario.primary_wire)
    apply_faults(scenario, ["delay:can0:id=0x021:by=2ms"])
    world.kernel.run_for(1.0)
    latency = stats.as_dict(world.kernel.now_ns)["latency_us"]
    assert latency[f"{ECHO_ID:#05x}"]["min"] >= 2000.0
    assert latency[f"{SENSOR_ID:#05x}"]["max"] < 2000.0


def frames_by_id(wire):
    seen = []
    wire.add_tap(
        lambda e: (
            seen.append((e.end_ns / 1e9, e.msg.arbitration_id))
            if e.kind is WireEventKind.FRAME
            else None
        )
    )
    return seen


def test_a_babbler_on_id_zero_starves_the_bus_until_it_stops():
    world, scenario = demo()
    seen = frames_by_id(scenario.primary_wire)
    stats = BusStatistics.attach(scenario.primary_wire)
    injector = apply_faults(scenario, ["babble:can0:id=0x000:from=0.5:for=0.2"])
    world.kernel.run_for(1.0)
    inside = [i for t, i in seen if 0.501 < t < 0.7]
    assert inside and set(inside) == {0}  # nothing else wins an arbitration
    after = [i for t, i in seen if t > 0.71]
    assert SENSOR_ID in after and 0 not in after  # the bus is back once it stops
    assert stats.peak_load > 0.99
    assert injector.babblers[0].frames_sent == len([i for _, i in seen if i == 0])


def test_a_babbler_on_a_high_id_fills_the_idle_time_but_loses_every_arbitration():
    world, scenario = demo()
    seen = frames_by_id(scenario.primary_wire)
    apply_faults(scenario, ["babble:can0:id=0x7FF:from=0.2"])
    world.kernel.run_for(1.0)
    assert scenario.echoes >= 99  # sensor and echo still get through
    assert len([i for _, i in seen if i == 0x7FF]) > 2500  # ~4000 frames/s of idle time


def test_a_periodic_babbler_sends_one_frame_per_period():
    world = World()
    wire = world.wire("can0", 500_000)
    listener = CanbenchBus("can0", world=world)
    CLOSERS.append(listener.shutdown)
    babbler = BabblingNode(wire, 0x123, start_s=0.1, end_s=0.2, period_s=0.001, dlc=2)
    world.kernel.run_for(0.5)
    assert babbler.frames_sent == pytest.approx(100, abs=1)
    frame = listener.recv(0)
    assert frame.arbitration_id == 0x123 and frame.dlc == 2 and frame.timestamp >= 0.1


def test_bus_off_silences_a_node_until_128_times_11_recessive_bits():
    world, scenario = demo()
    apply_faults(scenario, ["bus-off:sensor@0.305"])
    controller = scenario.sensor.controller
    world.kernel.run_until_ns(305_000_000)
    assert controller.counters.bus_off
    recovery_s = RECOVERY_SEQUENCES * RECOVERY_SEQUENCE_BITS / scenario.primary_wire.bitrate_bps
    world.kernel.run_for(recovery_s * 0.9)
    assert controller.counters.bus_off
    world.kernel.run_for(recovery_s * 0.2)
    assert not controller.counters.bus_off and controller.tec == 0
    world.kernel.run_for(0.5)
    assert scenario.echoes >= 79  # it sends again


def test_a_cut_cable_is_silent_both_ways_and_a_reconnected_node_carries_on():
    world, scenario = demo()
    apply_faults(scenario, ["disconnect:responder@0.2:for=0.3"])
    seen = frames_by_id(scenario.primary_wire)
    world.kernel.run_for(1.0)
    echoes_inside = [t for t, i in seen if i == ECHO_ID and 0.201 < t < 0.5]
    assert echoes_inside == []
    assert [t for t, i in seen if i == ECHO_ID and t > 0.51]
    # the sensor, alone, resends its frame without an acknowledgement (error-passive at the
    # 16th attempt); queued, its frames of the cut reach the responder once it is back
    sensor = scenario.sensor.controller.counters
    assert sensor.peak_tec == 128
    assert 99 <= scenario.echoes <= 100


# -- node (MCU) faults ------------------------------------------------------------------------
class Heartbeat:
    """A tiny node: announces each boot, then a heartbeat every 10 ms from a 1 ms task."""

    def __init__(self, mcu):
        self.mcu = mcu
        self.ticks = 0
        mcu.can.send(can.Message(arbitration_id=BOOT_ID, data=[mcu.boots], is_extended_id=False))
        mcu.every(0.001, self.step, name="main", budget_s=0.0005, cost_s=0.0001)

    def step(self):
        self.ticks += 1
        if self.ticks % 10 == 0:
            self.mcu.can.send(
                can.Message(arbitration_id=HEARTBEAT_ID, data=[0x05], is_extended_id=False)
            )

    def shutdown(self):
        pass


def bench_with_node(specs, **mcu_kwargs):
    world = World()
    listener = CanbenchBus("can0", world=world, node_name="listener")
    CLOSERS.append(listener.shutdown)
    mcu = Mcu(world, "node", Heartbeat, **mcu_kwargs)
    CLOSERS.append(mcu.hold_in_reset)
    targets = {"wires": {"can0": world.wire("can0")}, "nodes": {"node": mcu}}
    injector = FaultInjector(world.kernel, targets)
    injector.inject_all(specs)
    return world, listener, mcu, injector


def frames(listener):
    return [
        (m.timestamp, m.arbitration_id, bytes(m.data)) for m in iter(lambda: listener.recv(0), None)
    ]


def test_a_reset_mid_run_reboots_the_node_fresh():
    world, listener, mcu, injector = bench_with_node(["reset:node@0.5"])
    world.kernel.run_for(1.0)
    boots = [(t, d) for t, i, d in frames(listener) if i == BOOT_ID]
    assert [d for _, d in boots] == [b"\x01", b"\x02"]
    assert boots[1][0] == pytest.approx(0.501, abs=3e-4)  # 1 ms boot time, then the frame
    assert mcu.resets[0].reason == "fault injection" and mcu.app.ticks <= 500  # RAM lost
    assert injector.summary()[0]["action"] == "reset"


def test_a_brown_out_silences_the_node_for_its_length():
    world, listener, mcu, _ = bench_with_node(["brown-out:node@0.3:for=0.2"])
    world.kernel.run_for(1.0)
    beats = [t for t, i, _ in frames(listener) if i == HEARTBEAT_ID]
    assert not [t for t in beats if 0.301 < t < 0.5]
    assert [t for t in beats if t > 0.5] and mcu.boots == 2


def test_a_node_held_in_reset_never_starts_until_released():
    world, listener, mcu, _ = bench_with_node(["hold-reset:node"])
    world.kernel.run_for(1.0)
    assert frames(listener) == [] and mcu.boots == 0
    world, listener, mcu, _ = bench_with_node(["hold-reset:node:for=0.5"])
    world.kernel.run_for(1.0)
    first = frames(listener)[0]
    assert first[1] == BOOT_ID and first[0] == pytest.approx(0.501, abs=3e-4)


def test_an_overrun_costs_budget_and_then_activations():
    world, listener, mcu, _ = bench_with_node(["overrun:node:by=0.0015@0.2:task=main:for=0.3"])
    world.kernel.run_for(0.199)
    assert mcu.budget_overruns == 0
    world.kernel.run_for(0.3)
    assert mcu.budget_overruns > 0 and mcu.missed_activations > 100  # 1.6 ms cost, 1 ms period
    missed = mcu.missed_activations
    world.kernel.run_for(0.3)
    assert mcu.missed_activations == missed  # the extra cost is gone after for=


def test_drift_makes_the_node_tick_fast_from_power_on():
    world, listener, mcu, _ = bench_with_node(["drift:node:ppm=500"])
    world.kernel.run_for(10.0)
    assert mcu.app.ticks == pytest.approx(10_005, abs=1)
    with pytest.raises(FaultSpecError, match="from power-on"):
        FaultInjector(world.kernel, {"nodes": {"node": mcu}}).inject("drift:node:ppm=5")


def test_bus_off_and_disconnect_reach_an_mcu_through_its_can_controller():
    world, listener, mcu, _ = bench_with_node(["disconnect:node@0.2:for=0.2", "bus-off:node@0.6"])
    world.kernel.run_for(1.0)
    beats = [t for t, i, _ in frames(listener) if i == HEARTBEAT_ID]
    assert not [t for t in beats if 0.201 < t < 0.4]
    assert [t for t in beats if 0.41 < t < 0.6]
    assert [t for t in beats if t > 0.61]  # recovered from bus-off by itself


# -- sensor faults ----------------------------------------------------------------------------
def gripper_sensors(world):
    config = load_gripper_config()
    rng = world.kernel.rng
    return {
        "pot": Potentiometer(config.potentiometer, rng("pot")),
        "encoder": QuadratureEncoder(config.encoder, rng("enc")),
        "current": CurrentSensor(config.squeeze_current_sensor, rng("cur")),
    }


def test_plant_sensor_faults_switch_on_at_their_time_and_clear_after_for():
    world = World()
    sensors = gripper_sensors(world)
    sensors["pot"].set_shaft_angle(3.14)
    sensors["current"].set_current(0.5)
    adc = AdcChannel(sensors["pot"].wiper_voltage_v)
    injector = FaultInjector(world.kernel, {"sensors": sensors})
    injector.inject_all(
        [
            "sensor:pot:open@0.1:for=0.1",
            "sensor:encoder:disconnect@0.1",
            "sensor:current:saturated:rail=high@0.1",
        ]
    )
    healthy_v = adc.read_volts()
    assert 1.0 < healthy_v < 2.3
    world.kernel.run_for(0.15)
    assert adc.read_volts() < 0.05  # floating wiper, pulled down
    sensors["encoder"].set_shaft_angle(10.0)
    assert sensors["encoder"].edge_index() == 0  # frozen: the turn is not seen
    assert sensors["current"].output_voltage_v() == pytest.approx(3.3)
    world.kernel.run_for(0.1)
    assert abs(adc.read_volts() - healthy_v) < 0.05  # pot cleared after for=0.1


def test_a_current_sensor_stuck_holds_its_value_and_a_noisy_pot_spreads():
    world = World()
    sensors = gripper_sensors(world)
    sensors["current"].set_current(0.2)
    injector = FaultInjector(world.kernel, {"sensors": sensors})
    injector.inject_all(["sensor:current:stuck", "sensor:pot:noisy:sigma=0.2"])
    world.kernel.run_for(0.01)
    stuck_v = sensors["current"].output_voltage_v()
    sensors["current"].set_current(-0.4)
    assert sensors["current"].output_voltage_v() == stuck_v
    sensors["pot"].set_shaft_angle(3.14)
    samples = [sensors["pot"].wiper_voltage_v() for _ in range(200)]
    assert max(samples) - min(samples) > 0.5


def test_the_ckbot_pot_takes_open_and_noisy_through_its_own_hook():
    world = World()
    module = ServoModule(load_servo_params(), world.kernel.rng("servo"))
    pot = module.potentiometer
    injector = FaultInjector(world.kernel, {"sensors": {"pot": pot}})
    injector.inject("sensor:pot:open@0.1:for=0.1")
    assert module.pot_voltage_v() == pytest.approx(2.0, abs=0.05)
    world.kernel.run_for(0.15)
    assert module.pot_voltage_v() == pot.params.open_circuit_v
    world.kernel.run_for(0.1)
    assert module.pot_voltage_v() == pytest.approx(2.0, abs=0.05)
    with pytest.raises(FaultSpecError, match="takes modes open, noisy, not stuck"):
        injector.inject("sensor:pot:stuck")


def test_lead_faults_reach_sensors_without_hooks_through_their_adc_and_decoder_pins():
    world = World()
    volts = {"v": 1.2}
    edges = {"n": 0}
    adc = AdcChannel(lambda: volts["v"])
    qdec = QuadratureDecoder(lambda: edges["n"], lambda: world.kernel.now_s)
    leads = {
        "i_sense": AdcLead(adc, world.kernel.rng("fault-pin:i_sense")),
        "enc": DecoderLead(qdec, world.kernel.rng("fault-pin:enc")),
    }
    injector = FaultInjector(world.kernel, {"sensors": leads})
    injector.inject_all(
        [
            "sensor:i_sense:stuck@0.1:for=0.1",
            "sensor:i_sense:saturated@0.3",
            "sensor:enc:disconnect@0.1:for=0.1",
        ]
    )
    world.kernel.run_for(0.15)
    volts["v"] = 0.4
    assert adc.read_volts() == pytest.approx(1.2, abs=1e-3)
    edges["n"] = 400
    assert qdec.read() == 0  # no edges reach the decoder
    world.kernel.run_for(0.1)
    assert adc.read_volts() == pytest.approx(0.4, abs=1e-3)
    edges["n"] = 500
    assert qdec.read() == 100  # the 400 edges lost while cut stay lost
    world.kernel.run_for(0.1)
    assert adc.read_volts() == pytest.approx(adc.vref_v)
    with pytest.raises(FaultSpecError, match="takes modes disconnect, missing-edges"):
        injector.inject("sensor:enc:open")


def test_missing_edges_lose_the_given_share_for_good():
    world = World()
    edges = {"n": 0}
    qdec = QuadratureDecoder(lambda: edges["n"], lambda: world.kernel.now_s)
    lead = DecoderLead(qdec, world.kernel.rng("fault-pin:enc"))
    FaultInjector(world.kernel, {"sensors": {"enc": lead}}).inject(
        "sensor:enc:missing-edges:fraction=0.25"
    )
    world.kernel.run_for(0.001)
    for step in range(1, 101):
        edges["n"] = 100 * step
        world.kernel.run_for(0.001)
        qdec.read()
    assert qdec.read() == pytest.approx(7500, rel=0.03)


def test_wire_fault_kinds_map_onto_the_wire_fault_rules():
    world, scenario = demo()
    injector = apply_faults(
        scenario, ["drop:can0:id=0x020:count=3", "corrupt:can0:sender=sensor:count=2"]
    )
    world.kernel.run_for(1.0)
    kinds = [f.kind for f in injector.frame_faults]
    assert kinds == [FaultKind.DROP, FaultKind.CORRUPT]
    assert scenario.primary_wire.faults.count(FaultKind.DROP) == 3
    assert scenario.primary_wire.faults.count(FaultKind.CORRUPT) == 2
    assert scenario.primary_wire.error_frames == 2

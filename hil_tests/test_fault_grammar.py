"""The one fault grammar and the one fault interface: the table drives the parser, the help and
the docs; every part that fails takes faults through the same `Faultable` methods."""

from pathlib import Path

import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
from canbench.firmware.runtime.mcu import Mcu
from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params
from canbench.plant.faultable import Faultable
from canbench.plant.gripper.config import load_gripper_config
from canbench.plant.sensors.current_sensor import CurrentSensor
from canbench.plant.sensors.encoder import QuadratureEncoder
from canbench.plant.sensors.potentiometer import Potentiometer
from canbench.plant.world import World
from canbench.pytest_plugin import Bench, FaultKit
from canbench.tools.faults import (
    FAULT_SPEC_HELP,
    AdcLead,
    DecoderLead,
    FaultInjector,
    FaultSpecError,
    parse_fault,
)
from canbench.tools.faults.grammar import KINDS, NODE, SENSOR, SENSOR_MODES, keys_of
from canbench.tools.faults.reference import BEGIN, END, markdown, with_section

FAULTS_MD = Path(__file__).resolve().parents[1] / "docs" / "FAULTS.md"


# -- one grammar ------------------------------------------------------------------------------
def test_the_docs_fault_kinds_section_is_the_generated_one():
    document = FAULTS_MD.read_text(encoding="utf-8")
    assert markdown() in document, "run: python -m canbench.tools.faults docs/FAULTS.md"
    assert with_section(document) == document


def test_a_changed_table_shows_in_the_docs_section():
    stale = f"intro\n{BEGIN}\n| drop | something else |\n{END}\nrest\n"
    fresh = with_section(stale)
    assert fresh != stale and fresh.startswith("intro\n") and fresh.endswith("\nrest\n")
    with pytest.raises(ValueError, match="no"):
        with_section("a document without the markers")


def test_the_help_names_every_kind_every_key_and_every_mode():
    for kind in KINDS.values():
        assert f"{kind.name}:" in FAULT_SPEC_HELP
        for key in kind.keys:
            assert ("@T" if key.name == "at" else f"{key.name}=") in FAULT_SPEC_HELP
    for mode in SENSOR_MODES:
        assert mode in FAULT_SPEC_HELP
    assert max(len(line) for line in FAULT_SPEC_HELP.splitlines()) <= 100


@pytest.mark.parametrize("name", list(KINDS))
def test_the_parser_takes_exactly_the_keys_the_table_gives(name):
    kind = KINDS[name]
    mode = ":open" if kind.target == SENSOR else ""
    with pytest.raises(FaultSpecError) as caught:
        parse_fault(f"{name}:x{mode}:colour=red")
    listed = caught.value.args[0].split("(options: ")[1].rstrip(")")
    assert listed.split(", ") == sorted(keys_of(kind))
    for key in kind.required:
        without = [k for k in kind.required if k != key]
        text = ":".join([name, "x", *(f"{k}=1" for k in without)])
        with pytest.raises(FaultSpecError, match=f"{name} needs {key}="):
            parse_fault(text + mode)


# -- one interface ----------------------------------------------------------------------------
def parts(world):
    """One of each part that takes faults, by the grammar group it is aimed at."""
    config = load_gripper_config()
    rng = world.kernel.rng
    adc = AdcChannel(lambda: 1.0)
    qdec = QuadratureDecoder(lambda: 0, lambda: world.kernel.now_s)
    bus = CanbenchBus("can0", world=world, node_name="host")
    mcu = Mcu(world, "node", lambda mcu: None, start=False)
    return bus, {
        NODE: [mcu, bus, bus.controller],
        SENSOR: [
            Potentiometer(config.potentiometer, rng("pot")),
            QuadratureEncoder(config.encoder, rng("enc")),
            CurrentSensor(config.squeeze_current_sensor, rng("cur")),
            ServoModule(load_servo_params(), rng("servo")).potentiometer,
            AdcLead(adc, rng("adc")),
            DecoderLead(qdec, rng("qdec")),
        ],
    }


def test_every_part_that_fails_is_faultable_and_takes_only_grammar_kinds():
    world = World()
    bus, groups = parts(world)
    try:
        grammar = {NODE: {k for k, kind in KINDS.items() if kind.target == NODE}}
        grammar[SENSOR] = set(SENSOR_MODES) - {"clear"}
        for group, found in groups.items():
            for part in found:
                assert isinstance(part, Faultable), type(part).__name__
                taken = {kind for kind in grammar[group] if _takes(part, kind)}
                assert taken, type(part).__name__
                with pytest.raises(ValueError, match="not melt"):
                    part.check_fault("melt")
    finally:
        bus.shutdown()


def _takes(part, kind):
    try:
        part.check_fault(kind)
    except ValueError:
        return False
    return True


def test_a_target_without_the_interface_takes_no_faults():
    class OldSensor:  # the pre-Faultable hooks: not enough
        def inject_fault(self, kind, **options):
            return kind

    world = World()
    injector = FaultInjector(world.kernel, {"sensors": {"old": OldSensor()}})
    with pytest.raises(FaultSpecError, match=r"sensor 'old' \(OldSensor\) takes no faults"):
        injector.inject("sensor:old:open@0.1")


def test_a_part_refusing_a_fault_is_one_line_before_the_run():
    world = World()
    pot = ServoModule(load_servo_params(), world.kernel.rng("servo")).potentiometer
    injector = FaultInjector(world.kernel, {"sensors": {"pot": pot}})
    with pytest.raises(FaultSpecError, match="sensor 'pot' takes no sigma="):
        injector.inject("sensor:pot:noisy:sigma=0.1")
    mcu = Mcu(world, "node", lambda mcu: None, start=False)
    injector = FaultInjector(world.kernel, {"nodes": {"node": mcu}})
    with pytest.raises(FaultSpecError, match="node 'node' has no CAN channel 'can9'"):
        injector.inject("bus-off:node@1:channel=can9")


def test_the_plugins_frame_faults_are_specs_through_the_same_injector():
    with Bench.assemble("demo", seed=0) as bench:
        kit = FaultKit(lambda: bench)
        fault = kit.drop(0x20, count=3, start_s=0.5)
        delayed = kit.delay(0.002, [0x21], probability=0.5)
        bench.kernel.run_for(1.0)
        assert kit.injector.frame_faults == [fault, delayed]
        assert [e["spec"] for e in kit.events()] == [
            "drop:can0:id=0x20:from=0.5:count=3",
            "delay:can0:by=0.002:id=0x21:p=0.5",
        ]
        assert bench.wire.faults.count(fault.kind) == 3
        with pytest.raises(FaultSpecError, match="no receiver named 'nobody'"):
            kit.drop(receivers=["nobody"])

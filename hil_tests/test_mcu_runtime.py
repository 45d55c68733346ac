"""The MCU runtime: timer tasks, overruns, watchdog, resets that rejoin the bus, the HAL."""

import can
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.pwm import DacOutput, PwmOutput
from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
from canbench.firmware.runtime.mcu import Hal, Mcu
from canbench.plant.world import World

BOOT_ID = 0x77


class Blinker:
    """A tiny application: counts ticks, announces each boot, kicks the watchdog if told."""

    def __init__(self, mcu, kick=True, period_s=0.001, cost_s=0.0):
        self.mcu = mcu
        self.ticks = 0
        self.kick = kick
        mcu.can.send(can.Message(arbitration_id=BOOT_ID, data=[mcu.boots], is_extended_id=False))
        self.watchdog = mcu.start_watchdog(0.05)
        mcu.every(period_s, self.step, name="main", cost_s=cost_s, budget_s=period_s / 2)

    def step(self):
        self.ticks += 1
        if self.kick:
            self.watchdog.kick()

    def shutdown(self):
        pass


def test_a_task_runs_at_its_declared_rate():
    world = World()
    mcu = Mcu(world, "node", Blinker)
    world.kernel.run_for(1.0)
    assert mcu.app.ticks == pytest.approx(1000, abs=1)


def test_a_drifting_oscillator_runs_its_tasks_fast():
    world = World()
    mcu = Mcu(world, "node", Blinker, clock_drift_ppm=500.0)
    world.kernel.run_for(10.0)
    assert mcu.app.ticks == pytest.approx(10_005, abs=1)


def test_an_mcu_without_a_can_controller_says_so():
    mcu = Mcu(World(), "bare", Blinker, can_channels=(), start=False)
    with pytest.raises(RuntimeError, match="bare: this MCU has no CAN controller"):
        mcu.can  # noqa: B018 - the property is what is tested


def test_budget_overruns_and_missed_activations_are_counted():
    world = World()
    mcu = Mcu(world, "node", lambda m: Blinker(m, cost_s=0.0006))  # budget is 0.5 ms
    world.kernel.run_for(0.1)
    assert mcu.budget_overruns == mcu.app.ticks > 0
    assert mcu.missed_activations == 0
    mcu.tasks[0].inject_overrun(0.0012)  # now longer than the 1 ms period
    ticks = mcu.app.ticks
    world.kernel.run_for(0.1)
    assert mcu.missed_activations > 0
    assert mcu.app.ticks - ticks < 60


def test_the_watchdog_resets_a_node_that_stops_kicking_and_it_rejoins_the_bus():
    world = World()
    with CanbenchBus("can0", world=world) as listener:
        mcu = Mcu(world, "node", lambda m: Blinker(m, kick=False))
        first = listener.recv(0.01)
        second = listener.recv(0.1)
    assert first.arbitration_id == BOOT_ID and first.data[0] == 1
    assert second.data[0] == 2  # booted again after the watchdog expired
    assert mcu.resets[0].reason == "watchdog"
    assert second.timestamp == pytest.approx(0.051, abs=0.001)


def test_brown_out_silences_the_node_then_it_boots_fresh():
    world = World()
    mcu = Mcu(world, "node", Blinker)
    world.kernel.run_for(0.1)
    mcu.brown_out(0.2)
    assert not mcu.running
    world.kernel.run_for(0.1)
    assert not mcu.running
    world.kernel.run_for(0.2)
    assert mcu.running and mcu.boots == 2
    assert mcu.app.ticks < 200  # a fresh application: RAM did not survive


def test_a_node_held_in_reset_never_starts():
    world = World()
    mcu = Mcu(world, "node", Blinker, start=False)
    world.kernel.run_for(0.5)
    assert not mcu.running and mcu.boots == 0
    mcu.release_reset()
    world.kernel.run_for(0.01)
    assert mcu.running


def test_reset_returns_outputs_to_zero_volts():
    world = World()
    volts = []
    pwm = PwmOutput(volts.append, supply_v=24.0)
    mcu = Mcu(world, "node", Blinker, hal=Hal(pwm={"motor": pwm}))
    world.kernel.run_for(0.01)
    pwm.set_duty(0.5)
    assert volts[-1] == 12.0
    mcu.reset("test")
    assert volts[-1] == 0.0


def test_adc_quantises_and_clips():
    value = [1.65]
    adc = AdcChannel(lambda: value[0], vref_v=3.3, bits=12)
    assert adc.read_counts() == 2048  # round(1.65 / 3.3 * 4095) = round(2047.5)
    value[0] = 5.0
    assert adc.read_counts() == 4095
    value[0] = -1.0
    assert adc.read_counts() == 0


def test_dac_and_pwm_quantise_their_outputs():
    out = []
    dac = DacOutput(out.append, vmin_v=-10.0, vmax_v=10.0, bits=12)
    dac.write_volts(3.0)
    assert abs(out[-1] - 3.0) <= 20.0 / 4095
    pwm = PwmOutput(out.append, supply_v=12.0, resolution=100)
    pwm.set_duty(2.0)
    assert out[-1] == 12.0


def test_quadrature_decoder_counts_and_misses_edges_above_its_rate():
    edge = [0]
    now = [0.0]
    qdec = QuadratureDecoder(lambda: edge[0], lambda: now[0], max_edge_rate_hz=10_000)
    edge[0], now[0] = 5, 0.001
    assert qdec.read() == 5
    edge[0], now[0] = 5 - 40, 0.002  # 40 edges backwards in 1 ms: 10 allowed
    assert qdec.read() == -5
    assert qdec.missed_edges == 30

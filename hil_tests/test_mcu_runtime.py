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


class Listener:
    """An application that sends nothing and reads its RX FIFO only when asked."""

    def __init__(self, mcu):
        self.mcu = mcu

    def shutdown(self):
        pass


def _frames(world, ids):
    with CanbenchBus("can0", world=world) as sender:
        for arbitration_id in ids:
            sender.send(can.Message(arbitration_id=arbitration_id, is_extended_id=False))
        world.kernel.run_for(0.01)


def test_the_can_rx_fifo_keeps_its_size_and_counts_what_it_lost():
    world = World()
    mcu = Mcu(world, "node", Listener)
    mcu.hal.can["can0"].rx_fifo_frames = 4
    world.kernel.run_for(0.001)
    _frames(world, range(0x100, 0x106))
    assert [m.arbitration_id for m in mcu.can.drain()] == [0x100, 0x101, 0x102, 0x103]
    assert mcu.can.rx_overruns == 2
    assert mcu.can.receive() is None and mcu.can.drain() == []


def test_can_acceptance_filters_hold_across_a_reset_only_if_firmware_sets_them_again():
    world = World()
    mcu = Mcu(world, "node", Listener)
    world.kernel.run_for(0.001)
    mcu.can.set_filters([{"can_id": 0x200, "can_mask": 0x7F0}])
    _frames(world, (0x100, 0x205, 0x210))
    assert [m.arbitration_id for m in mcu.can.drain()] == [0x205]
    assert mcu.can.controller.frames_filtered == 2
    mcu.reset("test")
    world.kernel.run_for(0.01)
    assert mcu.can.configured_filters() is None  # the controller's registers are reset
    _frames(world, (0x100,))
    assert [m.arbitration_id for m in mcu.can.drain()] == [0x100]


@pytest.mark.parametrize(
    "frame",
    [
        can.Message(arbitration_id=0x800, is_extended_id=False),  # 12-bit identifier
        can.Message(arbitration_id=0x10, data=bytes(9), is_extended_id=False, check=False),
        can.Message(arbitration_id="0x10", is_extended_id=False, check=False),
        can.Message(arbitration_id=0x10, is_error_frame=True, is_extended_id=False),
        can.Message(arbitration_id=0x10, is_fd=True, data=bytes(12), is_extended_id=False),
    ],
    ids=["id", "length", "id type", "error frame", "fd"],
)
def test_a_frame_the_can_controller_cannot_send_is_refused_and_counted(frame):
    world = World()
    mcu = Mcu(world, "node", Listener)
    world.kernel.run_for(0.001)
    assert mcu.can.send(frame) is False
    assert mcu.can.tx_dropped == 1 and mcu.can.controller.pending == 0


def test_a_full_can_tx_queue_refuses_frames_and_an_unpowered_controller_sends_none():
    world = World()
    mcu = Mcu(world, "node", Listener)
    world.kernel.run_for(0.001)
    frame = can.Message(arbitration_id=0x10, is_extended_id=False)
    room = 3 + mcu.can.tx_queue_len  # mailboxes, then the software queue
    assert all(mcu.can.send(frame) for _ in range(room))
    assert mcu.can.send(frame) is False and mcu.can.tx_dropped == 1
    mcu.hold_in_reset()
    assert mcu.can.controller is None and mcu.can.state is None
    assert mcu.can.send(frame) is False and mcu.can.tx_dropped == 1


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

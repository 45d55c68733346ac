"""A microcontroller: its HAL, its oscillator, its tasks, its watchdog, and what a reset does.

Firmware is an application class built by `app_factory(mcu)` at every boot: its constructor
declares its tasks with `mcu.every(...)` (the period is declared where the task is defined) and
keeps its state in its own fields. A reset throws the application away, returns every output to
its reset state, takes the node off the bus, and boots a fresh application after `boot_time_s`:
RAM does not survive a reset, and nothing in the simulation pretends it does.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Final, Protocol

from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.can import CanPeripheral
from canbench.firmware.runtime.hal.gpio import GpioPin
from canbench.firmware.runtime.hal.pwm import DacOutput, PwmOutput
from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
from canbench.firmware.runtime.task import FirmwareTask
from canbench.firmware.runtime.watchdog import Watchdog
from canbench.plant.faultable import FaultOption, refusal
from canbench.plant.kernel import NS_PER_S, EventHandle
from canbench.plant.world import World


class FirmwareApp(Protocol):
    """What a node application is to the runtime: built at boot, told when it goes away."""

    def shutdown(self) -> None: ...


AppFactory = Callable[["Mcu"], FirmwareApp]


class Hal:
    """The peripherals of one MCU, by the names the firmware uses for them."""

    def __init__(
        self,
        adc: dict[str, AdcChannel] | None = None,
        qdec: dict[str, QuadratureDecoder] | None = None,
        pwm: dict[str, PwmOutput] | None = None,
        dac: dict[str, DacOutput] | None = None,
        gpio: dict[str, GpioPin] | None = None,
        can: dict[str, CanPeripheral] | None = None,
    ) -> None:
        self.adc = adc if adc is not None else {}
        self.qdec = qdec if qdec is not None else {}
        self.pwm = pwm if pwm is not None else {}
        self.dac = dac if dac is not None else {}
        self.gpio = gpio if gpio is not None else {}
        self.can = can if can is not None else {}

    def outputs_and_state(self) -> list[Any]:
        return [
            *self.adc.values(),
            *self.qdec.values(),
            *self.pwm.values(),
            *self.dac.values(),
            *self.gpio.values(),
        ]


class ResetRecord:
    def __init__(self, time_s: float, reason: str) -> None:
        self.time_s = time_s
        self.reason = reason


#: Faults an MCU takes (`Mcu.check_fault`): the first two reach its CAN controller.
CAN_FAULTS: Final = ("bus-off", "disconnect")
MCU_FAULTS: Final = (*CAN_FAULTS, "reset", "brown-out", "hold-reset", "overrun", "drift")
#: Faults that last until `remove_fault` ends them.
LASTING_FAULTS: Final = ("disconnect", "hold-reset", "overrun")


class Mcu:
    def __init__(
        self,
        world: World,
        name: str,
        app_factory: AppFactory,
        *,
        hal: Hal | None = None,
        can_channels: tuple[str, ...] = ("can0",),
        clock_drift_ppm: float = 0.0,
        boot_time_s: float = 0.001,
        start: bool = True,
    ) -> None:
        if boot_time_s < 0:
            raise ValueError(f"{name}: boot time must not be negative")
        self.world = world
        self.kernel = world.kernel
        self.name = name
        self.app_factory = app_factory
        self.hal = hal or Hal()
        for channel in can_channels:
            self.hal.can.setdefault(channel, CanPeripheral(world, channel, name))
        self._first_can = next(iter(self.hal.can.values()), None)
        self.clock_drift_ppm = clock_drift_ppm
        self.boot_time_s = boot_time_s
        self.app: FirmwareApp | None = None
        self.tasks: list[FirmwareTask] = []
        self.watchdog: Watchdog | None = None
        self.resets: list[ResetRecord] = []
        self.boots = 0
        self._boot_ns = 0
        self._pending_boot: EventHandle | None = None
        self.stopped_tasks_overruns = 0
        self.stopped_tasks_missed = 0
        if start:
            self._schedule_boot(0.0)

    # -- the firmware's view ------------------------------------------------------------------
    @property
    def can(self) -> CanPeripheral:
        """The first (usually only) CAN controller."""
        if self._first_can is None:
            raise RuntimeError(f"{self.name}: this MCU has no CAN controller")
        return self._first_can

    @property
    def now_s(self) -> float:
        """Time since boot on this MCU's own oscillator (drifts with `clock_drift_ppm`)."""
        elapsed_ns = self.kernel.now_ns - self._boot_ns
        return elapsed_ns * (1.0 + self.clock_drift_ppm * 1e-6) / NS_PER_S

    @property
    def now_ns(self) -> int:
        """`now_s` in integer nanoseconds (what a C firmware's `cb_now_ns` reads)."""
        elapsed_ns = self.kernel.now_ns - self._boot_ns
        if self.clock_drift_ppm == 0.0:
            return elapsed_ns
        return int(elapsed_ns * (1.0 + self.clock_drift_ppm * 1e-6))

    def every(
        self,
        period_s: float,
        step: Callable[[], None],
        *,
        name: str,
        budget_s: float | None = None,
        cost_s: float = 0.0,
        offset_s: float = 0.0,
    ) -> FirmwareTask:
        """Declare a fixed-rate task on this MCU's timer (periods are in the MCU's own time)."""
        task = FirmwareTask(
            self.kernel,
            step,
            name=f"{self.name}:{name}",
            period_s=period_s,
            budget_s=budget_s,
            cost_s=cost_s,
            offset_s=offset_s,
            drift_ppm=self.clock_drift_ppm,
        )
        self.tasks.append(task)
        return task

    def start_watchdog(self, timeout_s: float) -> Watchdog:
        if self.watchdog is not None:
            self.watchdog.stop()
        self.watchdog = Watchdog(self.kernel, timeout_s, lambda: self.reset("watchdog"))
        return self.watchdog

    # -- life cycle ---------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self.app is not None

    def _schedule_boot(self, delay_s: float) -> None:
        self._pending_boot = self.kernel.call_later(delay_s, self._boot)

    def _boot(self) -> None:
        self._pending_boot = None
        self._boot_ns = self.kernel.now_ns
        for part in self.hal.outputs_and_state():
            part.reset()
        for peripheral in self.hal.can.values():
            peripheral.power_on()
        self.boots += 1
        self.app = self.app_factory(self)

    def _halt(self) -> None:
        if self.app is not None:
            self.app.shutdown()
            self.app = None
        for task in self.tasks:
            self.stopped_tasks_overruns += task.budget_overruns
            self.stopped_tasks_missed += task.missed_activations
            task.stop()
        self.tasks.clear()
        if self.watchdog is not None:
            self.watchdog.stop()
            self.watchdog = None
        for part in self.hal.outputs_and_state():
            part.reset()
        for peripheral in self.hal.can.values():
            peripheral.power_off()
        if self._pending_boot is not None:
            self._pending_boot.cancel()
            self._pending_boot = None

    def reset(self, reason: str = "reset") -> None:
        """A reset (watchdog, software, pin): halt now, boot again after the boot time."""
        self.resets.append(ResetRecord(self.kernel.now_s, reason))
        self._halt()
        self._schedule_boot(self.boot_time_s)

    def brown_out(self, off_s: float) -> None:
        """Supply dips: the MCU is dead for `off_s`, then boots as from power-on."""
        if off_s < 0:
            raise ValueError("brown-out duration must not be negative")
        self.resets.append(ResetRecord(self.kernel.now_s, "brown-out"))
        self._halt()
        self._schedule_boot(off_s + self.boot_time_s)

    def hold_in_reset(self) -> None:
        """The node never (or no longer) runs: reset held asserted until `release_reset`."""
        self.resets.append(ResetRecord(self.kernel.now_s, "held in reset"))
        self._halt()

    def release_reset(self) -> None:
        if self.app is None and self._pending_boot is None:
            self._schedule_boot(self.boot_time_s)

    # -- health -------------------------------------------------------------------------------
    @property
    def budget_overruns(self) -> int:
        return self.stopped_tasks_overruns + sum(t.budget_overruns for t in self.tasks)

    @property
    def missed_activations(self) -> int:
        return self.stopped_tasks_missed + sum(t.missed_activations for t in self.tasks)

    # -- faults: the Faultable interface (`canbench.plant.faultable`) ------------------------
    def check_fault(self, kind: str, **options: FaultOption) -> None:
        if kind not in MCU_FAULTS:
            raise ValueError(refusal(MCU_FAULTS, kind))
        if kind in CAN_FAULTS:
            self._can_peripheral(options)
        if kind == "drift" and (self.boots or self.running):
            raise ValueError("drift applies from power-on: inject it before the run")

    def inject_fault(self, kind: str, **options: FaultOption) -> str:
        """bus-off, disconnect (option `channel`); reset; brown-out (`off_s`); hold-reset;
        overrun (`by_s`, `task`); drift (`ppm`, before power-on)."""
        self.check_fault(kind, **options)
        if kind in CAN_FAULTS:
            controller = self._can_peripheral(options).controller
            return (
                "skipped: node not powered" if controller is None else controller.inject_fault(kind)
            )
        if kind == "reset":
            self.reset("fault injection")
            return "reset"
        if kind == "brown-out":
            off_s = float(options["off_s"])
            self.brown_out(off_s)
            return f"brown-out for {off_s} s"
        if kind == "hold-reset":
            self.hold_in_reset()
            return "held in reset"
        if kind == "overrun":
            return self._overrun(str(options.get("task", "")), float(options["by_s"]))
        self.clock_drift_ppm = float(options["ppm"])
        return f"oscillator {self.clock_drift_ppm:+g} ppm"

    def remove_fault(self, kind: str, **options: FaultOption) -> str:
        """Ends a disconnect (reconnected), a held reset (released) or an overrun."""
        if kind not in LASTING_FAULTS:
            raise ValueError(refusal(LASTING_FAULTS, kind, "an end to"))
        if kind == "hold-reset":
            self.release_reset()
            return "reset released"
        if kind == "overrun":
            return self._overrun(str(options.get("task", "")), 0.0)
        controller = self._can_peripheral(options).controller
        return "skipped: node not powered" if controller is None else controller.remove_fault(kind)

    def _can_peripheral(self, options: dict[str, FaultOption]) -> CanPeripheral:
        """The CAN channel a fault names (`channel`), else the first; ValueError if none."""
        if not self.hal.can:
            raise ValueError("has no CAN controller to fault")
        channel = str(options.get("channel", ""))
        if channel and channel not in self.hal.can:
            raise ValueError(f"has no CAN channel {channel!r}")
        return self.hal.can[channel] if channel else next(iter(self.hal.can.values()))

    def _overrun(self, task: str, by_s: float) -> str:
        """Every activation of the named task (all tasks if "") costs `by_s` more."""
        chosen = [
            t for t in self.tasks if not task or t.name == task or t.name.endswith(f":{task}")
        ]
        for firmware_task in chosen:
            firmware_task.inject_overrun(by_s)
        if not chosen:
            return "skipped: no such task running" if task else "skipped: no task running"
        return f"{len(chosen)} task(s) +{by_s} s per activation"

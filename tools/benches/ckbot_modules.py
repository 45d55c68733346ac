"""CKBot modules as bench nodes: a module plant's pins wired to an MCU running the module firmware.

The pins are the only connection: the PWM output and the enable line drive the plant's H-bridge
(`set_drive(duty, enabled)`), the ADCs read its pot and current-sense voltages, the quadrature
decoder counts its encoder edges. The firmware never sees the plant object.

`firmware` picks the module firmware: "python" (firmware/ckbot, the reference) or "c" (the same
module in C, firmware/ckbot_c, built on first use by `canbench firmware build`'s code).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from canbench.firmware.ckbot.config import CkbotFirmwareParams
from canbench.firmware.ckbot.module_app import CkbotModuleApp, ckbot_module
from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.gpio import GpioPin
from canbench.firmware.runtime.hal.pwm import PwmOutput
from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
from canbench.firmware.runtime.mcu import AppFactory, Hal, Mcu
from canbench.plant.ckbot.servo_module import ServoModule
from canbench.plant.ckbot.wheel_module import WheelModule
from canbench.plant.world import World
from canbench.tools.scenario import Parameter

ADC_VREF_V = 3.3  # assumed: the module MCU's ADC reference
ADC_BITS = 12  # assumed: 12-bit SAR ADC
MODULE_FIRMWARES = ("python", "c")
#: the parameter every CKBot bench declares for the firmware its modules run
MODULE_FIRMWARE_PARAMETER = Parameter(
    "module_firmware",
    "python",
    "CKBot module firmware: the Python reference or C",
    choices=MODULE_FIRMWARES,
)


class HBridgePins:
    """PWM volts and the enable line, as the plant's motor driver sees them."""

    def __init__(self, plant: ServoModule | WheelModule) -> None:
        self.plant = plant
        self.supply_v = plant.params.gearmotor.supply_voltage_v
        self.duty = 0.0
        self.enabled = False

    def on_volts(self, volts: float) -> None:
        self.duty = max(-1.0, min(1.0, volts / self.supply_v))
        self.plant.set_drive(self.duty, self.enabled)

    def on_enable(self, level: bool) -> None:
        self.enabled = bool(level)
        self.plant.set_drive(self.duty, self.enabled)


@dataclass
class ModuleNode:
    node_id: int
    mcu: Mcu
    plant: ServoModule | WheelModule
    pins: HBridgePins

    @property
    def app(self) -> CkbotModuleApp | None:
        return self.mcu.app  # type: ignore[return-value]

    @property
    def name(self) -> str:
        return self.mcu.name


def _bridge_hal(plant: ServoModule | WheelModule) -> tuple[Hal, HBridgePins]:
    pins = HBridgePins(plant)
    hal = Hal(
        adc={"current": AdcChannel(plant.current_sense_v, vref_v=ADC_VREF_V, bits=ADC_BITS)},
        pwm={"motor": PwmOutput(pins.on_volts, supply_v=pins.supply_v)},
        gpio={"enable": GpioPin(initial=False, on_change=pins.on_enable)},
    )
    return hal, pins


def module_firmware(firmware: str, node_id: int, params: CkbotFirmwareParams | None) -> AppFactory:
    """The app factory of one module: the Python reference or the C module."""
    if firmware == "python":
        return ckbot_module(node_id, params)
    if firmware == "c":
        from canbench.firmware.ckbot_c import ckbot_c_module

        return ckbot_c_module(node_id, params)
    raise ValueError(f"module firmware must be one of {', '.join(MODULE_FIRMWARES)}: {firmware!r}")


@dataclass(frozen=True)
class ModuleOptions:
    """How a module node is built, alike for servo and wheel modules."""

    params: CkbotFirmwareParams | None = None
    clock_drift_ppm: float = 0.0
    channel: str = "can0"
    firmware: str = "python"


def servo_module_node(world: World, node_id: int, plant: ServoModule, **options: Any) -> ModuleNode:
    """A servo module: its pot on the ADC. `options`: the fields of ModuleOptions."""
    hal, pins = _bridge_hal(plant)
    hal.adc["pot"] = AdcChannel(plant.pot_voltage_v, vref_v=ADC_VREF_V, bits=ADC_BITS)
    return _module_node(world, node_id, plant, hal, pins, ModuleOptions(**options))


def wheel_module_node(world: World, node_id: int, plant: WheelModule, **options: Any) -> ModuleNode:
    """A wheel module: its encoder on the quadrature decoder. `options`: as servo_module_node."""
    hal, pins = _bridge_hal(plant)
    kernel = world.kernel
    hal.qdec["encoder"] = QuadratureDecoder(plant.encoder_count, lambda: kernel.now_s)
    return _module_node(world, node_id, plant, hal, pins, ModuleOptions(**options))


def _module_node(
    world: World,
    node_id: int,
    plant: ServoModule | WheelModule,
    hal: Hal,
    pins: HBridgePins,
    options: ModuleOptions,
) -> ModuleNode:
    mcu = Mcu(
        world,
        f"module{node_id}",
        module_firmware(options.firmware, node_id, options.params),
        hal=hal,
        can_channels=(options.channel,),
        clock_drift_ppm=options.clock_drift_ppm,
    )
    return ModuleNode(node_id, mcu, plant, pins)

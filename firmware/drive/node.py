"""Assemble one DD drive node: its MCU, HAL peripherals on the bench's pins, and the firmware.

    build_drive(world, "left", DrivePins(motor_volts=..., current_sense_v=...,
                encoder_edges=...)) -> Mcu

The pins are the plant side of the peripherals: `motor_volts(v)` takes the H-bridge output
volts (positive closes / turns inward in the plant's convention), `current_sense_v()` returns
the current-sense amplifier's output voltage, `pot_v()` the pot wiper voltage (squeeze drive),
`encoder_edges()` the encoder's signed x4 edge index (roller drives), `bridge_enable(level)`
the H-bridge's enable line.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable
from typing import Final

from canbench.firmware.drive.app import (
    ADC_CURRENT,
    ADC_POT,
    GPIO_BRIDGE_ENABLE,
    PWM_MOTOR,
    QDEC_ENCODER,
    DriveApp,
)
from canbench.firmware.drive.config import DriveConfig, DriveConfigError, load_drive_config
from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.gpio import GpioPin
from canbench.firmware.runtime.hal.pwm import PwmOutput
from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
from canbench.firmware.runtime.mcu import Hal, Mcu, World

DECODER_MAX_EDGE_RATE_HZ: Final = 1.0e6  # assumed: MCU quadrature timer input filter


class DrivePins:
    """What a drive's board is wired to: each pin a callable on the bench's side."""

    def __init__(
        self,
        motor_volts: Callable[[float], None],
        current_sense_v: Callable[[], float],
        pot_v: Callable[[], float] | None = None,
        encoder_edges: Callable[[], int] | None = None,
        bridge_enable: Callable[[bool], None] | None = None,
    ) -> None:
        self.motor_volts = motor_volts
        self.current_sense_v = current_sense_v
        self.pot_v = pot_v
        self.encoder_edges = encoder_edges
        #: the H-bridge enable line (high: the bridge drives the terminals; low, also at reset:
        #: the transistors are off, the terminals float)
        self.bridge_enable = bridge_enable


def idle_pins(config: DriveConfig) -> DrivePins:
    """The pins of a drive on a bench where nothing moves: zero current, the pot mid-stroke,
    the encoder still, the terminal volts going nowhere (protocol tests, fuzzing)."""
    return DrivePins(
        motor_volts=lambda volts: None,
        current_sense_v=lambda: config.current_sense_offset_v,
        pot_v=lambda: 0.5 * config.pot_supply_v,
        encoder_edges=lambda: 0,
    )


def build_drive(
    world: World,
    instance: str,
    pins: DrivePins,
    *,
    config: DriveConfig | None = None,
    name: str | None = None,
    clock_drift_ppm: float = 0.0,
    start: bool = True,
) -> Mcu:
    """One drive MCU on the world's "can0" wire; its `app` is the `DriveApp` once booted."""
    config = config or load_drive_config(instance)
    kernel = world.kernel
    hal = Hal(
        adc={ADC_CURRENT: AdcChannel(pins.current_sense_v)},
        pwm={PWM_MOTOR: PwmOutput(pins.motor_volts, supply_v=config.supply_v)},
        gpio={GPIO_BRIDGE_ENABLE: GpioPin(initial=False, on_change=pins.bridge_enable)},
    )
    if config.position_sensor == "pot":
        if pins.pot_v is None:
            raise DriveConfigError(f"drive {instance!r} reads a pot: DrivePins.pot_v is needed")
        hal.adc[ADC_POT] = AdcChannel(pins.pot_v)
    else:
        if pins.encoder_edges is None:
            raise DriveConfigError(f"drive {instance!r} reads an encoder: encoder_edges needed")
        hal.qdec[QDEC_ENCODER] = QuadratureDecoder(
            pins.encoder_edges, lambda: kernel.now_s, max_edge_rate_hz=DECODER_MAX_EDGE_RATE_HZ
        )
    return Mcu(
        world,
        name or f"drive_{instance}",
        lambda mcu: DriveApp(mcu, config),
        hal=hal,
        clock_drift_ppm=clock_drift_ppm,
        start=start,
    )

"""The firmware's parameters: config.toml beside this file, loaded into frozen dataclasses."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from canbench.firmware.runtime.config_file import ConfigError, ConfigFile


class FirmwareConfigError(ConfigError):
    """The firmware config file is missing, malformed or holds an impossible value."""


@dataclass(frozen=True)
class ModuleParams:
    loop_period_s: float
    loop_cost_s: float
    position_limit_cdeg: int
    torque_filter_alpha: float

    def __post_init__(self) -> None:
        if not 0.0 < self.loop_cost_s < self.loop_period_s:
            raise FirmwareConfigError("module loop cost must lie in (0, loop period)")
        if not 0.0 < self.torque_filter_alpha <= 1.0:
            raise FirmwareConfigError("torque_filter_alpha must lie in (0, 1]")


def _check_type_string(type_string: str) -> None:
    """A module names its type in one expedited SDO: four ASCII characters."""
    if not (type_string.isascii() and len(type_string) == 4):
        raise FirmwareConfigError("type_string must be 4 ASCII characters (one expedited SDO)")


@dataclass(frozen=True)
class ServoParams:
    type_string: str
    pot_volts_at_min_v: float
    pot_volts_at_max_v: float
    pot_angle_min_deg: float
    pot_angle_max_deg: float
    pot_valid_margin_v: float
    pot_fault_samples: int
    pot_noise_limit_v: float
    pot_noise_alpha: float
    pot_max_step_v: float
    speed_filter_alpha: float
    kp_nm_per_rad: float
    kd_nm_s_per_rad: float
    torque_limit_nm: float
    torque_limit_max_nm: float
    stall_torque_nm: float
    torque_per_amp_nm_a: float
    current_offset_v: float
    current_gain_v_a: float

    def __post_init__(self) -> None:
        _check_type_string(self.type_string)
        if not self.pot_volts_at_max_v > self.pot_volts_at_min_v:
            raise FirmwareConfigError("pot volts at max must exceed volts at min")
        if not 0.0 < self.torque_limit_nm <= self.torque_limit_max_nm:
            raise FirmwareConfigError("servo torque limit must lie in (0, torque_limit_max_nm]")

    @property
    def rad_per_volt(self) -> float:
        span_rad = math.radians(self.pot_angle_max_deg - self.pot_angle_min_deg)
        return span_rad / (self.pot_volts_at_max_v - self.pot_volts_at_min_v)

    def pot_angle_rad(self, volts: float) -> float:
        """angle = angle_min + (v - v_min) * (angle span / volt span)."""
        return (
            math.radians(self.pot_angle_min_deg)
            + (volts - self.pot_volts_at_min_v) * self.rad_per_volt
        )


@dataclass(frozen=True)
class WheelParams:
    type_string: str
    counts_per_rev: int
    no_load_speed_rad_s: float
    kp_duty_per_rad: float
    tracking_window_rad: float
    speed_window_s: float
    torque_limit_nm: float
    torque_limit_max_nm: float
    stall_torque_nm: float
    torque_per_amp_nm_a: float
    current_offset_v: float
    current_gain_v_a: float

    def __post_init__(self) -> None:
        _check_type_string(self.type_string)
        if self.counts_per_rev < 1 or not self.no_load_speed_rad_s > 0:
            raise FirmwareConfigError("wheel counts_per_rev and no-load speed must be positive")


@dataclass(frozen=True)
class EdgeSteeringParams:
    loop_period_s: float
    ki_rad_per_m_s: float
    h0_m: float
    arm_limit_deg: float
    stale_after_s: float


@dataclass(frozen=True)
class CkbotFirmwareParams:
    module: ModuleParams
    servo: ServoParams
    wheel: WheelParams
    edge_steering: EdgeSteeringParams


def load_firmware_params(path: Path | None = None) -> CkbotFirmwareParams:
    """The shipped config.toml (or `path`) as frozen dataclasses."""
    config = ConfigFile.read("canbench.firmware.ckbot", "config.toml", path, FirmwareConfigError)
    return CkbotFirmwareParams(
        module=config.build(ModuleParams, "module"),
        servo=config.build(ServoParams, "servo"),
        wheel=config.build(WheelParams, "wheel"),
        edge_steering=config.build(EdgeSteeringParams, "edge_steering"),
    )

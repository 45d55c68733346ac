"""The drive's parameters: `config.toml` [common] plus one instance table, as a frozen dataclass."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from canbench.firmware.runtime.config_file import ConfigError, ConfigFile

CONFIG_TOML: Final = "config.toml"
INSTANCES: Final = ("squeeze", "left", "right")
POSITION_SENSORS: Final = ("pot", "encoder")
KALMAN_GAINS: Final = ("steady", "full")


class DriveConfigError(ConfigError):
    """A drive instance or parameter is missing, unknown or impossible."""


@dataclass(frozen=True)
class DriveConfig:
    instance: str
    # [common]
    supply_v: float
    fast_loop_hz: float
    estimator_decimation: int
    comm_poll_hz: float
    fast_loop_cost_s: float
    comm_cost_s: float
    watchdog_timeout_s: float
    quick_stop_time_s: float
    fault_reaction_time_s: float
    kalman_gain: str
    torque_window_permille: int
    current_rail_counts: int
    current_saturation_samples: int
    over_current_samples: int
    current_stuck_samples: int
    pot_fault_debounce_s: float
    encoder_check_window_s: float
    encoder_min_speed_rad_s: float
    resistance_tolerance: float
    encoder_shortfall_fraction: float
    encoder_shortfall_windows: int
    pot_noise_window_samples: int
    pot_noise_hits: int
    current_limit_band_sigmas: float
    # instance
    node_id: int
    serial_number: int
    polarity: int
    position_sensor: str
    torque_constant_nm_a: float
    back_emf_v_s_rad: float
    resistance_ohm: float
    inductance_h: float
    rated_torque_nm: float
    current_sense_gain_v_per_a: float
    current_sense_offset_v: float
    current_noise_a: float
    kp_v_per_a: float
    ki_v_per_a_s: float
    over_current_a: float
    kalman_q_rad2_s3: float
    position_noise_rad: float
    pot_supply_v: float
    pot_travel_deg: float
    pot_open_angle_deg: float
    pot_gear_ratio: float
    pot_valid_min_v: float
    pot_valid_max_v: float
    pot_noise_step_v: float
    encoder_lines_per_rev: int

    def __post_init__(self) -> None:
        where = f"drive {self.instance!r}"
        if self.position_sensor not in POSITION_SENSORS:
            raise DriveConfigError(f"{where}: position_sensor must be one of {POSITION_SENSORS}")
        if self.kalman_gain not in KALMAN_GAINS:
            raise DriveConfigError(f"{where}: kalman_gain must be one of {KALMAN_GAINS}")
        if self.polarity not in (1, -1):
            raise DriveConfigError(f"{where}: polarity must be 1 or -1")
        if self.position_sensor == "encoder" and self.encoder_lines_per_rev <= 0:
            raise DriveConfigError(f"{where}: an encoder drive needs encoder_lines_per_rev > 0")
        if self.estimator_decimation < 1:
            raise DriveConfigError(f"{where}: estimator_decimation must be >= 1")
        for name in (
            "supply_v",
            "fast_loop_hz",
            "comm_poll_hz",
            "watchdog_timeout_s",
            "quick_stop_time_s",
            "fault_reaction_time_s",
            "torque_constant_nm_a",
            "back_emf_v_s_rad",
            "resistance_ohm",
            "inductance_h",
            "rated_torque_nm",
            "over_current_a",
            "position_noise_rad",
            "kalman_q_rad2_s3",
        ):
            if not getattr(self, name) > 0:
                raise DriveConfigError(f"{where}: {name} must be > 0")
        if not 0.0 < self.encoder_shortfall_fraction < 1.0:
            raise DriveConfigError(f"{where}: encoder_shortfall_fraction must be in (0, 1)")
        if self.encoder_shortfall_windows < 1:
            raise DriveConfigError(f"{where}: encoder_shortfall_windows must be >= 1")
        if not 1 <= self.pot_noise_hits <= self.pot_noise_window_samples:
            raise DriveConfigError(
                f"{where}: pot_noise_hits must be in [1, pot_noise_window_samples]"
            )
        if not self.pot_noise_step_v > 0:
            raise DriveConfigError(f"{where}: pot_noise_step_v must be > 0")
        if not (self.current_noise_a >= 0 and self.current_limit_band_sigmas >= 0):
            raise DriveConfigError(
                f"{where}: current_noise_a and current_limit_band_sigmas must be >= 0"
            )
        if not self.current_sense_gain_v_per_a != 0:
            raise DriveConfigError(f"{where}: current_sense_gain_v_per_a must not be 0")

    # -- derived constants ----------------------------------------------------------------------
    @property
    def fast_period_s(self) -> float:
        return 1.0 / self.fast_loop_hz

    @property
    def estimator_period_s(self) -> float:
        return self.estimator_decimation / self.fast_loop_hz

    @property
    def rated_current_a(self) -> float:
        """i_rated = tau_rated / Kt (0x6075)."""
        return self.rated_torque_nm / self.torque_constant_nm_a

    @property
    def encoder_counts_per_rad(self) -> float:
        """x4 decoding: 4 * lines counts per turn."""
        return 4 * self.encoder_lines_per_rev / (2.0 * math.pi)


def load_drive_config(instance: str, path: Path | str | None = None) -> DriveConfig:
    """[common] + [instance] of the shipped config.toml (or of `path`)."""
    if instance not in INSTANCES:
        raise DriveConfigError(f"unknown drive instance {instance!r}; have {INSTANCES}")
    config = ConfigFile.read("canbench.firmware.drive", CONFIG_TOML, path, DriveConfigError)
    merged = {**config.table("common"), **config.table(instance)}
    return config.build(DriveConfig, f"common + {instance}", merged, instance=instance)

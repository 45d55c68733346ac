"""Parameters of the grasp supervisor, loaded from `config.toml` beside this file."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Final

from canbench.firmware.runtime.config_file import ConfigError, ConfigFile
from canbench.firmware.runtime.rounding import round_half_even

CONFIG_TOML: Final = "config.toml"


class SupervisorConfigError(ConfigError):
    """The supervisor configuration is incomplete or inconsistent."""


@dataclass(frozen=True)
class BusParams:
    node_id: int
    sync_period_s: float
    heartbeat_period_s: float
    drive_heartbeat_timeout_s: float
    status_period_s: float
    sdo_timeout_s: float
    sdo_retries: int
    boot_timeout_s: float
    operation_mode: int
    cycle_cost_s: float
    cycle_budget_s: float


@dataclass(frozen=True)
class DriveNodes:
    squeeze_node: int
    left_node: int
    right_node: int

    @property
    def all(self) -> tuple[int, int, int]:
        return (self.squeeze_node, self.left_node, self.right_node)


@dataclass(frozen=True)
class MechanicsParams:
    full_opening_m: float
    closed_clearance_m: float
    pinion_radius_m: float
    encoder_counts_per_rev: int

    def width_m(self, squeeze_angle_rad: float) -> float:
        """w = w_open - 2 r theta_s (theta_s = 0 fully open, positive closing)."""
        return self.full_opening_m - 2.0 * self.pinion_radius_m * squeeze_angle_rad


@dataclass(frozen=True)
class MotionParams:
    window_s: float
    squeeze_enter_rad_s: float
    squeeze_exit_rad_s: float
    roller_window_s: float
    roller_enter_counts_s: float
    roller_exit_counts_s: float


@dataclass(frozen=True)
class GraspParams:
    decision_period_s: float
    d_tau_nm: float
    tau_s0_nm: float
    approach_speed_rad_s: float
    approach_gain_nm_s_rad: float
    approach_max_nm: float
    tau_r0_nm: float
    tau_l0_nm: float
    min_squeeze_nm: float
    max_squeeze_nm: float
    max_roller_nm: float
    support_squeeze_nm: float
    support_roller_nm: float
    open_squeeze_nm: float
    grasp_margin_m: float
    halt_confirm_s: float
    firm_confirm_steps: int
    drawn_in_counts: int
    held_confirm_steps: int
    touch_counts: int
    touch_slowdown_fraction: float
    closing_mean_weight: float
    closing_settle_s: float
    prove_s: float
    hold_width_tolerance_m: float
    slip_counts: int
    roller_speed_limit_counts_s: float
    roller_speed_gain_nm_s_count: float
    approach_timeout_s: float
    grasp_timeout_s: float
    release_open_margin_m: float
    release_timeout_s: float


@dataclass(frozen=True)
class SupervisorConfig:
    bus: BusParams
    drives: DriveNodes
    mechanics: MechanicsParams
    motion: MotionParams
    grasp: GraspParams

    def __post_init__(self) -> None:
        b, m, g = self.bus, self.motion, self.grasp
        if not 0 < b.sync_period_s <= b.heartbeat_period_s:
            raise SupervisorConfigError("bus.sync_period_s must be in (0, heartbeat_period_s]")
        if b.drive_heartbeat_timeout_s <= b.sync_period_s:
            raise SupervisorConfigError("bus.drive_heartbeat_timeout_s must exceed a SYNC period")
        if len(set(self.drives.all) | {b.node_id}) != 4:
            raise SupervisorConfigError("drive and supervisor node ids must differ")
        if m.squeeze_exit_rad_s >= m.squeeze_enter_rad_s:
            raise SupervisorConfigError("motion: squeeze exit threshold must be below enter")
        if m.roller_exit_counts_s >= m.roller_enter_counts_s:
            raise SupervisorConfigError("motion: roller exit threshold must be below enter")
        if min(m.window_s, m.roller_window_s) < 2 * b.sync_period_s:
            raise SupervisorConfigError("motion windows must span at least two SYNC periods")
        if g.decision_period_s < b.sync_period_s:
            raise SupervisorConfigError("grasp.decision_period_s must be >= the SYNC period")
        if not 0 < g.min_squeeze_nm <= g.tau_s0_nm <= g.max_squeeze_nm:
            raise SupervisorConfigError("grasp: need 0 < min_squeeze <= tau_s0 <= max_squeeze")
        if not 0 <= max(g.tau_l0_nm, g.tau_r0_nm, g.support_roller_nm) <= g.max_roller_nm:
            raise SupervisorConfigError("grasp: roller torques must be within [0, max_roller]")
        if g.d_tau_nm <= 0 or g.open_squeeze_nm >= 0:
            raise SupervisorConfigError("grasp: d_tau must be > 0 and open_squeeze < 0")
        if g.held_confirm_steps < 1:
            raise SupervisorConfigError("grasp: held_confirm_steps must be >= 1")
        if g.touch_counts < 0 or g.slip_counts < 0 or g.prove_s < 0:
            raise SupervisorConfigError("grasp: touch_counts, slip_counts, prove_s must be >= 0")
        if g.hold_width_tolerance_m <= 0:
            raise SupervisorConfigError("grasp: hold_width_tolerance_m must be > 0")
        if g.roller_speed_limit_counts_s <= 0 or g.roller_speed_gain_nm_s_count < 0:
            raise SupervisorConfigError("grasp: need roller speed limit > 0 and its gain >= 0")

    @property
    def decision_every_cycles(self) -> int:
        return max(1, round_half_even(self.grasp.decision_period_s / self.bus.sync_period_s))

    def with_changes(self, **sections: dict[str, Any]) -> SupervisorConfig:
        """A copy with some values of some sections changed: `with_changes(grasp={...})`."""
        updated = {
            f.name: replace(getattr(self, f.name), **sections.get(f.name, {})) for f in fields(self)
        }
        return SupervisorConfig(**updated)


def load_supervisor_config(path: Path | None = None) -> SupervisorConfig:
    """Load config.toml (the shipped one unless `path` is given)."""
    config = ConfigFile.read(
        "canbench.firmware.supervisor", CONFIG_TOML, path, SupervisorConfigError
    )
    try:
        return SupervisorConfig(
            bus=config.build(BusParams, "bus"),
            drives=config.build(DriveNodes, "drives"),
            mechanics=config.build(MechanicsParams, "mechanics"),
            motion=config.build(MotionParams, "motion"),
            grasp=config.build(GraspParams, "grasp"),
        )
    except SupervisorConfigError as error:
        raise SupervisorConfigError(f"{config.source}: {error}") from None

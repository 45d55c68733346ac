"""The module's loop stages, one class each: pot monitor, torque sense, position and speed loops.

Each stage keeps its own explicit state and is stepped once per loop period by the module app
in a fixed order: sample sensors, check them, estimate, control, drive (ODrive's order).
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from collections import deque
from typing import Final

from canbench.firmware.ckbot.config import ServoParams, WheelParams
from canbench.firmware.ckbot.protocol import ErrorFlag


class PotMonitor:
    """Declares pot faults: out-of-window readings (open circuit) and a noisy track.

    Open: `pot_fault_samples` consecutive readings outside [v_min - margin, v_max + margin].
    Noisy: the EMA of |v[k] - 2 v[k-1] + v[k-2]| exceeds `pot_noise_limit_v`; a moving joint
    has a small second difference (its acceleration), white noise of std s gives about 1.95 s.
    Faults latch until `clear()`; a latched fault is re-declared if the reading is still bad.
    `valid` says whether this one reading may be used at all: inside the window, and not
    further from the last reading than the joint can move in one loop (`pot_max_step_v`). A
    reading that is not valid never reaches the position loop, fault declared or not yet.
    """

    def __init__(self, params: ServoParams) -> None:
        self.params = params
        self.low_v = params.pot_volts_at_min_v - params.pot_valid_margin_v
        self.high_v = params.pot_volts_at_max_v + params.pot_valid_margin_v
        self.faults = ErrorFlag.NONE
        self.clear()

    def clear(self) -> None:
        self.faults = ErrorFlag.NONE
        self.valid = False
        self._bad_samples = 0
        self._history: list[float] = []
        self._noise_v = 0.0

    @property
    def noise_v(self) -> float:
        return self._noise_v

    def update(self, volts: float) -> ErrorFlag:
        """Feed one reading; returns the faults newly declared by it."""
        p = self.params
        before = self.faults
        if not self.low_v <= volts <= self.high_v:
            self.valid = False
            self._bad_samples += 1
            if self._bad_samples >= p.pot_fault_samples:
                self.faults |= ErrorFlag.POT_OPEN
            self._history.clear()
            return self.faults & ~before
        self._bad_samples = 0
        history = self._history
        self.valid = not history or abs(volts - history[-1]) <= p.pot_max_step_v
        history.append(volts)
        if len(history) > 3:
            del history[0]
        if len(history) == 3:
            second_difference_v = abs(history[2] - 2.0 * history[1] + history[0])
            self._noise_v += p.pot_noise_alpha * (second_difference_v - self._noise_v)
            if self._noise_v > p.pot_noise_limit_v:
                self.faults |= ErrorFlag.POT_NOISY
        return self.faults & ~before


class TorqueSense:
    """Output torque from the current-sense voltage: tau = k_tau * (v - v0) / gain, EMA-filtered."""

    def __init__(self, offset_v: float, gain_v_a: float, torque_per_amp: float, alpha: float):
        self.offset_v = offset_v
        self.gain_v_a = gain_v_a
        self.torque_per_amp = torque_per_amp
        self.alpha = alpha
        self.current_a = 0.0
        self.torque_nm = 0.0

    def update(self, volts: float) -> float:
        current_a = (volts - self.offset_v) / self.gain_v_a
        self.current_a += self.alpha * (current_a - self.current_a)
        self.torque_nm = self.torque_per_amp * self.current_a
        return self.torque_nm


class DriveDemand:
    def __init__(self, duty: float, enabled: bool, torque_limited: bool = False) -> None:
        self.duty = duty
        self.enabled = enabled
        self.torque_limited = torque_limited


SLACK: Final = DriveDemand(0.0, False)


class PositionLoop:
    """Torque-limited PD on the pot angle; the duty maps the torque demand through the stall torque.

        tau_cmd = clip(kp (theta_ref - theta) - kd omega, -tau_lim, tau_lim)
        d = tau_cmd / tau_stall   (at rest the motor then gives exactly tau_cmd)
        if |tau_meas| > tau_lim in the demand's direction: d -= (|tau_meas| - tau_lim) / tau_stall
    The last line is the current foldback: when the joint is backdriven against the demand the
    motor's back-EMF would add torque beyond the limit; the measured torque takes it back.
    """

    def __init__(self, params: ServoParams, period_s: float) -> None:
        self.params = params
        self.period_s = period_s
        self.kp_nm_per_rad = params.kp_nm_per_rad
        self.kd_nm_s_per_rad = params.kd_nm_s_per_rad
        self.torque_limit_nm = params.torque_limit_nm
        self.angle_rad: float | None = None
        self.speed_rad_s = 0.0

    def estimate(self, angle_rad: float) -> None:
        """omega = EMA of (theta[k] - theta[k-1]) / dt."""
        if self.angle_rad is not None:
            raw = (angle_rad - self.angle_rad) / self.period_s
            self.speed_rad_s += self.params.speed_filter_alpha * (raw - self.speed_rad_s)
        self.angle_rad = angle_rad

    def forget(self) -> None:
        """After a sensor fault the old angle and speed mean nothing."""
        self.angle_rad = None
        self.speed_rad_s = 0.0

    def control(self, target_rad: float, measured_torque_nm: float) -> DriveDemand:
        if self.angle_rad is None:
            return SLACK
        demand_nm = self.kp_nm_per_rad * (target_rad - self.angle_rad)
        demand_nm -= self.kd_nm_s_per_rad * self.speed_rad_s
        limit = self.torque_limit_nm
        limited = abs(demand_nm) > limit
        demand_nm = max(-limit, min(limit, demand_nm))
        duty = demand_nm / self.params.stall_torque_nm
        if demand_nm != 0.0 and measured_torque_nm * demand_nm > 0.0:
            excess_nm = abs(measured_torque_nm) - limit
            if excess_nm > 0.0:
                duty -= math.copysign(excess_nm / self.params.stall_torque_nm, demand_nm)
                limited = True
        return DriveDemand(max(-1.0, min(1.0, duty)), True, limited)


class SpeedLoop:
    """Motor mode: the shaft tracks a reference angle integrated from the commanded speed.

        theta_ref += omega_cmd dt,  theta_ref kept within +-window of theta (anti-windup)
        d = omega_cmd / omega_no_load + kp (theta_ref - theta)
    Feed-forward plus proportional lag correction: no steady-state speed error, and the
    distance driven follows the commanded speed's integral (what a differential drive needs).
    """

    def __init__(self, params: WheelParams, period_s: float) -> None:
        self.params = params
        self.period_s = period_s
        self.rad_per_count = 2.0 * math.pi / params.counts_per_rev
        self.torque_limit_nm = params.torque_limit_nm
        self.reference_rad: float | None = None
        self.angle_rad = 0.0
        window = max(1, round(params.speed_window_s / period_s))
        self._recent: deque[float] = deque(maxlen=window + 1)
        self.speed_rad_s = 0.0

    def estimate(self, count: int) -> None:
        """omega = (theta[k] - theta[k-n]) / (n dt) over the speed window."""
        self.angle_rad = count * self.rad_per_count
        recent = self._recent
        recent.append(self.angle_rad)
        if len(recent) > 1:
            self.speed_rad_s = (recent[-1] - recent[0]) / ((len(recent) - 1) * self.period_s)

    def release(self) -> None:
        self.reference_rad = None

    def control(self, speed_rad_s: float, measured_torque_nm: float) -> DriveDemand:
        p = self.params
        if self.reference_rad is None:
            self.reference_rad = self.angle_rad
        reference = self.reference_rad + speed_rad_s * self.period_s
        window = p.tracking_window_rad
        reference = max(self.angle_rad - window, min(self.angle_rad + window, reference))
        self.reference_rad = reference
        duty = speed_rad_s / p.no_load_speed_rad_s
        duty += p.kp_duty_per_rad * (reference - self.angle_rad)
        limit_duty = self.torque_limit_nm / p.stall_torque_nm
        limited = False
        if abs(measured_torque_nm) > self.torque_limit_nm and measured_torque_nm * duty > 0.0:
            duty = math.copysign(min(abs(duty), limit_duty), duty)
            limited = True
        return DriveDemand(max(-1.0, min(1.0, duty)), True, limited)

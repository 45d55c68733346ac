"""The servo amplifier in current mode: a PI on the measured armature current.

Armature: L di/dt = V - R i - Ke w. Over one tick T with V held, the current moves from i0
toward its steady value (V - Ke w)/R by the factor (1 - a), a = exp(-T R / L). The loop runs at
2 kHz, slower than L/R (0.3-0.5 ms), so one tick takes the current most of the way. The command
is the steady-state voltage plus a PI correction:

    V   = R i_ref + Ke w_est + Kp e + x_I,        |V| <= V_supply
    e   = i_exp - i_meas,   i_exp = a i_meas[k-1] + (1 - a) i_ref[k-1]
    x_I <- x_I + Ki T e      (only while V is not pushed further into its limit: anti-windup)

The error is taken against the current the model expects after the last command, not against
the new reference: the feedforward already does the transient, so the PI only learns what the
model gets wrong (a resistance or back-EMF mismatch). In steady state e = (1 - a)(i_ref - i),
so the integral still drives the current onto the reference. Torque follows as tau = Kt i.

Current limit on the measured current (foldback). The reference is clamped to the drive's
limit i_lim (0x6072) before it gets here, but tracking a clamped reference is not enough: when
the motor stops under load (a contact compressing), the back-EMF the PI's integral was carrying
goes away faster than the pot's Kalman speed follows, and the current overshoots the limit for
several ticks. So a measured current beyond the limit by more than the noise band is taken out,
whole, in the next voltage and in the integral (the correction it held no longer applies):

    excess = |i_meas| - i_lim - band,   band = n_sigma * sigma_i (the sensor's noise)
    excess > 0:  dV = sgn(i_meas) R excess / (1 - a);   V -= dV,  x_I -= dV

R/(1 - a) is the voltage that moves the current by one ampere in one tick. The band keeps the
sensor's noise from pulling the mean below the limit. What the foldback cannot stop is the
rise within the tick before a change is measured: while the back-EMF keeps falling (0.5 V per
tick as a contact stops the rotor) the excess comes back each tick, smaller than without it.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass

from canbench.firmware.drive.config import DriveConfig


@dataclass(frozen=True)
class CurrentLoopParams:
    kp_v_per_a: float
    ki_step_v_per_a: float  # Ki * T
    resistance_ohm: float
    back_emf_v_s_rad: float
    supply_v: float
    decay: float  # a = exp(-T R / L)
    limit_band_a: float  # measured current beyond the limit by this much is taken out

    @classmethod
    def from_config(cls, config: DriveConfig) -> CurrentLoopParams:
        period_s = config.fast_period_s
        return cls(
            kp_v_per_a=config.kp_v_per_a,
            ki_step_v_per_a=config.ki_v_per_a_s * period_s,
            resistance_ohm=config.resistance_ohm,
            back_emf_v_s_rad=config.back_emf_v_s_rad,
            supply_v=config.supply_v,
            decay=math.exp(-period_s * config.resistance_ohm / config.inductance_h),
            limit_band_a=config.current_limit_band_sigmas * config.current_noise_a,
        )


class CurrentLoop:
    def __init__(self, params: CurrentLoopParams) -> None:
        self._kp = params.kp_v_per_a
        self._ki_t = params.ki_step_v_per_a
        self._r = params.resistance_ohm
        self._ke = params.back_emf_v_s_rad
        self._vmax = params.supply_v
        self._a = params.decay
        self._band = params.limit_band_a
        self._volts_per_amp_step = params.resistance_ohm / (1.0 - params.decay)
        self.limit_a = math.inf
        self.reset()

    def reset(self) -> None:
        self.integral_v = 0.0
        self.saturated = False
        self._expected_from_ref = 0.0  # (1 - a) i_ref[k-1]
        self._last_i: float | None = None

    def step(self, i_ref_a: float, i_meas_a: float, speed_rad_s: float) -> float:
        """One tick: the terminal voltage to apply."""
        last_i = self._last_i
        error = 0.0 if last_i is None else self._a * last_i + self._expected_from_ref - i_meas_a
        self._last_i = i_meas_a
        self._expected_from_ref = (1.0 - self._a) * i_ref_a
        volts = self._r * i_ref_a + self._ke * speed_rad_s + self._kp * error + self.integral_v
        magnitude = i_meas_a if i_meas_a >= 0.0 else -i_meas_a
        excess = magnitude - self.limit_a - self._band
        if excess > 0.0:
            fold_v = self._volts_per_amp_step * excess
            if i_meas_a < 0.0:
                fold_v = -fold_v
            volts -= fold_v
            self.integral_v -= fold_v
            self._expected_from_ref -= fold_v / self._volts_per_amp_step
        vmax = self._vmax
        if volts > vmax:
            self.saturated = True
            self._expected_from_ref = (1.0 - self._a) * (vmax - self._ke * speed_rad_s) / self._r
            if error < 0.0:
                self.integral_v += self._ki_t * error
            return vmax
        if volts < -vmax:
            self.saturated = True
            self._expected_from_ref = (1.0 - self._a) * (-vmax - self._ke * speed_rad_s) / self._r
            if error > 0.0:
                self.integral_v += self._ki_t * error
            return -vmax
        self.saturated = False
        self.integral_v += self._ki_t * error
        return volts

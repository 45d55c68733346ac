"""Fault detection of the drive: what each sensor fault looks like, decided by a sound rule.

- Over-current: |i| above `over_current_a` for `over_current_samples` fast ticks, or the current
  sensor running into a rail from an already high reading (the current left the measuring range).
- Current sensor saturated: the ADC at a rail (within `current_rail_counts`) for
  `current_saturation_samples` ticks when the last in-range reading was not high: a current
  cannot jump there within one tick through the winding inductance, a broken sensor can.
- Current sensor stuck: the same ADC count `current_stuck_samples` times in a row. A live sensor
  shows its noise (5 mV RMS, about 6 LSB of a 12-bit ADC), which never repeats that often.
- Pot fault: the wiper voltage outside the valid band of the stroke (open wiper or dead band)
  for `pot_fault_debounce_s`; meanwhile the estimator runs on prediction only.
- Pot noisy: the second difference of successive valid readings beyond what the mechanism can
  do (`pot_noise_step_v`), `pot_noise_hits` times within `pot_noise_window_samples` (PotCheck).
- Encoder disconnected: the back-EMF says the shaft turns but no edge came. Over a window,
      w_emf = mean(V - R i) / Ke
  and the check trips when |w_emf| exceeds max(encoder_min_speed, tol * R * mean|i| / Ke) (the
  error a winding resistance off by `tol` could fake) while the count did not move at all.
- Encoder missing edges: over the same window, the encoder's speed falls short of the slowest
  speed the back-EMF allows by more than `encoder_shortfall_fraction`, while that speed is above
  the floor, in `encoder_shortfall_windows` windows in a row (EncoderCheck).
- Heartbeat lost: reported by the heartbeat consumer; latched until the producer is heard again.

Each fault has its EMCY code, error-register bit, source byte and a bit in 0x2000 sub 2.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Final

from canbench.firmware.canopen.emcy import (
    ERROR_REGISTER_COMMUNICATION,
    ERROR_REGISTER_CURRENT,
    ERROR_REGISTER_PROFILE,
)
from canbench.firmware.drive.config import DriveConfig

EMCY_OVER_CURRENT: Final = 0x2310
EMCY_SENSOR: Final = 0x7300
EMCY_INCREMENTAL_ENCODER: Final = 0x7305
EMCY_HEARTBEAT: Final = 0x8130
HIGH_CURRENT_FRACTION: Final = (
    0.8  # a reading this close to the limit before a rail is an over-current
)


@dataclass(frozen=True)
class FaultSignature:
    """How the drive reports and reacts to one kind of fault (EMCY, error register, 0x2000)."""

    emcy_code: int
    register_bits: int
    source: int  # EMCY manufacturer byte 3
    flag: int  # bit in 0x2000 sub 2
    current_trusted: bool  # may the fault reaction still ramp the current down?


class Fault(enum.Enum):
    OVER_CURRENT = FaultSignature(EMCY_OVER_CURRENT, ERROR_REGISTER_CURRENT, 5, 1 << 0, False)
    POT = FaultSignature(EMCY_SENSOR, ERROR_REGISTER_PROFILE, 1, 1 << 1, True)
    ENCODER = FaultSignature(EMCY_INCREMENTAL_ENCODER, ERROR_REGISTER_PROFILE, 2, 1 << 2, True)
    CURRENT_STUCK = FaultSignature(EMCY_SENSOR, ERROR_REGISTER_PROFILE, 3, 1 << 3, False)
    CURRENT_SATURATED = FaultSignature(EMCY_SENSOR, ERROR_REGISTER_PROFILE, 4, 1 << 4, False)
    HEARTBEAT = FaultSignature(EMCY_HEARTBEAT, ERROR_REGISTER_COMMUNICATION, 6, 1 << 5, True)


class CurrentChecks:
    """The fast-loop checks on one current sample (a few comparisons per tick)."""

    def __init__(self, config: DriveConfig, full_scale_counts: int) -> None:
        self._limit = config.over_current_a
        self._high = HIGH_CURRENT_FRACTION * config.over_current_a
        self._rail_low = config.current_rail_counts
        self._rail_high = full_scale_counts - config.current_rail_counts
        self._n_sat = config.current_saturation_samples
        self._n_oc = config.over_current_samples
        self._n_stuck = config.current_stuck_samples
        self.reset()

    def reset(self) -> None:
        self._oc = self._rail = self._same = 0
        self._last_counts = -1
        self._last_abs_a = 0.0

    def check(self, counts: int, current_a: float) -> Fault | None:
        if counts == self._last_counts:
            self._same += 1
            if self._same >= self._n_stuck:
                return Fault.CURRENT_STUCK
        else:
            self._same = 1
            self._last_counts = counts
        if counts <= self._rail_low or counts >= self._rail_high:
            self._rail += 1
            if self._rail >= self._n_sat:
                high = self._last_abs_a >= self._high
                return Fault.OVER_CURRENT if high else Fault.CURRENT_SATURATED
            return None
        self._rail = 0
        magnitude = current_a if current_a >= 0.0 else -current_a
        self._last_abs_a = magnitude
        if magnitude > self._limit:
            self._oc += 1
            if self._oc >= self._n_oc:
                return Fault.OVER_CURRENT
        else:
            self._oc = 0
        return None


class PotCheck:
    """At estimator rate: the pot's valid band, and a noise check on its second difference.

    Noise rule. Of the valid wiper readings V[k] (one per estimator period T = 1 ms),

        d2[k] = V[k] - 2 V[k-1] + V[k-2]        (= V/theta scale * T^2 * acceleration)

    is what the mechanism changed beyond its present speed, plus noise. Motion cannot make it
    large: at the pot's 0.167 V per motor radian, even a full-speed reversal within one period
    (2 x 96 rad/s no-load speed) gives 32 mV, while the measured d2 over whole grasps stays below
    19 mV. White noise of sigma gives d2 an RMS of sqrt(6) sigma: 4.9 mV for the plant's 2 mV
    (plus 0.2 mV of 12-bit quantisation). So |d2| > `pot_noise_step_v` (80 mV: 16 x that RMS,
    2.5 x the reversal) is a sample the mechanism cannot have made, and `pot_noise_hits` of them
    within a block of `pot_noise_window_samples` is a noisy pot (worn track, wiper bouncing,
    interference). One glitch shows in at most three d2 values, so it never trips; with the
    soak's 10 mV of extra noise a block holds at most 4 (1.25 M blocks simulated, none tripped).
    Detection: sigma >= 50 mV within two blocks (> 99.5 %), 300 mV within about 10 samples
    (slower with the wiper near a band edge, where many readings are invalid); below about
    20 mV (a third of a degree at the pot shaft) it is seldom detected.
    An invalid reading breaks the chain (it is no position), it does not count as a hit.
    """

    def __init__(self, config: DriveConfig) -> None:
        self._debounce_s = config.pot_fault_debounce_s
        self._step_v = config.pot_noise_step_v
        self._window = config.pot_noise_window_samples
        self._hits_to_trip = config.pot_noise_hits
        self.reset()

    def reset(self) -> None:
        self._invalid_since_s: float | None = None
        self._v1 = self._v2 = 0.0
        self._chain = 0  # valid readings in a row, up to 2
        self._n = self._hits = 0

    def check(self, volts: float, valid: bool, now_s: float) -> Fault | None:
        if not valid:
            self._chain = 0
            if self._invalid_since_s is None:
                self._invalid_since_s = now_s
            if now_s - self._invalid_since_s >= self._debounce_s:
                return Fault.POT
            return None
        self._invalid_since_s = None
        v1 = self._v1
        self._v2, self._v1 = v1, volts
        if self._chain < 2:
            self._chain += 1
            return None
        d2 = volts - 2.0 * v1 + self._v2
        self._n += 1
        if d2 > self._step_v or d2 < -self._step_v:
            self._hits += 1
            if self._hits >= self._hits_to_trip:
                return Fault.POT
        if self._n >= self._window:
            self._n = self._hits = 0
        return None


class EncoderCheck:
    """Back-EMF plausibility of the encoder; the fast loop adds into `sum_emf_v`/`sum_abs_i_a`.

    Both rules use one window of fast-loop samples and the back-EMF speed
        w_emf = mean(V - R i) / Ke,   tol = resistance_tolerance * R * mean|i| / Ke,
    so that the true speed is at least w_min = |w_emf| - tol for a winding resistance off by up
    to `resistance_tolerance`.

    - Disconnected: the count did not move at all while |w_emf| > max(floor, tol).
    - Missing edges: the encoder speed along the back-EMF's direction,
          w_enc = sign(w_emf) * (count - count0) / (counts_per_rad * window),
      is below (1 - `encoder_shortfall_fraction`) * w_min while w_min > floor, in
      `encoder_shortfall_windows` windows in a row. The fraction covers what the model does not:
      Ke off with the magnet's temperature (about 10 %), the mean L di/dt over a window, PWM
      quantisation, the count's +-1 at the window edges (3 % at the 5 rad/s floor); measured
      on whole grasps, the encoder speed never falls more than 2 % short. So a quarter of the
      edges lost at speed is caught (the fault spec's 50 % within three windows), a tenth is not.
      Below the floor, or with a held rotor, nothing is compared: no edges are expected.
    """

    def __init__(self, config: DriveConfig) -> None:
        self._ticks = max(1, round(config.encoder_check_window_s * config.fast_loop_hz))
        self._inv_ke = 1.0 / config.back_emf_v_s_rad
        self._floor = config.encoder_min_speed_rad_s
        self._tol_r = config.resistance_tolerance * config.resistance_ohm
        self._keep = 1.0 - config.encoder_shortfall_fraction
        counts_per_rad = config.encoder_counts_per_rad or 1.0  # a pot drive never checks
        self._rad_s_per_count = config.fast_loop_hz / counts_per_rad  # x 1/samples
        self._windows_to_trip = config.encoder_shortfall_windows
        self.reset(0)

    def reset(self, count: int) -> None:
        self._restart(count)
        self._short_windows = 0

    def _restart(self, count: int) -> None:
        self.sum_emf_v = 0.0
        self.sum_abs_i_a = 0.0
        self.samples = 0
        self._count0 = count

    def add(self, emf_v: float, current_a: float) -> None:
        """One fast-loop sample: the back-EMF the terminal voltage leaves, and the current."""
        self.sum_emf_v += emf_v
        self.sum_abs_i_a += current_a if current_a >= 0.0 else -current_a
        self.samples += 1

    def check(self, count: int) -> Fault | None:
        """At estimator rate; evaluates once a whole window of fast-loop samples is in."""
        if self.samples < self._ticks:
            return None
        n = self.samples
        speed = self.sum_emf_v / n * self._inv_ke
        tol = self._tol_r * self.sum_abs_i_a / n * self._inv_ke
        moved = count - self._count0
        self._restart(count)
        magnitude = speed if speed >= 0.0 else -speed
        if not moved and magnitude > (self._floor if self._floor > tol else tol):
            return Fault.ENCODER
        slowest = magnitude - tol
        if slowest <= self._floor:
            self._short_windows = 0
            return None
        encoder = (moved if speed >= 0.0 else -moved) * self._rad_s_per_count / n
        if encoder >= self._keep * slowest:
            self._short_windows = 0
            return None
        self._short_windows += 1
        if self._short_windows >= self._windows_to_trip:
            return Fault.ENCODER
        return None

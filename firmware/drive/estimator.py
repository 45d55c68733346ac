"""Position and velocity of the motor shaft: a constant-velocity Kalman filter (filterpy).

Model (x = [theta, w], white acceleration of spectral density q, period T):

    x[k+1] = F x[k] + noise,   F = [[1, T], [0, 1]],   Q = q [[T^3/3, T^2/2], [T^2/2, T]]
    z[k]   = theta[k] + v,     R = sigma_z^2

The measurement is the pot angle (squeeze) or the decoder count (rollers), never a raw
difference. The model is time-invariant, so the filter's gain converges within a few hundred
steps. `kalman_gain = "steady"` builds the filterpy `KalmanFilter`, runs it to its steady-state
gain at boot and then applies that gain with plain floats (about 1 us per step instead of about
40 us for `predict()` + `update()`); `"full"` calls the filterpy filter every step. A missing
measurement (pot out of its valid band) runs the prediction only.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import functools
import math
from typing import Final

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from canbench.firmware.drive.config import DriveConfig
from canbench.firmware.runtime.hal.adc import AdcChannel
from canbench.firmware.runtime.hal.qdec import QuadratureDecoder

STEADY_GAIN_TOLERANCE: Final = 1e-12
STEADY_GAIN_MAX_STEPS: Final = 100_000


def make_kalman_filter(period_s: float, q_rad2_s3: float, noise_rad: float) -> KalmanFilter:
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1.0, period_s], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.Q = Q_continuous_white_noise(dim=2, dt=period_s, spectral_density=q_rad2_s3)
    kf.R = np.array([[noise_rad**2]])
    kf.P = np.diag([1.0, 1.0e4])  # nothing known at boot but a plausible speed range
    return kf


@functools.lru_cache(maxsize=64)
def steady_gain_of(period_s: float, q_rad2_s3: float, noise_rad: float) -> tuple[float, float]:
    """The steady gain of the filter with these parameters (a pure function of them, so the
    drives of one type and every reboot share one computation)."""
    return steady_state_gain(make_kalman_filter(period_s, q_rad2_s3, noise_rad))


def steady_state_gain(kf: KalmanFilter) -> tuple[float, float]:
    """Iterate predict/update (the covariance does not depend on the data) until K settles."""
    previous = (math.inf, math.inf)
    zero = np.zeros(1)
    for _ in range(STEADY_GAIN_MAX_STEPS):
        kf.predict()
        kf.update(zero)
        gain = (float(kf.K[0, 0]), float(kf.K[1, 0]))
        if abs(gain[0] - previous[0]) + abs(gain[1] - previous[1]) < STEADY_GAIN_TOLERANCE:
            return gain
        previous = gain
    raise ValueError("Kalman gain did not converge: check q and the measurement noise")


class ConstantVelocityKalman:
    def __init__(self, period_s: float, q_rad2_s3: float, noise_rad: float, full: bool) -> None:
        self._t = period_s
        self._k0, self._k1 = steady_gain_of(period_s, q_rad2_s3, noise_rad)
        self._kf = make_kalman_filter(period_s, q_rad2_s3, noise_rad) if full else None
        self.position_rad = 0.0
        self.speed_rad_s = 0.0
        self.initialised = False

    @property
    def gain(self) -> tuple[float, float]:
        return self._k0, self._k1

    def step(self, z_rad: float | None) -> None:
        """Advance one period with measurement z (None: no valid measurement this period)."""
        if not self.initialised:
            if z_rad is None:
                return
            self.position_rad, self.speed_rad_s, self.initialised = z_rad, 0.0, True
            if self._kf is not None:
                self._kf.x = np.array([[z_rad], [0.0]])
            return
        kf = self._kf
        if kf is not None:
            kf.predict()
            if z_rad is not None:
                kf.update(z_rad)
            self.position_rad, self.speed_rad_s = float(kf.x[0, 0]), float(kf.x[1, 0])
            return
        # x- = F x ; x = x- + K (z - H x-)
        position = self.position_rad + self._t * self.speed_rad_s
        if z_rad is None:
            self.position_rad = position
            return
        innovation = z_rad - position
        self.position_rad = position + self._k0 * innovation
        self.speed_rad_s += self._k1 * innovation


class PotAngleSensor:
    """Motor angle from the pot: psi = psi_0 + V/V_s * travel, theta = (psi - psi_open) / gear.

    psi_0 = (360 deg - travel)/2 is where the track starts. A reading outside the valid band
    (open wiper, dead band, mis-adjusted pot) is not a position: `read()` returns None for it.
    """

    def __init__(self, adc: AdcChannel, config: DriveConfig) -> None:
        travel = math.radians(config.pot_travel_deg)
        track_start = 0.5 * (2.0 * math.pi - travel)
        psi_open = math.radians(config.pot_open_angle_deg)
        sign = config.polarity / config.pot_gear_ratio
        self._adc = adc
        self._scale = sign * travel / config.pot_supply_v
        self._offset = sign * (track_start - psi_open)
        self._vmin = config.pot_valid_min_v
        self._vmax = config.pot_valid_max_v
        self.volts = 0.0

    def read(self) -> float | None:
        volts = self.volts = self._adc.read_volts()
        if volts < self._vmin or volts > self._vmax:
            return None
        return self._scale * volts + self._offset


class EncoderAngleSensor:
    """Motor angle from the x4 decoder count (unity gear between motor and encoder roller)."""

    def __init__(self, qdec: QuadratureDecoder, config: DriveConfig) -> None:
        self._qdec = qdec
        self._polarity = config.polarity
        self._rad_per_count = 1.0 / config.encoder_counts_per_rad
        self.count = 0

    def read(self) -> float:
        self.count = count = self._polarity * self._qdec.read()
        return count * self._rad_per_count

"""A backdrivable brushed DC torque motor driven by its terminal voltage.

Electrical and mechanical equations (SI, angles at the motor shaft, positive = the direction a
positive terminal voltage turns the rotor):

    L di/dt  = V - R i - Ke w
    J dw/dt  = tau_m - b w - tau_c sgn(w) + tau_ext,     tau_m = clamp(Kt i, +-tau_peak)
    d(theta)/dt = w

`tau_ext` is the external load torque reflected to the motor shaft by the caller (positive when
it pushes in the positive direction, so a load that resists motion is negative). The clamp at
`tau_peak` is the motor's rating / magnetic saturation; the current itself is not limited (the
servo amplifier that limits it belongs to the drive firmware, the plant takes volts).

Integration. The linear part is discretised exactly (zero-order hold on V and tau_ext), so the
step is stable and exact for any dt, also dt >> L/R:

    x = [i, w, theta],  x[k+1] = Phi x[k] + Gamma [V, tau_ext - tau_c sgn]^T,
    [Phi Gamma; 0 I] = expm([A B; 0 0] dt)

computed once per dt with scipy and cached as plain floats. Coulomb friction is a stiction
model: a stopped rotor stays stopped while |tau_m + tau_ext| <= tau_c; a moving rotor whose speed
would change sign within a step stops at zero instead (no chatter). While the torque clamp is
active the step splits into an exact current update at the start speed and an exact mechanical
update under the clamped torque (first-order accurate in the coupling).

Bridge off. An amplifier whose bridge is disabled drives no voltage: its terminals float, and
a winding current can only flow through the freewheeling (body) diodes back into the supply,
which clamps the terminal voltage at V_c = V_supply + 2 V_diode against the current:

    i > 0: V = -V_c,   i < 0: V = +V_c,   i = 0: no current while |Ke w| <= V_c

so a current decays to zero (and stays there), and braking happens only when the back-EMF
exceeds the clamp (then i_ss = (+-V_c - Ke w) / R is sustained). `couple_open` and `step_open`
are `couple` and `step` with that terminal; within a step where the current reaches zero it
stops there (the diodes block), integrated exactly in `couple_open`.

Two ways to use the model:
- standalone: `step(voltage_v, external_torque_nm, dt_s)` integrates everything above;
- coupled to a multibody engine that owns the rotor inertia and friction (the gripper): call
  `couple(voltage_v, speed_rad_s, dt_s)` for the step-averaged electromagnetic torque as an
  affine function of speed (`averaged_torque`), the current advanced over the step with it,
  then `set_mechanical_state(...)` with the speed and angle the engine computed.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from canbench.plant.motors.params import DcMotorParams


@dataclass
class DcMotorState:
    """Explicit motor state; `speed_rad_s == 0.0` exactly means the rotor is stuck (stiction)."""

    current_a: float = 0.0
    speed_rad_s: float = 0.0
    angle_rad: float = 0.0


class _Discretisation:
    def __init__(
        self,
        phi: tuple[tuple[float, ...], ...],
        gamma: tuple[tuple[float, ...], ...],
        current_decay: float,
        current_average: float,
        emf_torque_per_speed: float,
    ) -> None:
        self.phi = phi  # 3 x 3
        self.gamma = gamma  # 3 x 2
        self.current_decay = current_decay  # exp(-dt R / L)
        self.current_average = current_average  # g = (tau_e/dt) (1 - exp(-dt/tau_e))
        # c_e = Kt Ke (1 - g) / R, the speed slope of tau_avg
        self.emf_torque_per_speed = emf_torque_per_speed


def _sign(value: float) -> float:
    return (value > 0.0) - (value < 0.0)


class DcMotor:
    """One DC torque motor: parameters (frozen) plus an explicit `DcMotorState`."""

    def __init__(self, params: DcMotorParams, state: DcMotorState | None = None) -> None:
        self.params = params
        self.state = state if state is not None else DcMotorState()
        self._cache: dict[float, _Discretisation] = {}

    # -- read-outs -------------------------------------------------------------------------------
    @property
    def electromagnetic_torque_nm(self) -> float:
        """tau_m = clamp(Kt i, +-tau_peak): the torque the motor delivers to the mechanism."""
        peak = self.params.peak_torque_nm
        return min(peak, max(-peak, self.params.torque_constant_nm_a * self.state.current_a))

    # -- standalone integration ------------------------------------------------------------------
    def step(self, voltage_v: float, external_torque_nm: float, dt_s: float) -> DcMotorState:
        """Advance by dt_s with V and tau_ext held; updates and returns `self.state`."""
        p, s = self.params, self.state
        d = self._discretisation(dt_s)
        kt, peak, coulomb = p.torque_constant_nm_a, p.peak_torque_nm, p.coulomb_friction_nm
        if s.speed_rad_s == 0.0:
            # Stuck rotor: the current evolves with w = 0; it breaks free only if the torque
            # it would feel at the end of the step beats stiction.
            i_end = self._current_after(voltage_v, 0.0, d)
            drive = min(peak, max(-peak, kt * i_end)) + external_torque_nm
            if abs(drive) <= coulomb:
                s.current_a = i_end
                return s
            friction_sign = _sign(drive)
        else:
            friction_sign = _sign(s.speed_rad_s)
        load = external_torque_nm - coulomb * friction_sign
        if abs(kt * s.current_a) > peak:
            self._step_saturated(voltage_v, load, dt_s, d)
        else:
            x = (s.current_a, s.speed_rad_s, s.angle_rad)
            u = (voltage_v, load)
            nxt = [
                sum(row[j] * x[j] for j in range(3)) + g[0] * u[0] + g[1] * u[1]
                for row, g in zip(d.phi, d.gamma, strict=True)
            ]
            if abs(kt * nxt[0]) > peak:
                self._step_saturated(voltage_v, load, dt_s, d)
            else:
                s.current_a, s.speed_rad_s, s.angle_rad = nxt
        if s.speed_rad_s != 0.0 and _sign(s.speed_rad_s) != friction_sign:
            # Coulomb friction cannot reverse the motion: the rotor stopped during the step.
            s.speed_rad_s = 0.0
        return s

    def _step_saturated(
        self, voltage_v: float, load_nm: float, dt_s: float, d: _Discretisation
    ) -> None:
        # J dw/dt = tau_sat - b w + load, exact for constant tau_sat; current at the start speed.
        p, s = self.params, self.state
        i_end = self._current_after(voltage_v, s.speed_rad_s, d)
        i_mid = 0.5 * (s.current_a + i_end)
        torque = min(p.peak_torque_nm, max(-p.peak_torque_nm, p.torque_constant_nm_a * i_mid))
        w0, theta0 = s.speed_rad_s, s.angle_rad
        b, inertia = p.viscous_friction_nm_s_rad, p.rotor_inertia_kg_m2
        drive = torque + load_nm
        if b > 0.0:
            w_ss = drive / b
            decay = math.exp(-b * dt_s / inertia)
            w1 = w_ss + (w0 - w_ss) * decay
            theta1 = theta0 + w_ss * dt_s + (w0 - w_ss) * (1.0 - decay) * inertia / b
        else:
            w1 = w0 + drive / inertia * dt_s
            theta1 = theta0 + 0.5 * (w0 + w1) * dt_s
        s.current_a, s.speed_rad_s, s.angle_rad = i_end, w1, theta1

    # -- coupled use (the multibody engine owns J, b and tau_c) ------------------------------------
    def averaged_torque(
        self, voltage_v: float, speed_rad_s: float, dt_s: float
    ) -> tuple[float, float]:
        """The step-averaged electromagnetic torque as tau_avg = a - c_e w, returned as (a, c_e).

        With w held over the step, i(t) = i_ss + (i0 - i_ss) exp(-t/tau_e), i_ss = (V - Ke w)/R,
        so with g = (tau_e/dt)(1 - exp(-dt/tau_e)):
            tau_avg = Kt [V (1-g)/R + i0 g] - Kt Ke (1-g)/R * w.
        When |tau_avg| exceeds the peak the torque is the clamp and c_e = 0. Viscous and Coulomb
        friction are NOT included: the engine models them.
        """
        return self._averaged_torque(voltage_v, speed_rad_s, self._discretisation(dt_s))

    def couple(self, voltage_v: float, speed_rad_s: float, dt_s: float) -> tuple[float, float]:
        """One coupled step's motor side in one call: `averaged_torque(...)`, then the current
        advanced over the step with the same V and w held (the engine steps in between only
        with the torque, which does not depend on the new current), and the angle advanced
        at w: between two steps of a slower engine the shaft turns on at its last speed, as
        a sensor on it would see, until the engine sets the mechanical state again."""
        s = self.state
        d = self._cache.get(dt_s) or self._discretisation(dt_s)
        torque = self._averaged_torque(voltage_v, speed_rad_s, d)  # from the current before
        s.current_a = self._current_after(voltage_v, speed_rad_s, d)
        s.angle_rad += speed_rad_s * dt_s
        return torque

    def couple_open(self, clamp_v: float, speed_rad_s: float, dt_s: float) -> tuple[float, float]:
        """`couple` with the bridge off: the freewheeling diodes clamp the terminal at
        +-clamp_v against the current, and block once it is zero (module docstring)."""
        p, s = self.params, self.state
        emf = p.back_emf_v_s_rad * speed_rad_s
        i0 = s.current_a
        if i0 == 0.0 and -clamp_v <= emf <= clamp_v:
            s.angle_rad += speed_rad_s * dt_s  # open circuit: no current, no torque
            return 0.0, 0.0
        volts = -clamp_v if i0 > 0.0 or (i0 == 0.0 and emf < -clamp_v) else clamp_v
        i_ss = (volts - emf) / p.resistance_ohm
        if i_ss * volts < 0.0 or i0 == 0.0:
            return self.couple(volts, speed_rad_s, dt_s)  # sustained: the back-EMF drives it
        # the current decays toward i_ss of the other sign: it stops at zero at t0
        tau_e = p.electrical_time_constant_s
        t0_s = tau_e * math.log((i0 - i_ss) / -i_ss)
        if t0_s >= dt_s:
            return self.couple(volts, speed_rad_s, dt_s)
        # mean current over the step: the exponential up to t0, zero after
        charge = i_ss * t0_s + (i0 - i_ss) * tau_e * -math.expm1(-t0_s / tau_e)
        s.current_a = 0.0
        s.angle_rad += speed_rad_s * dt_s
        torque = p.torque_constant_nm_a * charge / dt_s
        peak = p.peak_torque_nm
        return min(peak, max(-peak, torque)), 0.0

    def step_open(self, clamp_v: float, external_torque_nm: float, dt_s: float) -> DcMotorState:
        """`step` with the bridge off (standalone use): the terminal voltage the diodes give
        for the step, and the current held at zero once it reaches it."""
        s = self.state
        emf = self.params.back_emf_v_s_rad * s.speed_rad_s
        i0 = s.current_a
        blocked = i0 == 0.0 and -clamp_v <= emf <= clamp_v
        if blocked:
            volts = emf  # open circuit: the terminal follows the back-EMF
        elif i0 > 0.0 or (i0 == 0.0 and emf < -clamp_v):
            volts = -clamp_v
        else:
            volts = clamp_v
        self.step(volts, external_torque_nm, dt_s)
        if blocked or (i0 != 0.0 and s.current_a * i0 < 0.0):
            s.current_a = 0.0
        return s

    def set_mechanical_state(self, speed_rad_s: float, angle_rad: float) -> None:
        self.state.speed_rad_s = speed_rad_s
        self.state.angle_rad = angle_rad

    # -- helpers ---------------------------------------------------------------------------------
    def _averaged_torque(
        self, voltage_v: float, speed_rad_s: float, d: _Discretisation
    ) -> tuple[float, float]:
        p = self.params
        g = d.current_average
        a = p.torque_constant_nm_a * (
            voltage_v * (1.0 - g) / p.resistance_ohm + self.state.current_a * g
        )
        c_e = d.emf_torque_per_speed
        torque = a - c_e * speed_rad_s
        if abs(torque) > p.peak_torque_nm:
            return math.copysign(p.peak_torque_nm, torque), 0.0
        return a, c_e

    def _current_after(self, voltage_v: float, speed_rad_s: float, d: _Discretisation) -> float:
        p = self.params
        i_ss = (voltage_v - p.back_emf_v_s_rad * speed_rad_s) / p.resistance_ohm
        return i_ss + (self.state.current_a - i_ss) * d.current_decay

    def _discretisation(self, dt_s: float) -> _Discretisation:
        cached = self._cache.get(dt_s)
        if cached is None:
            if not dt_s > 0.0:
                raise ValueError(f"motor step needs dt_s > 0, got {dt_s}")
            cached = self._cache[dt_s] = self._discretise(dt_s)
        return cached

    def _discretise(self, dt_s: float) -> _Discretisation:
        p = self.params
        r, ind, inertia = p.resistance_ohm, p.inductance_h, p.rotor_inertia_kg_m2
        # [A B; 0 0] for x = [i, w, theta], u = [V, tau]
        m = np.zeros((5, 5))
        m[0, 0], m[0, 1], m[0, 3] = -r / ind, -p.back_emf_v_s_rad / ind, 1.0 / ind
        m[1, 0], m[1, 1], m[1, 4] = (
            p.torque_constant_nm_a / inertia,
            -p.viscous_friction_nm_s_rad / inertia,
            1.0 / inertia,
        )
        m[2, 1] = 1.0
        e = expm(m * dt_s)
        tau_e = p.electrical_time_constant_s
        g = tau_e / dt_s * -math.expm1(-dt_s / tau_e)
        return _Discretisation(
            phi=tuple(tuple(float(v) for v in e[k, :3]) for k in range(3)),
            gamma=tuple(tuple(float(v) for v in e[k, 3:]) for k in range(3)),
            current_decay=math.exp(-dt_s / tau_e),
            current_average=g,
            emf_torque_per_speed=p.torque_constant_nm_a * p.back_emf_v_s_rad * (1.0 - g) / r,
        )

"""`GripperPlant`: the gripper as the bench sees it, terminal volts in, sensor pins out.

Inputs: the motors' terminal voltages, held until changed (positive squeeze closes, positive
roller voltage turns that finger's rollers inward): `set_motor_voltages(squeeze_v, left_v,
right_v)`, or one motor's at a time with `set_squeeze_v` / `set_left_v` / `set_right_v` (the
H-bridge pins a drive's HAL writes), and each bridge's enable line (`set_squeeze_bridge`, ...:
off, the motor's terminals float; on until told otherwise). Step: `step(dt_s)`. Outputs, for
the firmware HAL (sensor objects, each read per sample):
- `pot.wiper_voltage_v()`: squeeze potentiometer wiper; rises as the gripper closes;
- `left_encoder` / `right_encoder`: `edge_index()`, `ab_levels()` of the encoder on each upper
  roller; both count up for inward rotation;
- `squeeze_current`, `left_current`, `right_current`: `output_voltage_v()` of each motor's
  current-to-voltage sensor (mid-rail at zero current, rising with positive current).

Everything under `truth` is ground truth for tests, plots and bench summaries. Firmware must
never read it.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable
from typing import Final, TypeAlias

import numpy as np

from canbench.plant.gripper.config import GripperConfig, load_gripper_config
from canbench.plant.gripper.mechanics import ContactFlags, GripperMechanics
from canbench.plant.gripper.objects import ObjectSpec
from canbench.plant.sensors.current_sensor import CurrentSensor
from canbench.plant.sensors.encoder import QuadratureEncoder
from canbench.plant.sensors.potentiometer import Potentiometer

RngSource: TypeAlias = np.random.Generator | Callable[[str], np.random.Generator]
SENSOR_STREAMS: Final = (
    "gripper.pot",
    "gripper.left_encoder",
    "gripper.right_encoder",
    "gripper.squeeze_current",
    "gripper.left_current",
    "gripper.right_current",
)


class GripperTruth:
    """Ground-truth snapshot (never for firmware)."""

    def __init__(
        self,
        opening_width_m: float,
        squeeze_angle_rad: float,
        squeeze_speed_rad_s: float,
        left_roller_angle_rad: float,
        right_roller_angle_rad: float,
        left_roller_speed_rad_s: float,
        right_roller_speed_rad_s: float,
        squeeze_current_a: float,
        left_current_a: float,
        right_current_a: float,
        object_pose: tuple[float, float, float] | None,
        contacts: ContactFlags,
    ) -> None:
        self.opening_width_m = opening_width_m
        self.squeeze_angle_rad = squeeze_angle_rad  # motor angle, 0 fully open, positive closing
        self.squeeze_speed_rad_s = squeeze_speed_rad_s
        self.left_roller_angle_rad = left_roller_angle_rad  # motor angle, positive inward
        self.right_roller_angle_rad = right_roller_angle_rad
        self.left_roller_speed_rad_s = left_roller_speed_rad_s
        self.right_roller_speed_rad_s = right_roller_speed_rad_s
        self.squeeze_current_a = squeeze_current_a
        self.left_current_a = left_current_a
        self.right_current_a = right_current_a
        self.object_pose = object_pose  # (x_m, y_m, angle_rad)
        self.contacts = contacts


class GripperPlant:
    """The scrollic gripper: mechanism, motors and sensors, stepped by the bench."""

    def __init__(
        self,
        config: GripperConfig | None = None,
        obj: ObjectSpec | None = None,
        rng: RngSource | None = None,
    ) -> None:
        """rng: `kernel.rng` (called with the names in SENSOR_STREAMS) or one Generator, whose
        spawned children feed the sensors in that order. None: a fixed seed 0."""
        self.config = config if config is not None else load_gripper_config()
        self.mechanics = GripperMechanics(self.config, obj)
        streams = _streams(rng)
        c = self.config
        self.pot = Potentiometer(c.potentiometer, streams[0])
        self.left_encoder = QuadratureEncoder(c.encoder, streams[1])
        self.right_encoder = QuadratureEncoder(c.encoder, streams[2])
        self.squeeze_current = CurrentSensor(c.squeeze_current_sensor, streams[3])
        self.left_current = CurrentSensor(c.roller_current_sensor, streams[4])
        self.right_current = CurrentSensor(c.roller_current_sensor, streams[5])
        self._squeeze_v = self._left_v = self._right_v = 0.0
        self.time_s = 0.0
        self._update_sensors()

    def set_motor_voltages(self, squeeze_v: float, left_v: float, right_v: float) -> None:
        """Terminal voltages (V), held until the next call."""
        self.set_squeeze_v(squeeze_v)
        self.set_left_v(left_v)
        self.set_right_v(right_v)

    def set_squeeze_v(self, volts: float) -> None:
        self._squeeze_v = float(volts)

    def set_left_v(self, volts: float) -> None:
        self._left_v = float(volts)

    def set_right_v(self, volts: float) -> None:
        self._right_v = float(volts)

    def set_squeeze_bridge(self, enabled: bool) -> None:
        """The squeeze amplifier's bridge enable line (off: the terminals float)."""
        self.mechanics.squeeze_bridge_on = enabled

    def set_left_bridge(self, enabled: bool) -> None:
        self.mechanics.left_bridge_on = enabled

    def set_right_bridge(self, enabled: bool) -> None:
        self.mechanics.right_bridge_on = enabled

    def step(self, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"gripper plant step needs dt_s > 0, got {dt_s}")
        self.mechanics.step(dt_s, self._squeeze_v, self._left_v, self._right_v)
        self.time_s += dt_s
        self._update_sensors()

    def _update_sensors(self) -> None:
        m, g = self.mechanics, self.config.geometry
        self.pot.set_shaft_angle(g.pot_angle_rad(m.squeeze_motor.state.angle_rad))
        self.left_encoder.set_shaft_angle(m.left_motor.state.angle_rad)
        self.right_encoder.set_shaft_angle(m.right_motor.state.angle_rad)
        self.squeeze_current.set_current(m.squeeze_motor.state.current_a)
        self.left_current.set_current(m.left_motor.state.current_a)
        self.right_current.set_current(m.right_motor.state.current_a)

    @property
    def truth(self) -> GripperTruth:
        """Ground truth of the mechanism (tests, plots, summaries; never firmware)."""
        m = self.mechanics
        s, left, right = m.squeeze_motor.state, m.left_motor.state, m.right_motor.state
        return GripperTruth(
            opening_width_m=m.opening_width_m(),
            squeeze_angle_rad=s.angle_rad,
            squeeze_speed_rad_s=s.speed_rad_s,
            left_roller_angle_rad=left.angle_rad,
            right_roller_angle_rad=right.angle_rad,
            left_roller_speed_rad_s=left.speed_rad_s,
            right_roller_speed_rad_s=right.speed_rad_s,
            squeeze_current_a=s.current_a,
            left_current_a=left.current_a,
            right_current_a=right.current_a,
            object_pose=m.object_pose(),
            contacts=m.contact_flags(),
        )


def _streams(rng: RngSource | None) -> list[np.random.Generator]:
    if rng is None:
        rng = np.random.default_rng(0)
    if isinstance(rng, np.random.Generator):
        return list(rng.spawn(len(SENSOR_STREAMS)))
    return [rng(name) for name in SENSOR_STREAMS]

"""A bench to serve for the tests: one DD drive (the left roller) on its own wire, its motor
held by a stiff damped load, so a CANopen master in another process has a drive to enable.
`canbench serve serve_benches:DriveScenario` finds it through PYTHONPATH (the tests set it).
"""

from __future__ import annotations

from typing import Any

from canbench.firmware.drive.node import DrivePins, build_drive
from canbench.plant.can.wire import CanWire
from canbench.plant.gripper.config import load_gripper_config
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.motors.dc_motor import DcMotor
from canbench.plant.motors.params import load_motor_params
from canbench.plant.sensors.current_sensor import CurrentSensor
from canbench.plant.sensors.encoder import QuadratureEncoder
from canbench.tools.scenario import Scenario

PLANT_DT_S = 1e-4
BITRATE_BPS = 1_000_000
LOAD_STIFFNESS_NM_RAD = 50.0  # assumed: an object gripped firmly
LOAD_DAMPING_NM_S = 0.05  # assumed


class DriveScenario(Scenario):
    name = "serve-drive"
    description = "one DD drive (node 2) on a 1 Mbit/s wire, its motor on a stiff load"
    default_duration_s = 60.0

    def __init__(self, world: Any, params: Any) -> None:
        super().__init__(world, params)
        self.wire = world.wire("can0", BITRATE_BPS)
        cfg = load_gripper_config()
        self.motor = DcMotor(load_motor_params("roller"))
        self.sensor = CurrentSensor(cfg.roller_current_sensor, world.kernel.rng("rig.current"))
        self.encoder = QuadratureEncoder(cfg.encoder, world.kernel.rng("rig.encoder"))
        self.volts = 0.0
        pins = DrivePins(
            motor_volts=self._set_volts,
            current_sense_v=self.sensor.output_voltage_v,
            encoder_edges=self.encoder.edge_index,
        )
        self.mcu = build_drive(world, "left", pins)
        world.kernel.every(PLANT_DT_S, self._step, priority=PRIORITY_PLANT, name="rig")

    @property
    def primary_wire(self) -> CanWire:
        return self.wire

    def _set_volts(self, volts: float) -> None:
        self.volts = volts

    def _step(self) -> None:
        s = self.motor.state
        load_nm = -LOAD_STIFFNESS_NM_RAD * s.angle_rad - LOAD_DAMPING_NM_S * s.speed_rad_s
        self.motor.step(self.volts, load_nm, PLANT_DT_S)
        self.sensor.set_current(s.current_a)
        self.encoder.set_shaft_angle(s.angle_rad)

    def result(self) -> dict[str, Any]:
        return {"faults": self.mcu.app.faults, "current_a": round(self.motor.state.current_a, 4)}

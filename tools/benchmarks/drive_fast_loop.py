"""Cost of one DD drive's tasks in wall microseconds, per call, on this machine.

    python -m canbench.tools.benchmarks.drive_fast_loop [--instance left] [--calls 50000]

Boots one drive on a plant motor with its sensors (the same wiring as hil_tests/test_drive.py),
enables it at 20 % torque on a held rotor, lets the plant settle, then times with `timeit`:
the whole fast-loop tick (the plant's sensor noise draw inside the ADC read included), the
sensor-pin read alone (the plant's share), the estimator stage, the TPDO publish at SYNC and
the communication poll with an empty FIFO. The plant does not advance while a stage is timed.
"""

from __future__ import annotations

import argparse
import struct
import timeit

import can

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.drive.config import INSTANCES
from canbench.firmware.drive.node import DrivePins, build_drive
from canbench.plant.gripper.config import load_gripper_config
from canbench.plant.kernel import PRIORITY_PLANT
from canbench.plant.motors.dc_motor import DcMotor
from canbench.plant.motors.params import load_motor_params
from canbench.plant.sensors.current_sensor import CurrentSensor
from canbench.plant.sensors.encoder import QuadratureEncoder
from canbench.plant.sensors.potentiometer import Potentiometer
from canbench.plant.world import World

PLANT_DT_S = 1e-4
NODE_IDS = {"squeeze": 1, "left": 2, "right": 3}


def build(instance: str):
    world = World(0)
    cfg = load_gripper_config()
    squeeze = instance == "squeeze"
    motor = DcMotor(load_motor_params("squeeze" if squeeze else "roller"))
    rng = world.kernel.rng
    current = CurrentSensor(
        cfg.squeeze_current_sensor if squeeze else cfg.roller_current_sensor, rng("bm.current")
    )
    pot = Potentiometer(cfg.potentiometer, rng("bm.pot")) if squeeze else None
    encoder = None if squeeze else QuadratureEncoder(cfg.encoder, rng("bm.encoder"))
    volts = [0.0]

    def step() -> None:
        s = motor.state
        motor.step(volts[0], -50.0 * s.angle_rad - 0.05 * s.speed_rad_s, PLANT_DT_S)
        current.set_current(s.current_a)
        if pot is not None:
            pot.set_shaft_angle(cfg.geometry.pot_angle_rad(s.angle_rad))
        if encoder is not None:
            encoder.set_shaft_angle(s.angle_rad)

    step()
    pins = DrivePins(
        motor_volts=lambda v: volts.__setitem__(0, v),
        current_sense_v=current.output_voltage_v,
        pot_v=pot.wiper_voltage_v if pot else None,
        encoder_edges=encoder.edge_index if encoder else None,
    )
    mcu = build_drive(world, instance, pins)
    world.kernel.every(PLANT_DT_S, step, priority=PRIORITY_PLANT, name="plant")
    master = CanbenchBus("can0", world=world, bitrate=1_000_000, node_name="master")
    node = NODE_IDS[instance]
    world.kernel.run_for(0.01)
    master.send(can.Message(arbitration_id=0, data=[1, node], is_extended_id=False))
    for controlword in (0x06, 0x07, 0x0F):
        payload = struct.pack("<Hh", controlword, 200)
        master.send(can.Message(arbitration_id=0x200 + node, data=payload, is_extended_id=False))
        world.kernel.run_for(0.002)
        master.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        world.kernel.run_for(0.005)
    world.kernel.run_for(0.1)
    return world, mcu, master, current


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instance", choices=INSTANCES, default="left")
    parser.add_argument("--calls", type=int, default=50_000)
    args = parser.parse_args(argv)
    world, mcu, master, current = build(args.instance)
    app = mcu.app
    try:
        stages = {
            "fast tick (whole)": app.fast_tick,
            "  of it: current pin + ADC": app._adc_i.read_counts,
            "  of it: plant sensor noise draw": current.output_voltage_v,
            "estimator stage": app.estimate,
            "TPDO publish at SYNC": app.publish,
            "comm poll, empty FIFO": app.comm_tick,
        }
        print(f"drive {args.instance!r}, state {app.state.name}, {args.calls} calls each:")
        for label, fn in stages.items():
            us = min(timeit.repeat(fn, number=args.calls, repeat=3)) / args.calls * 1e6
            print(f"  {label:34s} {us:6.2f} us")
    finally:
        mcu.hold_in_reset()
        master.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

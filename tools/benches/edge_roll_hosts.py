"""The edge-roll bench's host-side nodes: the path driver (the base's wheels, through the CKBot
cluster) and the motion-capture system (h at a fixed rate, published after its latency)."""

from __future__ import annotations

import math

import can

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.ckbot.edge_steering import MOCAP_ID, mocap_payload
from canbench.plant.ckbot.edge_roll import EdgeRollParams, EdgeRollPlant, Leg, rectangle_legs
from canbench.plant.world import World
from canbench.tools.ckbot_cluster import Cluster

CHANNEL = "ckbot"
LEFT_ID, RIGHT_ID, ARM_ID = 1, 2, 3
DRIVER_PERIOD_S = 0.1
DRIVER_REFRESH_S = 1.0  # the driver repeats its speed commands (a lost frame costs 1 s at most)
DRIVER_START_S = 0.5  # after the modules' boot-up heartbeats
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


def legs_for_distance(params: EdgeRollParams, distance_m: float) -> list[Leg]:
    """Legs around the square until `distance_m`, the last one cut short."""
    lap = rectangle_legs(params.path, 1)
    lap_m = sum(leg.length_m for leg in lap)
    legs: list[Leg] = []
    remaining = distance_m
    for leg in rectangle_legs(params.path, math.ceil(distance_m / lap_m) + 1):
        if remaining <= 1e-9:
            break
        if leg.length_m <= remaining:
            legs.append(leg)
        else:
            legs.append(Leg(remaining, leg.yaw_change_rad * remaining / leg.length_m))
        remaining -= leg.length_m
    return legs


class PathDriver:
    """The host that drives the square: leg after leg, wheel speeds by time, via the cluster."""

    def __init__(self, world: World, params: EdgeRollParams, speed_m_s: float, distance_m: float):
        self.kernel = world.kernel
        self.bus = CanbenchBus(CHANNEL, world=world, node_name="driver")
        self.cluster = Cluster(self.bus)
        self.params = params
        self.speed_m_s = speed_m_s
        self.legs = legs_for_distance(params, distance_m)
        self.leg_index = -1
        self.leg_ends_s: list[float] = []
        self.started_at_s: float | None = None
        self.done = False
        self.last_sent_s = -math.inf
        self.commands_sent = 0
        self.task = self.kernel.every(DRIVER_PERIOD_S, self.step, name="driver")

    def step(self) -> None:
        self.cluster.poll()
        now = self.kernel.now_s
        if self.done:
            return
        if self.started_at_s is None:
            if now < DRIVER_START_S or not {LEFT_ID, RIGHT_ID} <= set(self.cluster.modules):
                return
            self.started_at_s = now
            t = now
            for leg in self.legs:
                t += leg.length_m / self.speed_m_s
                self.leg_ends_s.append(t)
        index = next((i for i, end in enumerate(self.leg_ends_s) if now < end), None)
        if index is None:
            self._send_speeds(0.0, 0.0)
            self.done = True
            return
        if index != self.leg_index or now - self.last_sent_s >= DRIVER_REFRESH_S:
            self.leg_index = index
            left, right = self.legs[index].wheel_speeds(self.params.base, self.speed_m_s)
            self._send_speeds(left, right)

    def _send_speeds(self, left_rad_s: float, right_rad_s: float) -> None:
        """M1 turns with the left wheel; M2 is mounted mirrored and turns the other way."""
        for node_id, rpm in (
            (LEFT_ID, left_rad_s * RAD_S_TO_RPM),
            (RIGHT_ID, -right_rad_s * RAD_S_TO_RPM),
        ):
            if node_id in self.cluster.modules:
                self.cluster.set_speed(node_id, rpm)
                self.commands_sent += 1
        self.last_sent_s = self.kernel.now_s

    def close(self) -> None:
        self.task.stop()
        self.bus.shutdown()


class MotionCapture:
    """Samples h at a fixed rate (with the plant's noise) and publishes it after its latency."""

    def __init__(self, world: World, plant: EdgeRollPlant, rate_hz: float, latency_s: float):
        self.kernel = world.kernel
        self.plant = plant
        self.latency_s = latency_s
        self.bus = CanbenchBus(CHANNEL, world=world, node_name="mocap")
        self.sequence = 0
        self.sequence_total = 0
        self.tx_failures = 0
        self.task = self.kernel.every(1.0 / rate_hz, self.sample, name="mocap")

    def sample(self) -> None:
        payload = mocap_payload(self.plant.measured_h_m(), self.sequence)
        self.sequence = (self.sequence + 1) & 0xFF
        self.sequence_total += 1
        msg = can.Message(arbitration_id=MOCAP_ID, data=payload, is_extended_id=False)
        self.kernel.call_later(self.latency_s, lambda: self._send(msg))

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except can.CanError:  # TX queue full: the sample is lost, and counted
            self.tx_failures += 1

    def close(self) -> None:
        self.task.stop()
        self.bus.shutdown()

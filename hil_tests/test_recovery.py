"""Nodes recover from bus-off, reset and brown-out and rejoin the bus without a bench restart.

Every fault goes through the fault API (`FaultInjector`), as `--fault` would apply it. Rejoining
means what a CANopen master watches for: the boot-up frame (0x700 + id, one byte 0x00) after a
reset, then heartbeats on 0x700 + id at the node's producer period; after bus-off the controller
waits 128 x 11 recessive bits, then the node's heartbeats simply continue.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.firmware.drive import node as drive_node
from canbench.plant.can.fault_confinement import RECOVERY_SEQUENCE_BITS, RECOVERY_SEQUENCES
from canbench.plant.world import World
from canbench.tools.benches import ckbot_modules as benches
from canbench.tools.benches import gripper
from canbench.tools.faults import FaultInjector

HEARTBEAT_BASE = 0x700
BOOT_UP = b"\x00"
FAULT_AT_S = 1.2371  # away from every heartbeat phase, so no frame is in flight at the fault


@dataclass
class Rejoiner:
    """A node on its own wire with a listener, and its heartbeat period."""

    world: World
    mcu: Any
    node_id: int
    heartbeat_period_s: float
    listener: CanbenchBus
    #: CiA 301 boot-up is one byte 0x00; CKBot's documented heartbeat layout adds its module
    #: type and error flags after the state byte, so only byte 0 is the boot-up there
    boot_up_exact: bool = True

    def is_boot_up(self, data: bytes) -> bool:
        return data == BOOT_UP if self.boot_up_exact else data[:1] == BOOT_UP

    def heartbeats(self, after_s: float = 0.0) -> list[tuple[float, bytes]]:
        frames = []
        while (msg := self.listener.recv(0)) is not None:
            if msg.arbitration_id == HEARTBEAT_BASE + self.node_id and msg.timestamp > after_s:
                frames.append((msg.timestamp, bytes(msg.data)))
        return frames

    def inject(self, spec: str) -> None:
        wire = self.listener.wire
        targets = {"wires": {wire.name: wire}, "nodes": {self.mcu.name: self.mcu}}
        FaultInjector(self.world.kernel, targets).inject(spec)

    def close(self) -> None:
        self.mcu.hold_in_reset()
        self.listener.shutdown()


def ckbot_servo() -> Rejoiner:
    from canbench.firmware.canopen.object_dictionary import ObjectDictionary
    from canbench.firmware.ckbot.module_app import eds_path
    from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params

    world = World(seed=2)
    listener = CanbenchBus("can0", world=world, bitrate=250_000, node_name="master")
    node = benches.servo_module_node(
        world, 4, ServoModule(load_servo_params(), world.kernel.rng("servo"))
    )
    period_s = int(ObjectDictionary(eds_path(), 4).get(0x1017)) / 1000.0  # producer time, ms
    return Rejoiner(world, node.mcu, 4, period_s, listener, boot_up_exact=False)


def gripper_drive(instance: str):
    def build() -> Rejoiner:
        from canbench.firmware.drive.config import load_drive_config

        config = load_drive_config(instance)
        world = World(seed=2)
        listener = CanbenchBus("can0", world=world, node_name="master")
        mcu = drive_node.build_drive(world, instance, drive_node.idle_pins(config))
        world.kernel.run_for(0.01)
        beats = [m for m in iter(lambda: listener.recv(0), None)]
        assert beats and beats[0].data == BOOT_UP  # it announced itself at power-on
        period_s = _measured_period(world, listener, config.node_id)
        return Rejoiner(world, mcu, config.node_id, period_s, listener)

    return build


def _measured_period(world: World, listener: CanbenchBus, node_id: int) -> float:
    world.kernel.run_for(0.5)
    stamps = [
        m.timestamp
        for m in iter(lambda: listener.recv(0), None)
        if m.arbitration_id == HEARTBEAT_BASE + node_id
    ]
    assert len(stamps) >= 3, "the drive sends no heartbeat"
    return (stamps[-1] - stamps[0]) / (len(stamps) - 1)


NODES = {
    "ckbot_servo": ckbot_servo,
    "drive_squeeze": gripper_drive("squeeze"),
    "drive_left": gripper_drive("left"),
}


@pytest.fixture(params=sorted(NODES))
def node(request):
    built = NODES[request.param]()
    yield built
    built.close()


def test_a_reset_node_sends_boot_up_then_heartbeats(node):
    node.world.kernel.run_until_ns(int(FAULT_AT_S * 1e9) - 1)
    node.heartbeats()
    node.inject(f"reset:{node.mcu.name}@{FAULT_AT_S}")
    node.world.kernel.run_for(3.5 * node.heartbeat_period_s + 0.01)
    frames = node.heartbeats(FAULT_AT_S)
    assert node.is_boot_up(frames[0][1])
    assert frames[0][0] == pytest.approx(FAULT_AT_S + node.mcu.boot_time_s, abs=1e-3)
    beats = [t for t, data in frames[1:] if not node.is_boot_up(data)]
    assert len(beats) >= 3  # heartbeats again, at the producer period
    gaps = [b - a for a, b in zip(beats, beats[1:], strict=False)]
    assert gaps == pytest.approx([node.heartbeat_period_s] * len(gaps), rel=0.02)
    assert node.mcu.boots == 2


def test_a_brown_out_node_rejoins_after_the_supply_returns(node):
    off_s = 0.3
    node.inject(f"brown-out:{node.mcu.name}@{FAULT_AT_S}:for={off_s}")
    node.world.kernel.run_until_ns(int(FAULT_AT_S * 1e9))
    node.heartbeats()
    node.world.kernel.run_for(off_s + 2.5 * node.heartbeat_period_s + 0.01)
    frames = node.heartbeats(FAULT_AT_S)
    assert node.is_boot_up(frames[0][1])
    assert frames[0][0] == pytest.approx(FAULT_AT_S + off_s + node.mcu.boot_time_s, abs=1e-3)
    assert len(frames) >= 3


def test_a_bus_off_node_recovers_and_its_heartbeats_continue(node):
    bitrate_bps = node.listener.wire.bitrate_bps
    recovery_s = RECOVERY_SEQUENCES * RECOVERY_SEQUENCE_BITS / bitrate_bps
    node.inject(f"bus-off:{node.mcu.name}@{FAULT_AT_S}")
    node.world.kernel.run_until_ns(int(FAULT_AT_S * 1e9))
    node.heartbeats()
    controller = node.mcu.can.controller
    assert controller.counters.bus_off
    node.world.kernel.run_for(recovery_s * 1.05)
    assert not controller.counters.bus_off  # 128 x 11 recessive bits later, error-active
    node.world.kernel.run_for(3 * node.heartbeat_period_s)
    frames = node.heartbeats(FAULT_AT_S)
    assert len(frames) >= 2 and not any(node.is_boot_up(d) for _, d in frames)  # no reboot
    assert node.mcu.boots == 1


def test_a_cut_cable_node_is_heard_again_once_reconnected(node):
    node.inject(f"disconnect:{node.mcu.name}@{FAULT_AT_S}:for={2 * node.heartbeat_period_s}")
    node.world.kernel.run_until_ns(int(FAULT_AT_S * 1e9))
    node.heartbeats()
    node.world.kernel.run_for(1.9 * node.heartbeat_period_s)
    assert node.heartbeats(FAULT_AT_S) == []
    node.world.kernel.run_for(2.2 * node.heartbeat_period_s)
    assert len(node.heartbeats(FAULT_AT_S)) >= 1


def test_the_supervisor_restarts_a_drive_that_rejoined_and_holds_the_grasp_in_fault():
    """What the supervisor does with a drive that reset mid-grasp: it sees the boot-up,
    configures the drive again by SDO and starts it (NMT start), but it keeps the gripper in
    FAULT, naming the drive, and does not re-enable its torque until the host asks again."""
    from canbench.busdrivers.registry import use_world
    from canbench.firmware.supervisor.grasp import Phase, Reason
    from canbench.plant.can.wire import WireEventKind

    world = World(seed=0)
    with use_world(world):
        bench = gripper.GripperScenario(world, {"object": "sphere", "pose": "inside"})
    left_id = 2  # firmware/drive/config.toml [left] node_id
    seen = []
    bench.primary_wire.add_tap(
        lambda e: (
            seen.append((e.end_ns / 1e9, e.sender, e.msg.arbitration_id, bytes(e.msg.data)))
            if e.kind is WireEventKind.FRAME
            else None
        )
    )
    reset_s = 2.0
    FaultInjector(world.kernel, bench.fault_targets()).inject(f"reset:drive_left@{reset_s}")
    try:
        world.kernel.run_until_ns(int(reset_s * 1e9))
        assert bench.host.firm_s
        world.kernel.run_for(0.5)
        after = [f for f in seen if f[0] > reset_s]
        boot = next(f for f in after if f[2] == HEARTBEAT_BASE + left_id)
        assert boot[3] == BOOT_UP
        sdo = [f for f in after if f[1] == "supervisor" and f[2] == 0x600 + left_id]
        assert sdo and sdo[0][0] > boot[0]  # reconfigured after its boot-up
        start = [f for f in after if f[1] == "supervisor" and f[2] == 0 and f[3] == b"\x01\x02"]
        assert start and start[0][0] - boot[0] < 0.05  # NMT start for node 2
        beats = [f[3] for f in after if f[2] == HEARTBEAT_BASE + left_id and f[0] > start[0][0]]
        assert beats and set(beats) == {b"\x05"}  # operational again
        status = bench.host.status
        assert Phase(status["Phase"]) is Phase.FAULT and status["FaultNode"] == left_id
        assert Reason(status["Reason"]) is Reason.HEARTBEAT_LOST
        assert abs(bench.plant.mechanics.left_motor.state.current_a) < 0.05  # not re-enabled
    finally:
        bench.close()

"""The cycle times a bench's DBC declares (Vector's `GenMsgCycleTime`, `GenMsgSendType`).

Every number comes from where the firmware or the bench takes it: the supervisor's bus contract
(`firmware/supervisor/config.toml`), the drives' and modules' EDS defaults (0x1017, 0x1800:02),
the CKBot firmware config, and the benches' declared parameter defaults. A bench run with other
parameters (`--set mocap_rate_hz=100`) has other periods than its DBC says; `canbench_checks`
takes those as overrides.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import canopen

from canbench.firmware.ckbot.config import load_firmware_params
from canbench.firmware.ckbot.module_app import eds_path as ckbot_eds_path
from canbench.firmware.drive.app import eds_path as drive_eds_path
from canbench.firmware.supervisor.config import load_supervisor_config

CYCLIC = "Cyclic"
CYCLIC_AND_SPONTANEOUS = "CyclicAndSpontan"  # periodic, and at once on a change
#: Vector's list, in its order: a DBC stores the index
SEND_TYPES = (
    CYCLIC, "Spontaneous", "CyclicIfActive", "SpontanWithDelay", CYCLIC_AND_SPONTANEOUS,
    "CyclicAndSpontanWithDelay", "SpontanWithRepetition", "CyclicIfActiveAndSpontanWD",
    "CyclicIfActiveFast", "CyclicWithRepeatOnDemand", "none",
)  # fmt: skip
HEARTBEAT_INDEX = 0x1017
TPDO_COMM_INDEX = 0x1800
TRANSMISSION_TYPE_SUB = 2


@dataclass(frozen=True)
class Cycle:
    period_s: float
    send_type: str = CYCLIC

    @property
    def period_ms(self) -> int:
        return round(self.period_s * 1000)


def _eds_default(path: object, index: int, sub: int | None = None) -> int:
    od = canopen.objectdictionary.import_od(str(path))
    entry = od[index] if sub is None else od[index][sub]
    return int(entry.default)


def _heartbeat_s(path: object) -> float:
    return _eds_default(path, HEARTBEAT_INDEX) / 1000.0


def gripper_cycles() -> dict[str, Cycle]:
    bus = load_supervisor_config().bus
    drives = ("DRIVE_SQUEEZE", "DRIVE_LEFT", "DRIVE_RIGHT")
    cycles = {"SYNC": Cycle(bus.sync_period_s)}
    for tpdo in (1, 2):
        every = _eds_default(drive_eds_path(), TPDO_COMM_INDEX + tpdo - 1, TRANSMISSION_TYPE_SUB)
        cycles |= {f"{d}_TPDO{tpdo}": Cycle(every * bus.sync_period_s) for d in drives}
    cycles |= {f"{d}_RPDO1": Cycle(bus.sync_period_s) for d in drives}
    status = Cycle(bus.status_period_s, CYCLIC_AND_SPONTANEOUS)
    cycles |= {"GripperStatus": status, "GripperTorques": status}
    config = load_supervisor_config()
    for node in (config.drives.squeeze_node, config.drives.left_node, config.drives.right_node):
        cycles[f"Heartbeat_{node}"] = Cycle(_heartbeat_s(drive_eds_path()))
    cycles[f"Heartbeat_{bus.node_id}"] = Cycle(bus.heartbeat_period_s)
    return cycles


def module_heartbeats(node_ids: tuple[int, ...]) -> dict[str, Cycle]:
    """The CKBot modules' heartbeats (their EDS's 0x1017): every CKBot bench has them."""
    period_s = _heartbeat_s(ckbot_eds_path())
    return {f"Heartbeat_{n}": Cycle(period_s) for n in node_ids}


def edge_roll_cycles() -> dict[str, Cycle]:
    from canbench.tools.benches.edge_roll import ARM_ID, EdgeRollScenario

    defaults = {p.name: p.default for p in EdgeRollScenario.parameters}
    steering_s = load_firmware_params().edge_steering.loop_period_s
    return {
        "MotionCapture": Cycle(1.0 / defaults["mocap_rate_hz"]),
        "SteeringState": Cycle(steering_s),
        f"CkbotCommand_{ARM_ID}": Cycle(steering_s),
    }


def demo_cycles() -> dict[str, Cycle]:
    from canbench.tools.scenarios.demo import DemoScenario

    rate_hz = {p.name: p.default for p in DemoScenario.parameters}["rate_hz"]
    return {"DemoSensor": Cycle(1.0 / rate_hz), "DemoEcho": Cycle(1.0 / rate_hz)}


def whole_arm_cycles(node_ids: tuple[int, ...]) -> dict[str, Cycle]:
    from canbench.tools.benches.whole_arm import WholeArmScenario
    from canbench.tools.benches.whole_arm_host import load_planner_params

    defaults = {p.name: p.default for p in WholeArmScenario.parameters}
    command = Cycle(1.0 / defaults["command_rate_hz"])
    status = Cycle(load_planner_params()[0].status_period_ms / 1000.0)
    cycles = {f"CkbotCommand_{n}": command for n in node_ids}
    return cycles | {f"CkbotStatus_{n}": status for n in node_ids}


#: bench -> the cycles of its own messages by name, given its CKBot node ids (their heartbeats
#: are `module_heartbeats`)
BENCH_CYCLES: dict[str, Callable[[tuple[int, ...]], dict[str, Cycle]]] = {
    "demo": lambda _: demo_cycles(),
    "gripper": lambda _: gripper_cycles(),
    "edge-roll": lambda _: edge_roll_cycles(),
    "whole-arm": whole_arm_cycles,
}

"""The fault matrix on the real gripper bench: each sensor fault, injected through the fault API
(`--fault sensor:...`), is detected by the drive that reads the sensor, reported by EMCY with
the fault's code and source byte, and never becomes a wild torque: the faulted axis' current
is brought to zero within the drive's fault reaction and stays within the motor's rating.

This is docs/FAULTS.md's sensor rows as a test; a row whose detection is not built yet is a
strict xfail naming what is missing, so it turns red (and must be promoted) once it lands.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from canbench.busdrivers.registry import use_world
from canbench.plant.can.fault_confinement import ErrorState
from canbench.plant.can.wire import WireEventKind
from canbench.plant.world import World
from canbench.tools.benches import gripper
from canbench.tools.faults import apply_faults

EMCY_BASE = 0x080
EMCY_SENSOR = 0x7300
EMCY_ENCODER = 0x7305
NODE_ID = {"squeeze": 1, "left": 2, "right": 3}  # firmware/drive/config.toml, the bus contract
SQUEEZE_AT_S = 0.6  # mid-approach: the squeeze axis is closing, the rollers are still off
ROLLER_AT_S = 1.35  # first contact with the outside sphere: the rollers draw it in, turning
WATCH_S = 0.5  # virtual seconds watched after the fault
SAFE_CURRENT_A = 0.05  # "no torque": below the current sensors' resolution of a few mA x 10
REACTION_BOUND_S = 0.05  # detection debounce + the 5 ms fault-reaction ramp, with margin
PEAK_CURRENT_A = {"squeeze": 7.0, "left": 6.25, "right": 6.25}  # the drives' over-current trips


@dataclass(frozen=True)
class Row:
    spec: str
    drive: str
    emcy_code: int
    source: int  # EMCY manufacturer byte 3 (firmware/drive/safety.py)

    @property
    def at_s(self) -> float:
        return SQUEEZE_AT_S if self.drive == "squeeze" else ROLLER_AT_S


ROWS = [
    Row("sensor:pot:open", "squeeze", EMCY_SENSOR, 1),
    Row("sensor:squeeze_current:stuck", "squeeze", EMCY_SENSOR, 3),
    Row("sensor:squeeze_current:saturated", "squeeze", EMCY_SENSOR, 4),
    Row("sensor:left_current:stuck", "left", EMCY_SENSOR, 3),
    Row("sensor:right_current:saturated:rail=low", "right", EMCY_SENSOR, 4),
    Row("sensor:left_encoder:disconnect", "left", EMCY_ENCODER, 2),
    Row("sensor:pot:noisy:sigma=0.3", "squeeze", EMCY_SENSOR, 1),
    Row("sensor:right_encoder:missing-edges:fraction=0.5", "right", EMCY_ENCODER, 2),
]


def motor_of(bench, drive):
    mechanics = bench.plant.mechanics
    return {
        "squeeze": mechanics.squeeze_motor,
        "left": mechanics.left_motor,
        "right": mechanics.right_motor,
    }[drive]


@pytest.mark.parametrize("row", ROWS, ids=lambda r: r.spec)
def test_a_sensor_fault_is_reported_by_its_drive_and_never_a_wild_torque(row):
    world = World(seed=0)
    with use_world(world):
        bench = gripper.GripperScenario(world, {"object": "sphere", "pose": "outside"})
    emcys = []
    node_id = NODE_ID[row.drive]

    def on_frame(event):
        if event.kind is WireEventKind.FRAME and event.msg.arbitration_id == EMCY_BASE + node_id:
            emcys.append((event.end_ns / 1e9, bytes(event.msg.data)))

    bench.primary_wire.add_tap(on_frame)
    apply_faults(bench, [f"{row.spec}@{row.at_s}"])
    motor = motor_of(bench, row.drive)
    currents = []
    try:
        world.kernel.run_until_ns(int(row.at_s * 1e9))
        assert emcys == [], "an EMCY before the fault"
        assert abs(motor.state.current_a) > SAFE_CURRENT_A, "the axis was not powered"
        end_ns = int((row.at_s + WATCH_S) * 1e9)
        while world.kernel.now_ns < end_ns:
            world.kernel.run_for(0.001)
            currents.append((world.kernel.now_s, motor.state.current_a))
        reports = [(t, d) for t, d in emcys if int.from_bytes(d[0:2], "little") == row.emcy_code]
        assert reports, f"no EMCY {row.emcy_code:#06x} from drive {row.drive}"
        reported_s, data = reports[0]
        assert data[3] == row.source
        assert max(abs(i) for _, i in currents) <= PEAK_CURRENT_A[row.drive]
        after = [abs(i) for t, i in currents if t > reported_s + REACTION_BOUND_S]
        assert after and max(after) < SAFE_CURRENT_A  # the faulted axis carries no torque
    finally:
        bench.close()


#: Heartbeat consumer time of the drives (0x1016: 150 ms, three 50 ms supervisor periods) and
#: the fault-reaction ramp (5 ms), with one control period of margin.
HEARTBEAT_LOSS_BOUND_S = 0.150 + 0.005 + 0.01
HOLD_AT_S = 2.0  # the inside sphere is held firm from about 1.5 s


@pytest.mark.parametrize(
    ("spec", "drives_safe"),
    [
        (f"babble:can0:id=0x000:from={HOLD_AT_S}", True),  # starves every frame, heartbeats too
        (f"disconnect:supervisor@{HOLD_AT_S}", True),
        (f"hold-reset:supervisor@{HOLD_AT_S}", True),
        # bus-off ends after 128 x 11 bits (2.8 ms at 500 kbit/s): no heartbeat is missed, the
        # grasp must survive it rather than trip a spurious safe state
        (f"bus-off:supervisor@{HOLD_AT_S}", False),
    ],
)
def test_a_silent_supervisor_takes_every_drive_to_zero_torque_within_three_heartbeats(
    spec, drives_safe
):
    world = World(seed=0)
    with use_world(world):
        bench = gripper.GripperScenario(world, {"object": "sphere", "pose": "inside"})
    apply_faults(bench, [spec])
    try:
        world.kernel.run_until_ns(int(HOLD_AT_S * 1e9))
        assert bench.host.firm_s, "no firm grasp to lose"
        assert abs(motor_of(bench, "squeeze").state.current_a) > 0.2  # squeezing
        world.kernel.run_for(HEARTBEAT_LOSS_BOUND_S)
        if drives_safe:
            for drive in NODE_ID:
                assert abs(motor_of(bench, drive).state.current_a) < SAFE_CURRENT_A, drive
        else:
            assert abs(motor_of(bench, "squeeze").state.current_a) > 0.2  # still holding
            assert not bench.supervisor.can.bus_off
    finally:
        bench.close()


CUT_FOR_S = 0.5


def test_a_cut_off_supervisor_goes_error_passive_then_sends_stale_frames_on_reconnect():
    """The cut cable row, with the ACK rule: on its stub of cable nobody acknowledges the
    supervisor, so it is error-passive after 16 attempts (TEC 128, ISO 11898-1 fault
    confinement: +8 per ACK error while error-active, none after) and keeps resending its
    frame. Reconnected, its first frames are the stale ones queued at the cut (SYNC, torque
    RPDOs); the drives, in FAULT since the heartbeat loss, stay at zero torque."""
    world = World(seed=0)
    with use_world(world):
        bench = gripper.GripperScenario(world, {"object": "sphere", "pose": "inside"})
    apply_faults(bench, [f"disconnect:supervisor@{HOLD_AT_S}:for={CUT_FOR_S}"])
    seen = []
    bench.primary_wire.add_tap(
        lambda e: (
            seen.append(e) if e.kind is WireEventKind.FRAME and e.sender == "supervisor" else None
        )
    )
    kernel = world.kernel
    cut_ns = int(HOLD_AT_S * 1e9)
    back_ns = cut_ns + int(CUT_FOR_S * 1e9)
    try:
        kernel.run_until_ns(cut_ns + 5_000_000)  # 16 attempts take about 1 ms at 1 Mbit/s
        counters = bench.supervisor.can.controller.counters
        assert counters.tec == 128 and counters.state is ErrorState.ERROR_PASSIVE
        kernel.run_until_ns(back_ns - 1)
        assert counters.tec == 128 and not [e for e in seen if e.end_ns > cut_ns + 1_000_000]
        kernel.run_until_ns(back_ns + 50_000_000)
        after = [e for e in seen if e.end_ns >= back_ns]
        assert after and after[0].queued_ns <= cut_ns + 1_000_000  # the frame it was resending
        stale = [e for e in after if e.queued_ns < back_ns]
        assert any(0x201 <= e.msg.arbitration_id <= 0x203 for e in stale)  # torque RPDOs
        for drive in NODE_ID:
            assert abs(motor_of(bench, drive).state.current_a) < SAFE_CURRENT_A, drive
        passive_ns, bus_off_ns = counters.time_in_states_ns(kernel.now_ns)
        assert passive_ns > CUT_FOR_S * 1e9 * 0.99 and bus_off_ns == 0
    finally:
        bench.close()

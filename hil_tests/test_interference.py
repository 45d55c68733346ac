"""Spoofing and interference on the gripper bench: CANopen has no authentication, so another
node can send on the supervisor's identifiers. The drives contain it (their own torque limit,
set at boot by the supervisor and fixed while enabled); the supervisor detects it and reports
the right reason: a second producer or an NMT command within 2 SYNC periods, a drive leaving
OPERATIONAL that only its heartbeat shows within the heartbeat consumer time."""

from __future__ import annotations

import math

import can
import pytest

from canbench.busdrivers.interface import CanbenchBus
from canbench.busdrivers.registry import use_world
from canbench.firmware.supervisor.grasp import Phase, Reason
from canbench.plant.world import World
from canbench.tools.benches import gripper
from canbench.tools.faults import apply_faults

SQUEEZE_NODE = 1
SYNC_PERIOD_S = 0.005  # firmware/supervisor/config.toml
HEARTBEAT_TIMEOUT_S = 0.15  # the supervisor's consumer time for a drive's heartbeat
ABORT_DEVICE_STATE = 0x08000022
MAX_TORQUE = 0x6072
INTERNAL_LIMIT = 0x0800  # CiA 402 statusword bit 11
SPOOF_RPDO = "spoof:can0:id=0x201:after=0x201:data=0F00E803"  # enable operation, +1000 per mille
NMT_STOP_ALL = "spoof:can0:id=0x000:after=0x080:data=0200:count=1"
WATCH_S = 0.6
SAMPLE_S = 0.0005  # the drive's fast tick


class Bench:
    """The gripper bench with a trace of the squeeze motor's torque (Kt i, the plant's truth)."""

    def __init__(self, faults=()) -> None:
        self.world = World(seed=0)
        with use_world(self.world):
            self.scenario = gripper.GripperScenario(self.world, {})
        self.kernel = self.world.kernel
        apply_faults(self.scenario, faults)
        self.torques: list[tuple[float, float]] = []
        self.speeds: list[tuple[float, float]] = []
        self.kernel.every(SAMPLE_S, self._sample, name="test-torque")
        self.spoofed_s: list[float] = []
        self.scenario.wire.add_tap(self._tap)

    def _sample(self) -> None:
        motor = self.scenario.plant.mechanics.squeeze_motor
        torque = motor.params.torque_constant_nm_a * motor.state.current_a
        self.torques.append((self.kernel.now_s, torque))
        self.speeds.append((self.kernel.now_s, motor.state.speed_rad_s))

    def _tap(self, event) -> None:
        if event.sender.startswith("spoofer") and event.frame is not None:
            self.spoofed_s.append(event.end_ns / 1e9)

    def run_until_firm(self) -> float:
        host = self.scenario.host
        assert self.kernel.run_until(lambda: bool(host.firm_s), timeout_s=5.0)
        return self.kernel.now_s

    def run_for(self, seconds: float) -> None:
        self.kernel.run_for(seconds)

    def inject(self, spec: str) -> None:
        apply_faults(self.scenario, [spec])

    def reported(self, reason: Reason) -> float:
        """When the host first heard a FAULT status with `reason`."""
        for at_s, status in self.scenario.host.status_log:
            if status["Phase"] == Phase.FAULT and status["Reason"] == reason:
                return at_s
        raise AssertionError(f"no FAULT {reason.name} status; last: {self.scenario.result()}")

    def drive_limit_nm(self) -> float:
        drive = self.scenario.drives["squeeze"].app
        return drive.device.od.get(MAX_TORQUE, 0) * drive.config.rated_torque_nm / 1000.0

    def limit_band_nm(self) -> float:
        """The drive's current limit acts on a measured current beyond the limit by this band
        (2 sigma of its sensor's noise), in torque."""
        config = self.scenario.drives["squeeze"].app.config
        band_a = config.current_limit_band_sigmas * config.current_noise_a
        return band_a * config.torque_constant_nm_a

    def one_tick_rise_nm(self, since_s: float) -> float:
        """The largest rise of the torque in one fast tick that no loop sampling the current
        can see coming: the back-EMF drop of the largest fall of the closing speed between two
        samples since `since_s`, Kt (1 - a) Ke dw / R, a = exp(-T R / L) (the plant's motor)."""
        p = self.scenario.plant.mechanics.squeeze_motor.params
        period_s = self.scenario.drives["squeeze"].app.config.fast_period_s
        settle = -math.expm1(-period_s * p.resistance_ohm / p.inductance_h)
        w = [speed for at_s, speed in self.speeds if at_s >= since_s]
        fall = max(a - b for a, b in zip(w, w[1:], strict=False))
        return p.torque_constant_nm_a * settle * p.back_emf_v_s_rad * fall / p.resistance_ohm

    def longest_excess_s(self, above_nm: float, since_s: float) -> float:
        """The longest run of consecutive torque samples above `above_nm` since `since_s`."""
        longest = 0.0
        start_s: float | None = None
        for at_s, torque in self.torques:
            if at_s >= since_s and torque > above_nm:
                start_s = at_s if start_s is None else start_s
                longest = max(longest, at_s - start_s + SAMPLE_S)
            else:
                start_s = None
        return longest

    def close(self) -> None:
        self.scenario.close()


@pytest.fixture
def bench():
    made: list[Bench] = []

    def make(faults=()):
        made.append(Bench(faults))
        return made[-1]

    yield make
    for b in made:
        b.close()


def test_the_supervisor_sets_each_drives_torque_limit_to_its_cap_at_boot(bench):
    b = bench()
    b.run_until_firm()
    config = b.scenario.supervisor_config.grasp
    od = {name: mcu.app.device.od for name, mcu in b.scenario.drives.items()}
    assert od["squeeze"].get(MAX_TORQUE, 0) == round(1000 * config.max_squeeze_nm / 1.4)
    assert od["left"].get(MAX_TORQUE, 0) == round(1000 * config.max_roller_nm / 0.6)
    assert od["right"].get(MAX_TORQUE, 0) == od["left"].get(MAX_TORQUE, 0)
    assert b.drive_limit_nm() == pytest.approx(config.max_squeeze_nm, abs=1e-3)


def test_a_spoofed_rpdo_is_reported_within_two_sync_periods_and_held_at_the_drives_limit(bench):
    b = bench()
    firm_s = b.run_until_firm()
    b.inject(SPOOF_RPDO)
    b.run_for(WATCH_S)
    first_spoof_s = b.spoofed_s[0]
    assert b.reported(Reason.FOREIGN_FRAME) - first_spoof_s <= 2 * SYNC_PERIOD_S
    result = b.scenario.result()
    assert result["fault_node"] == SQUEEZE_NODE
    # the spoofer asks for the rated 1.4 N m; the drive holds its own limit (0.40 N m) and says
    # so (statusword bit 11, internal limit active). The mean over the last 0.2 s sits at it
    # (the drive regulates the current it measures: the truth is within 1 %, its sensor's
    # noise). The true torque never passes the limit by more than the drive's limit band (its
    # sensor's noise) plus the one-tick rise of the largest back-EMF step: on the jump from the
    # firm grasp's 0.12 N m the contact compresses and the motor stops within ~10 ms, its speed
    # changing in the plant's 2 ms mechanism steps; once still, only the band
    limit_nm = b.drive_limit_nm()
    assert b.scenario.supervisor.app.master.drives[SQUEEZE_NODE].statusword & INTERNAL_LIMIT
    late = [t for at_s, t in b.torques if at_s > firm_s + WATCH_S - 0.2]
    assert sum(late) / len(late) == pytest.approx(limit_nm, rel=0.01)
    settled = [t for at_s, t in b.torques if at_s > firm_s + 0.1]
    assert max(settled) <= limit_nm + b.limit_band_nm()
    bound_nm = limit_nm + b.limit_band_nm() + b.one_tick_rise_nm(since_s=firm_s)
    assert max(t for _, t in b.torques) <= bound_nm
    # an excess beyond the band is taken out at the next tick that measures it: each lasts
    # until then, or until the next mechanism step (2 ms) that makes another (without the
    # foldback, one lasted 11.5 ms)
    assert b.longest_excess_s(limit_nm + b.limit_band_nm(), firm_s) <= 0.0025
    # every spoofed frame is counted (the last may still wait in the FIFO for the next cycle)
    counted = b.scenario.supervisor.app.guard.foreign_frames
    assert len(b.spoofed_s) - 1 <= counted <= len(b.spoofed_s)


def test_an_sdo_write_of_max_torque_is_refused_while_operation_enabled(bench):
    b = bench()
    b.run_until_firm()
    tool = CanbenchBus("can0", world=b.world, node_name="tool")
    try:
        # expedited download, 2 bytes: 0x6072 = 1000 per mille
        tool.send(can.Message(arbitration_id=0x601, data=bytes.fromhex("2B7260 00E8030000"
                                                                        .replace(" ", "")),
                              is_extended_id=False))  # fmt: skip
        b.run_for(0.01)
        answers = [m for m in iter(lambda: tool.recv(0), None) if m.arbitration_id == 0x581]
        assert answers, "no SDO answer"
        answer = answers[-1].data
        assert answer[0] == 0x80 and int.from_bytes(answer[4:8], "little") == ABORT_DEVICE_STATE
        assert b.drive_limit_nm() == pytest.approx(0.40, abs=1e-3)
        # a target torque of 1000 per mille by SDO is taken, and clamped to that limit
        tool.send(can.Message(arbitration_id=0x601, data=bytes.fromhex("2B716000E8030000"),
                              is_extended_id=False))  # fmt: skip
        start_s = b.kernel.now_s
        b.run_for(0.3)
        late = [t for at_s, t in b.torques if at_s > start_s + 0.1]
        assert max(late) <= 1.05 * b.drive_limit_nm()
    finally:
        tool.shutdown()


def test_an_nmt_stop_while_firm_is_reported_as_foreign_nmt_within_two_sync_periods(bench):
    b = bench()
    b.run_until_firm()
    b.inject(NMT_STOP_ALL)
    b.run_for(0.3)
    assert b.reported(Reason.FOREIGN_NMT) - b.spoofed_s[0] <= 2 * SYNC_PERIOD_S
    result = b.scenario.result()
    assert result["phase"] == "FAULT" and result["reason"] == "FOREIGN_NMT"
    # the drives stopped themselves (quick stop on leaving OPERATIONAL): no squeeze torque
    assert abs(b.torques[-1][1]) < 0.01


def test_an_nmt_stop_during_the_approach_is_not_reported_as_an_approach_timeout(bench):
    b = bench()
    host = b.scenario.host
    assert b.kernel.run_until(lambda: bool(host.grasp_sent_s), timeout_s=3.0)
    b.run_for(0.2)
    b.inject(NMT_STOP_ALL)
    b.run_for(3.0)
    result = b.scenario.result()
    assert (result["phase"], result["reason"]) == ("FAULT", "FOREIGN_NMT")


def test_a_drive_leaving_operational_seen_only_in_its_heartbeat_is_reported(bench):
    # the supervisor never receives the NMT frame (dropped for it alone); drive 2 does
    b = bench(["drop:can0:id=0x000:receivers=supervisor"])
    b.run_until_firm()
    b.inject("spoof:can0:id=0x000:after=0x080:data=0202:count=1")  # NMT stop, node 2
    b.run_for(0.3)
    assert b.scenario.supervisor.app.guard.foreign_frames == 0
    assert b.reported(Reason.DRIVE_NOT_OPERATIONAL) - b.spoofed_s[0] <= HEARTBEAT_TIMEOUT_S
    assert b.scenario.result()["fault_node"] == 2


def test_the_host_reports_a_stale_status_as_stale_not_as_the_last_phase(bench):
    b = bench()
    b.run_until_firm()
    assert b.scenario.result()["phase"] == "FIRM"
    b.inject("hold-reset:supervisor")
    b.run_for(0.3)
    result = b.scenario.result()
    assert result["phase"] == "STALE" and result["last_phase"] == "FIRM"
    assert result["status_age_s"] > 0.1

"""Figure 3 of Rosa & Okada as a table, and every one of its cells reached by the algorithm.

The algorithm is driven with synthetic joint positions (the squeeze angle and two roller
counts it would get from the drives' TPDOs): first an approach that classifies the grasp, then
a steady motion pattern; the test checks which cell the algorithm picks and what it does to
the torques. Physically hard states (slip, rollers outward while halted) are reachable this way.
"""

from __future__ import annotations

import pytest

from canbench.firmware.supervisor.config import load_supervisor_config
from canbench.firmware.supervisor.decision_table import (
    CELLS_BY_NAME,
    COLUMNS,
    DECISION_TABLE,
    ROWS,
    Action,
    GraspType,
    decide,
    state_of,
)
from canbench.firmware.supervisor.grasp import GraspAlgorithm, Phase, Reason
from canbench.firmware.supervisor.motion import DirectionDetector, GripperMotion, RollerMotion
from canbench.firmware.supervisor.touch import GraspClass

#: mid-range torques, so that no limit hides a cell's change in the few decisions a test makes
CONFIG = load_supervisor_config().with_changes(
    grasp={
        "tau_s0_nm": 0.10,
        "approach_max_nm": 0.20,
        "min_squeeze_nm": 0.01,
        "tau_l0_nm": 0.10,
        "tau_r0_nm": 0.10,
    }
)
PERIOD_S = CONFIG.bus.sync_period_s
D_TAU = CONFIG.grasp.d_tau_nm
#: synthetic rates, well clear of the detectors' thresholds
SQUEEZE_RATE_RAD_S = {GripperMotion.CLOSES: 3.0, GripperMotion.OPENS: -3.0, GripperMotion.HALTS: 0}
ROLLER_RATE_COUNTS_S = {RollerMotion.INWARD: 200.0, RollerMotion.OUTWARD: -200.0}
ROLLER_RATE_COUNTS_S[RollerMotion.STILL] = 0.0
SETTLE_S = 0.15  # longer than the motion window: the detectors see only the new pattern
#: the firm cell's confirmations, then the proof under the support torques
FIRM_S = (
    CONFIG.grasp.decision_period_s * (CONFIG.grasp.firm_confirm_steps + 1)
    + CONFIG.grasp.prove_s
    + 2 * PERIOD_S
)


class Joints:
    """Positions integrated from piecewise-constant rates, sampled once per SYNC period."""

    def __init__(self, algorithm: GraspAlgorithm) -> None:
        self.algorithm = algorithm
        self.t_s = 0.0
        self.squeeze_rad = 0.0
        self.left = 0.0
        self.right = 0.0
        self.command = algorithm.torques  # what the last step sent to the drives

    def run(self, seconds: float, squeeze_rad_s: float, left_s: float, right_s: float) -> None:
        for _ in range(round(seconds / PERIOD_S)):
            self.step(squeeze_rad_s, left_s, right_s)

    def run_until(self, done, max_s: float, *rates: float) -> None:
        for _ in range(round(max_s / PERIOD_S)):
            if done():
                return
            self.step(*rates)

    def step(self, squeeze_rad_s: float, left_s: float, right_s: float) -> None:
        self.t_s += PERIOD_S
        self.squeeze_rad += squeeze_rad_s * PERIOD_S
        self.left += left_s * PERIOD_S
        self.right += right_s * PERIOD_S
        self.command = self.algorithm.step(
            self.t_s, self.squeeze_rad, round(self.left), round(self.right)
        )


def algorithm() -> GraspAlgorithm:
    c = CONFIG
    alg = GraspAlgorithm(c.grasp, c.motion, c.mechanics, c.decision_every_cycles, PERIOD_S)
    alg.ready(0.0)
    return alg


def classified(grasp: GraspType) -> tuple[GraspAlgorithm, Joints]:
    """An algorithm that has just classified a grasp of the given type."""
    alg = algorithm()
    joints = Joints(alg)
    assert alg.start_grasp(joints.t_s)
    joints.run(0.3, 3.0, 0.0, 0.0)  # closing, rollers free and still
    touch = 200.0 if grasp is GraspType.SQUEEZING else -200.0  # inside / outside
    joints.run_until(lambda: alg.first_touch, 0.2, 0.5, touch, 0.0)  # first touch: left turns
    # squeezing: both sides touch and the gripper halts short; acquisitive: already classified
    joints.run_until(lambda: alg.phase is not Phase.APPROACH, 0.5, 0.0, 0.0, 0.0)
    assert alg.phase is Phase[grasp.name], alg.phase
    assert alg.classified_as is GraspClass[grasp.name]
    return alg, joints


# -- the table itself -------------------------------------------------------------------------
def test_every_state_has_exactly_one_cell():
    grasps, grippers = list(GraspType), list(GripperMotion)
    states = {(g, m, lr[0], lr[1]) for g in grasps for m in grippers for lr in COLUMNS}
    assert set(DECISION_TABLE) == states
    assert len(DECISION_TABLE) == 2 * 3 * 9
    assert len(CELLS_BY_NAME) == len(DECISION_TABLE)  # names unique


def test_cell_names_follow_the_papers_rows_and_columns():
    for (grasp, gripper, left, right), cell in DECISION_TABLE.items():
        assert cell.name == f"{grasp.name[0]}{ROWS[gripper]}-{COLUMNS[(left, right)]}"
        assert state_of(cell.name) == (grasp, gripper, left, right)
    with pytest.raises(KeyError):
        state_of("Z9-z")


def test_the_cells_the_paper_names():
    # 2-a: acquisitive, gripper opens, both rollers inward: the desired motion, no change
    assert decide(
        GraspType.ACQUISITIVE, GripperMotion.OPENS, RollerMotion.INWARD, RollerMotion.INWARD
    ).change == (0, 0, 0)
    # 3-a: acquisitive, gripper halts, both inward: lower tau_l, tau_r and tau_s
    cell = CELLS_BY_NAME["A3-a"]
    assert (cell.action, cell.change, cell.source) == (Action.CHANGE, (-1, -1, -1), "paper")
    # squeezing, halts, no rotation: the firm grasp
    assert CELLS_BY_NAME["S3-d"].action is Action.SUPPORT_AND_STOP


def test_cells_whose_torque_the_text_lost_are_marked_as_a_reading():
    # the acquisitive opening row names its torques by rotation sense with symbols the text
    # lost: one reading (clockwise raises tau_r) for all of them, each marked as a reading
    read = {n for n, c in CELLS_BY_NAME.items() if c.source == "paper (reading)"}
    assert {"A2-b", "A2-c", "A2-f", "A2-g", "A2-h", "A2-i"} <= read
    clockwise = ("A2-b", "A2-f", "A2-i")  # left inward or right outward, the other still/same
    assert all(CELLS_BY_NAME[n].change == (0, 0, 1) for n in clockwise)
    assert all(CELLS_BY_NAME[n].change == (0, 1, 0) for n in ("A2-c", "A2-g", "A2-h"))
    assert {c.source for c in CELLS_BY_NAME.values()} == {"paper", "paper (reading)", "assumed"}


def test_the_papers_impossible_states():
    impossible = {n for n, c in CELLS_BY_NAME.items() if c.action is Action.IMPOSSIBLE}
    # opening without rotation (both grasps), slip while squeezing-closing, and the
    # acquisitive halts the paper calls "not available"
    assert impossible == {"S2-d", "A2-d", "S1-f", "S1-g", "A3-e", "A3-f", "A3-g", "A3-h", "A3-i"}


def test_squeezing_opening_lowers_only_the_squeeze_torque():
    for (grasp, gripper, _left, _right), cell in DECISION_TABLE.items():
        opening = grasp is GraspType.SQUEEZING and gripper is GripperMotion.OPENS
        if opening and cell.action is Action.CHANGE:
            assert cell.change == (-1, 0, 0), cell.name


# -- the motion words the table is keyed by ---------------------------------------------------
def test_direction_detector_hysteresis_ignores_noise_below_enter():
    detector = DirectionDetector(16, enter_per_s=1.0, exit_per_s=0.5)
    t = 0.0
    for k in range(40):  # a slow creep at 0.7 /s: between exit and enter, never entered
        t += PERIOD_S
        assert detector.update(t, 0.7 * t + (0.001 if k % 2 else -0.001)) == 0
    for _ in range(20):  # faster than enter: +1
        t += PERIOD_S
        detector.update(t, detector.last_position + 2.0 * PERIOD_S)
    assert detector.direction == 1
    for _ in range(20):  # back to 0.7 /s: between the thresholds, stays +1 (hysteresis)
        t += PERIOD_S
        detector.update(t, detector.last_position + 0.7 * PERIOD_S)
    assert detector.direction == 1
    for _ in range(20):  # stopped: below exit, back to 0
        t += PERIOD_S
        detector.update(t, detector.last_position)
    assert detector.direction == 0


def test_stale_positions_make_the_directions_unknown():
    alg, joints = classified(GraspType.SQUEEZING)
    iterations = alg.iterations
    t = joints.t_s
    for k in range(1, 40):  # the drives stopped sending: no positions
        alg.step(t + k * PERIOD_S, None, None, None)
    assert alg.motion.gripper(t + 39 * PERIOD_S) is None
    assert alg.iterations <= iterations + 4  # no decisions on stale data


# -- every cell, reached through the algorithm ------------------------------------------------
@pytest.mark.parametrize("name", sorted(CELLS_BY_NAME))
def test_each_cell_is_reached_and_does_what_it_says(name):
    grasp, gripper, left, right = state_of(name)
    cell = CELLS_BY_NAME[name]
    alg, joints = classified(grasp)
    rates = (SQUEEZE_RATE_RAD_S[gripper], ROLLER_RATE_COUNTS_S[left], ROLLER_RATE_COUNTS_S[right])
    joints.run(SETTLE_S, *rates)
    if cell.action is Action.SUPPORT_AND_STOP:
        joints.run(FIRM_S, *rates)
        assert alg.phase is Phase.FIRM
        g = CONFIG.grasp
        assert alg.torques.squeeze_nm == pytest.approx(g.support_squeeze_nm)
        assert alg.torques.left_nm == alg.torques.right_nm == pytest.approx(g.support_roller_nm)
        return
    assert alg.last_cell is cell, (alg.last_cell, alg.motion.squeeze.rate_per_s)
    before, impossible_before, n = alg.torques, alg.impossible_states, alg.iterations
    while alg.iterations == n:  # up to the next decision
        joints.step(*rates)
    assert alg.last_cell is cell
    after = alg.torques
    change = (
        after.squeeze_nm - before.squeeze_nm,
        after.left_nm - before.left_nm,
        after.right_nm - before.right_nm,
    )
    if cell.action is Action.IMPOSSIBLE:
        assert change == (0.0, 0.0, 0.0)
        assert alg.impossible_states == impossible_before + 1
        return
    expected = tuple(steps * D_TAU for steps in cell.change)
    assert change == pytest.approx(expected, abs=1e-12), name


def test_acquisitive_no_rotation_raises_rollers_to_their_limit_then_holds_firm():
    alg, joints = classified(GraspType.ACQUISITIVE)
    g = CONFIG.grasp
    seen = []
    for _ in range(round(1.5 / PERIOD_S)):  # A3-d again and again: squeeze down, rollers up
        joints.step(0.0, 0.0, 0.0)
        seen.append(alg.torques)
        if alg.phase is not Phase.ACQUISITIVE:
            break
    assert max(t.left_nm for t in seen) == pytest.approx(g.max_roller_nm)
    assert min(t.squeeze_nm for t in seen) >= g.min_squeeze_nm
    # halted and still for far longer than held_confirm_steps, yet not judged held: nothing
    # was drawn in (no inward travel), the object may sit on the roller tips, where squeezing
    # pushes it out. Only rollers stalled at their limit show it held between the pairs.
    assert alg.cell_counts["A3-d"] > g.held_confirm_steps
    assert alg.grasp_type is GraspType.SQUEEZING
    assert alg.torques.left_nm == alg.torques.right_nm == pytest.approx(g.max_roller_nm)
    joints.run(FIRM_S, 0.0, 0.0, 0.0)
    assert alg.phase is Phase.FIRM


# -- the algorithm's other decisions ----------------------------------------------------------
def test_inward_first_touch_means_squeezing_grasp_with_inward_roller_torques():
    alg, _ = classified(GraspType.SQUEEZING)
    assert alg.first_touch[1] is RollerMotion.INWARD
    assert alg.torques.left_nm == CONFIG.grasp.tau_l0_nm
    assert alg.torques.right_nm == CONFIG.grasp.tau_r0_nm


def test_outward_first_touch_means_acquisitive_grasp():
    alg, _ = classified(GraspType.ACQUISITIVE)
    assert alg.first_touch[1] is RollerMotion.OUTWARD
    assert alg.torques.left_nm == CONFIG.grasp.tau_l0_nm


def firm() -> tuple[GraspAlgorithm, Joints]:
    """An algorithm that has just declared a squeezing grasp firm."""
    alg, joints = classified(GraspType.SQUEEZING)
    joints.run_until(lambda: alg.phase is Phase.FIRM, 1.0, 0.0, 0.0, 0.0)
    assert alg.phase is Phase.FIRM
    return alg, joints


def test_firm_only_after_the_support_torques_held_for_the_proof():
    alg, joints = classified(GraspType.SQUEEZING)
    g = CONFIG.grasp
    # the firm cell, then the support torques go on: not FIRM yet, the proof runs
    joints.run_until(lambda: alg.torques.squeeze_nm == g.support_squeeze_nm, 1.0, 0.0, 0.0, 0.0)
    assert alg.phase is Phase.SQUEEZING
    # under them the fingers close on: no FIRM
    joints.run_until(lambda: alg.proofs_failed, 0.9 * g.prove_s, 6.0, 0.0, 0.0)
    assert alg.phase is Phase.SQUEEZING and alg.proofs_failed == 1
    # the fingers go on closing to the stop: squeezed out, never FIRM
    joints.run_until(lambda: alg.phase is not Phase.SQUEEZING, 4.0, 6.0, 0.0, 0.0)
    assert alg.phase is Phase.FAILED and alg.reason is Reason.PUSHED_OUT
    assert alg.firm_at_s is None


@pytest.mark.parametrize(
    ("rates", "reason"),
    [
        ((2.0, 0.0, 0.0), Reason.DROPPED),  # the fingers close: nothing holds them apart
        ((-2.0, 0.0, 0.0), Reason.SLIPPED),  # pushed open: the object moves
        ((0.0, 0.0, -600.0), Reason.SLIPPED),  # a roller turns: the object slides through
    ],
)
def test_a_firm_grasp_is_watched_and_lost_with_its_reason(rates, reason):
    alg, joints = firm()
    joints.run_until(lambda: alg.phase is not Phase.FIRM, 0.5, *rates)
    assert alg.phase is Phase.LOST and alg.reason is reason
    assert alg.torques.squeeze_nm < 0  # releases: the hand opens
    assert alg.start_grasp(joints.t_s)  # and may grasp again when told


def test_a_firm_grasp_at_rest_stays_firm():
    alg, joints = firm()
    joints.run(1.0, 0.0, 0.0, 0.0)
    assert alg.phase is Phase.FIRM and alg.reason is Reason.NONE


@pytest.mark.parametrize(
    ("left", "right", "expected"),
    [
        (200.0, 0.0, GraspClass.SQUEEZING),
        (0.0, -200.0, GraspClass.ACQUISITIVE),
        # both turn in the same SYNC sample: the larger travel decides, not the side looked at
        # first
        (-150.0, 300.0, GraspClass.SQUEEZING),
        (150.0, -300.0, GraspClass.ACQUISITIVE),
    ],
)
def test_the_first_roller_over_the_threshold_classifies_by_magnitude(left, right, expected):
    alg = algorithm()
    joints = Joints(alg)
    alg.start_grasp(joints.t_s)
    joints.run(0.3, 3.0, 0.0, 0.0)
    joints.run_until(lambda: alg.touch.decided, 0.2, 0.5, left, right)
    joints.run_until(lambda: alg.phase is not Phase.APPROACH, 0.5, 0.0, 0.0, 0.0)
    assert alg.classified_as is expected


def test_no_roller_turning_before_the_halt_is_undetermined_and_squeezed():
    alg = algorithm()
    joints = Joints(alg)
    alg.start_grasp(joints.t_s)
    joints.run(0.3, 3.0, 0.0, 0.0)
    joints.run_until(lambda: alg.phase is not Phase.APPROACH, 0.5, 0.0, 0.0, 0.0)
    assert alg.phase is Phase.SQUEEZING
    assert alg.classified_as is GraspClass.UNDETERMINED
    assert alg.grasp_type is GraspType.SQUEEZING


def test_touched_then_closed_to_the_stop_is_pushed_out_not_no_object():
    alg = algorithm()
    joints = Joints(alg)
    alg.start_grasp(0.0)
    joints.run(0.3, 5.0, 0.0, 0.0)
    joints.run_until(lambda: alg.touch.decided, 0.2, 5.0, 200.0, 0.0)  # a roller turned
    joints.run_until(lambda: alg.phase is not Phase.APPROACH, 4.0, 5.0, 0.0, 0.0)
    assert alg.phase is Phase.FAILED and alg.reason is Reason.PUSHED_OUT


def test_closing_the_whole_stroke_means_no_object():
    alg = algorithm()
    joints = Joints(alg)
    alg.start_grasp(0.0)
    stroke_rad = (CONFIG.mechanics.full_opening_m - CONFIG.mechanics.closed_clearance_m) / (
        2 * CONFIG.mechanics.pinion_radius_m
    )
    joints.run(stroke_rad / 5.0 + 0.2, 5.0, 0.0, 0.0)
    assert alg.phase is Phase.FAILED and alg.reason is Reason.NO_OBJECT
    assert alg.torques.squeeze_nm < 0  # opens the hand again


def test_acquisitive_grasp_becomes_squeezing_once_drawn_in_and_held():
    alg, joints = classified(GraspType.ACQUISITIVE)
    g = CONFIG.grasp
    need_s = g.drawn_in_counts / 400.0
    joints.run(1.0, 3.0, 400.0, 400.0)  # closing on: room to open again, short of full width
    joints.run(need_s + 0.2, -3.0, 400.0, 400.0)  # opening while both rollers draw it in
    joints.run(0.3, 0.0, 400.0, 400.0)  # halted, both still turning inward (cell A3-a)
    # past drawn_in_counts, but turning rollers are no sign of a held object: they count
    # inward as well when they slip on a lightly touched object or spin free of a lost one,
    # and squeezing such an object (cell S1-a) pushes it out
    assert alg.phase is Phase.ACQUISITIVE
    # pinned between both roller pairs: the gripper halted, neither roller can turn
    joints.run_until(lambda: alg.phase is not Phase.ACQUISITIVE, 0.5, 0.0, 0.0, 0.0)
    assert alg.phase is Phase.SQUEEZING and alg.grasp_type is GraspType.SQUEEZING
    assert alg.classified_as is GraspClass.ACQUISITIVE
    # judged on the held_confirm_steps-th still decision: the ones before were A3-d
    assert alg.cell_counts.get("A3-d", 0) == g.held_confirm_steps - 1
    joints.run(FIRM_S, 0.0, 0.0, 0.0)
    assert alg.phase is Phase.FIRM  # the squeezing table's S3-d: support torques, stop


def test_a_roller_running_free_is_trimmed_to_a_slow_speed():
    # the paper: unloaded rollers turn "with a small and constant angular velocity"; under a
    # torque command they would race, so the command is trimmed above the speed limit
    alg, joints = classified(GraspType.ACQUISITIVE)
    g = CONFIG.grasp
    limit, gain = g.roller_speed_limit_counts_s, g.roller_speed_gain_nm_s_count
    joints.run(SETTLE_S, 0.0, 0.5 * limit, 0.0)
    assert joints.command == alg.torques  # below the limit: the table's torques
    fast = limit + 4000.0  # 20 counts a SYNC period more than the limit allows
    joints.step(0.0, fast, -fast)
    t = alg.torques
    assert 0.0 < joints.command.left_nm == pytest.approx(t.left_nm - gain * 4000.0)
    assert joints.command.right_nm == t.right_nm  # driven outward by the object: untouched
    assert joints.command.squeeze_nm == t.squeeze_nm
    joints.step(0.0, 10 * fast, 0.0)
    assert joints.command.left_nm == 0.0  # never an outward torque


def test_release_opens_then_idles():
    alg, joints = classified(GraspType.SQUEEZING)
    assert alg.release(joints.t_s)
    assert alg.phase is Phase.RELEASING and alg.torques.squeeze_nm < 0
    joints.run(CONFIG.grasp.release_timeout_s + 0.1, -3.0, 0.0, 0.0)
    assert alg.phase is Phase.IDLE and alg.torques.squeeze_nm == 0.0


def test_fault_zeroes_torques_and_blocks_a_new_grasp_until_cleared():
    alg, joints = classified(GraspType.SQUEEZING)
    alg.fault(joints.t_s, Reason.HEARTBEAT_LOST)
    assert (alg.torques.squeeze_nm, alg.torques.left_nm, alg.torques.right_nm) == (0, 0, 0)
    assert not alg.start_grasp(joints.t_s)
    assert alg.clear_fault(joints.t_s)
    assert alg.start_grasp(joints.t_s)

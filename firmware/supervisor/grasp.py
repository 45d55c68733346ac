"""The active-sensing grasp algorithm (Rosa & Okada 1998, section 2), as a state machine.

Inputs, once per SYNC cycle: the squeeze motor angle (from the pot, via the squeeze drive's
TPDO) and the two upper-roller encoder counts (via the roller drives' TPDOs). Output: the three
torques to command. Nothing else: no object pose, no contact sensing.

Phases:
- IDLE: no torque.
- APPROACH: the hand starts wide open; tau_s0 closes it slowly, rollers unpowered. The first
  roller that turns tells where the object is (`touch.FirstTouch`, the paper's rule on the
  SYNC samples): inward -> inside (squeezing grasp), outward -> outside (acquisitive grasp, at
  once). A grasp exists when the gripper has halted (for halt_confirm_s) before travelling its
  whole stroke; no roller turned by then: UNDETERMINED, reported, and judged by the squeezing
  table. Closing to the stop: NO_OBJECT if no roller ever turned, else PUSHED_OUT.
- SQUEEZING / ACQUISITIVE: apply the initial inward roller torques (squeezing also raises tau_s
  by d_tau), then every decision period look up figure 3 (`decision_table`) with the three
  directions and apply its torque change. An acquisitive grasp becomes a squeezing one once the
  object is held (`_held`): after both rollers travelled `drawn_in_counts` inward, the gripper
  halted with both rollers still for `held_confirm_steps` decisions in a row; or once both
  rollers stall at their torque limit.
- FIRM: the table said "support and stop" for `firm_confirm_steps` decisions in a row; the
  support torques go on (the paper's "support and stop") and the grasp must then stay firm
  for `prove_s` (`FirmWatch`: width plausible and steady, rollers still) before FIRM is
  declared; a grasp that moves under them is proven again from where it settled. In FIRM
  the same watch runs at every SYNC: a lapse is phase LOST with its reason (DROPPED,
  SLIPPED, WIDTH_IMPLAUSIBLE), and the hand opens.
- Logic outside figure 3, each with its reason (also listed in the bench summary,
  `OUTSIDE_THE_TABLE`): the approach speed loop and the roller speed limit make the paper's
  "small and constant velocity" of tau_s0 and of the initial roller torques hold on
  current-mode drives, which hold a torque, not a speed (an unloaded roller at tau_r0 races to
  ~60 000 counts/s); the acquisitive-to-squeezing switch applies the paper's own definition
  (an object mostly inside the workspace is a squeezing grasp) once the object is drawn in.
- RELEASING: rollers off, the squeeze opens the hand to full width, then IDLE.
- FAILED / LOST / FAULT: the hand opens, then torques zero, with a reason (no object, pushed
  out, timeout, dropped, a drive lost...). LOST and FAILED accept a new GRASP.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from enum import Enum, IntEnum
from typing import Final

from canbench.firmware.supervisor.config import GraspParams, MechanicsParams, MotionParams
from canbench.firmware.supervisor.decision_table import Action, Cell, GraspType, decide
from canbench.firmware.supervisor.firm_watch import FirmWatch, Lapse
from canbench.firmware.supervisor.motion import GripperMotion, MotionObserver, RollerMotion
from canbench.firmware.supervisor.roller_speed import RollerSpeedLimit
from canbench.firmware.supervisor.touch import FirstTouch, GraspClass


class Phase(IntEnum):
    """Also the values of GripperStatus.Phase in the DBC."""

    BOOT = 0
    IDLE = 1
    APPROACH = 2
    SQUEEZING = 3
    ACQUISITIVE = 4
    FIRM = 5
    RELEASING = 6
    FAILED = 7
    FAULT = 8
    LOST = 9  # was firm, is not any more (reason says how); the hand opens


class Reason(IntEnum):
    """Why the supervisor is where it is (GripperStatus.Reason in the DBC)."""

    NONE = 0
    HEARTBEAT_LOST = 1
    DRIVE_EMCY = 2
    NO_OBJECT = 3
    APPROACH_TIMEOUT = 4
    GRASP_TIMEOUT = 5
    ABORTED = 6
    DRIVE_CONFIG_FAILED = 7
    DRIVE_NOT_ENABLED = 8
    SENSOR_STALE = 9
    RELEASED = 10
    PUSHED_OUT = 11  # touched, then the fingers closed to the stop: the object went out
    SLIPPED = 12  # firm, then a roller turned or the width grew: the object moves
    DROPPED = 13  # firm, then the width shrank: nothing holds the fingers apart
    WIDTH_IMPLAUSIBLE = 14  # firm at a width no object can give (closed stop, full opening)
    # interference (bus_guard.py); 20 on, clear of the grasp's own reasons
    FOREIGN_FRAME = 20
    FOREIGN_NMT = 21
    DRIVE_NOT_OPERATIONAL = 22


class Side(Enum):
    LEFT = "left"
    RIGHT = "right"


class Torques:
    """The three torque targets of one decision: a value, equal to another with the same."""

    def __init__(
        self, squeeze_nm: float = 0.0, left_nm: float = 0.0, right_nm: float = 0.0
    ) -> None:
        self.squeeze_nm = squeeze_nm
        self.left_nm = left_nm
        self.right_nm = right_nm

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.squeeze_nm, self.left_nm, self.right_nm)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Torques) and self.as_tuple() == other.as_tuple()

    def __hash__(self) -> int:
        return hash(self.as_tuple())

    def __repr__(self) -> str:
        return "Torques(squeeze_nm={}, left_nm={}, right_nm={})".format(*self.as_tuple())


ZERO: Final = Torques()
_LAPSE_REASONS: Final = {
    Lapse.WIDTH_IMPLAUSIBLE: Reason.WIDTH_IMPLAUSIBLE,
    Lapse.DROPPED: Reason.DROPPED,
    Lapse.SLIPPED: Reason.SLIPPED,
}
#: logic outside figure 3 and why it is there (the bench puts this in its summary)
OUTSIDE_THE_TABLE: Final = {
    "approach speed loop": "tau_s = tau_s0 + k (v_approach - v): a current-mode drive holds a "
    "torque, not the paper's small constant closing velocity of tau_s0",
    "roller speed limit": "inward roller torque trimmed above a speed: the paper's initial "
    "roller torques turn an unloaded roller slowly, a current-mode drive would race it",
    "acquisitive to squeezing": "once drawn in and held (or stalled at the torque limit) the "
    "object is mostly inside the workspace, the paper's squeezing grasp",
    "firm proof and watch": "support torques held prove_s before FIRM, then width and rollers "
    "watched at every SYNC: FIRM must mean an object is held",
}


class GraspAlgorithm:
    """The grasp state machine; `step()` once per SYNC cycle with the fresh joint positions.

    `torques` are the algorithm's own (figure 3 changes them); `step()` returns the command for
    the drives: the same, with each roller's trimmed by its `RollerSpeedLimit`.
    """

    def __init__(
        self,
        grasp: GraspParams,
        motion: MotionParams,
        mechanics: MechanicsParams,
        decision_every: int,
        sample_period_s: float,
    ) -> None:
        self.p = grasp
        self.mechanics = mechanics
        self.decision_every = decision_every
        self.sample_period_s = sample_period_s
        self.motion = MotionObserver(motion, sample_period_s)
        limit, gain = grasp.roller_speed_limit_counts_s, grasp.roller_speed_gain_nm_s_count
        self.left_speed = RollerSpeedLimit(limit, gain)
        self.right_speed = RollerSpeedLimit(limit, gain)
        self.phase = Phase.BOOT
        self.reason = Reason.NONE
        self.grasp_type: GraspType | None = None  # the table the algorithm iterates
        self.classified_as = GraspClass.NONE  # the first classification of this grasp
        self.touch = FirstTouch(grasp.touch_counts)
        self.watch = FirmWatch(
            closed_limit_m=mechanics.closed_clearance_m + grasp.grasp_margin_m,
            open_limit_m=mechanics.full_opening_m - grasp.grasp_margin_m,
            width_tolerance_m=grasp.hold_width_tolerance_m,
            slip_counts=grasp.slip_counts,
        )
        self.proofs_failed = 0
        self.torques = ZERO
        self.width_m: float | None = None
        self.iterations = 0
        self.impossible_states = 0
        self.cell_counts: dict[str, int] = {}
        self.last_cell: Cell | None = None
        self.phase_since_s = 0.0
        self.grasp_started_s: float | None = None
        self.firm_at_s: float | None = None
        self._cycle = 0
        self._seen_closing = False
        self._closing_mean_rad_s = 0.0
        self._closing_samples = 0
        self.squeeze_touched = False  # the closing slowed down: the fingers met something
        self._halted_since_s: float | None = None
        self._firm_streak = 0
        self._held_streak = 0
        self._acquire_start: tuple[float, float] | None = None
        self._proving_since_s: float | None = None
        self._now_s = 0.0

    # -- commands -----------------------------------------------------------------------------
    def start_grasp(self, now_s: float) -> bool:
        """Begin a grasp from IDLE (or after a failure); False if a grasp is under way."""
        if self.phase not in (Phase.IDLE, Phase.FAILED, Phase.LOST, Phase.RELEASING):
            return False
        self.motion.reset()
        self.left_speed.reset()
        self.right_speed.reset()
        self.grasp_type = None
        self.classified_as = GraspClass.NONE
        self.touch.reset()
        self.watch.stop()
        self.proofs_failed = 0
        self._proving_since_s = None
        self.iterations = 0
        self.cell_counts = {}
        self.last_cell = None
        self.firm_at_s = None
        self.grasp_started_s = now_s
        self._seen_closing = False
        self._closing_mean_rad_s = 0.0
        self._closing_samples = 0
        self.squeeze_touched = False
        self._halted_since_s = None
        self._firm_streak = 0
        self._held_streak = 0
        self._acquire_start = None
        self.torques = Torques(self.p.tau_s0_nm, 0.0, 0.0)
        self._enter(Phase.APPROACH, Reason.NONE, now_s)
        return True

    def release(self, now_s: float, reason: Reason = Reason.RELEASED) -> bool:
        if self.phase in (Phase.BOOT, Phase.FAULT, Phase.IDLE):
            return False
        self.torques = Torques(self.p.open_squeeze_nm, 0.0, 0.0)
        self._enter(Phase.RELEASING, reason, now_s)
        return True

    def abort(self, now_s: float) -> None:
        """Torques off at once, wherever the gripper is."""
        self.torques = ZERO
        self._enter(Phase.IDLE, Reason.ABORTED, now_s)

    def fault(self, now_s: float, reason: Reason) -> None:
        """The app's safety reaction (a drive lost...): torques off, stay until reset."""
        self.torques = ZERO
        self._enter(Phase.FAULT, reason, now_s)

    def clear_fault(self, now_s: float) -> bool:
        if self.phase is not Phase.FAULT:
            return False
        self._enter(Phase.IDLE, Reason.NONE, now_s)
        return True

    def ready(self, now_s: float) -> None:
        """The drives are enabled: leave BOOT."""
        if self.phase is Phase.BOOT:
            self._enter(Phase.IDLE, Reason.NONE, now_s)

    # -- the cycle ----------------------------------------------------------------------------
    def step(
        self,
        now_s: float,
        squeeze_rad: float | None,
        left_counts: int | None,
        right_counts: int | None,
    ) -> Torques:
        """One SYNC cycle: update the directions, advance the phase, return the command."""
        self._now_s = now_s
        self._cycle += 1
        m = self.motion
        if squeeze_rad is not None:
            m.squeeze.update(now_s, squeeze_rad)
            self.width_m = self.mechanics.width_m(squeeze_rad)
        if left_counts is not None:
            m.left.update(now_s, left_counts)
            self.left_speed.update(now_s, left_counts)
        if right_counts is not None:
            m.right.update(now_s, right_counts)
            self.right_speed.update(now_s, right_counts)
        if self.phase is Phase.APPROACH:
            self.touch.update(left_counts, right_counts)
        handler = _PHASE_STEPS.get(self.phase)
        if handler is not None:
            handler(self, now_s)
        return self.command

    @property
    def command(self) -> Torques:
        """The torques for the drives: the algorithm's, rollers trimmed above the speed limit."""
        t = self.torques
        return Torques(
            t.squeeze_nm,
            self.left_speed.command_nm(t.left_nm),
            self.right_speed.command_nm(t.right_nm),
        )

    def _directions(self, now_s: float) -> tuple[GripperMotion, RollerMotion, RollerMotion] | None:
        m = self.motion
        g, left, right = m.gripper(now_s), m.left_roller(now_s), m.right_roller(now_s)
        if g is None or left is None or right is None:
            return None
        return g, left, right

    def _approach(self, now_s: float) -> None:
        p = self.p
        directions = self._directions(now_s)
        if directions is None or self.width_m is None:
            self._timeout(now_s, p.approach_timeout_s, Reason.APPROACH_TIMEOUT)
            return
        gripper, left, right = directions
        # tau = tau_s0 + k (v_approach - v): close slowly, at a near-constant speed
        speed = self.motion.squeeze.rate_per_s
        tau_s = _clamp(
            p.tau_s0_nm + p.approach_gain_nm_s_rad * (p.approach_speed_rad_s - speed),
            0.0,
            p.approach_max_nm,
        )
        self.torques = Torques(tau_s, 0.0, 0.0)
        if self.touch.direction < 0:
            self._classify(now_s)  # outside: draw it in before it is squeezed out
            return
        if gripper is GripperMotion.CLOSES:
            self._seen_closing = True
            self._watch_closing(speed)
        if self.width_m <= self._closed_limit_m:
            touched = self.touch.decided or self.squeeze_touched
            self._fail(now_s, Reason.PUSHED_OUT if touched else Reason.NO_OBJECT)
            return
        if gripper is GripperMotion.HALTS and self._seen_closing:
            if self._halted_since_s is None:
                self._halted_since_s = now_s
        else:
            self._halted_since_s = None
        since_s = self._halted_since_s
        if since_s is not None and now_s - since_s >= p.halt_confirm_s:
            self._classify(now_s)
            return
        self._timeout(now_s, p.approach_timeout_s, Reason.APPROACH_TIMEOUT)

    def _watch_closing(self, speed_rad_s: float) -> None:
        """Touch evidence from the squeeze alone: the closing speed fell well below its own
        running mean (an object pushed along the roller tips without turning them, at low
        friction). Not a classification, only the difference between NO_OBJECT and PUSHED_OUT.

            mean <- mean + (v - mean) * k,   touched when v < fraction * mean
        """
        p = self.p
        mean = self._closing_mean_rad_s
        self._closing_samples += 1
        settled = self._closing_samples * self.sample_period_s >= p.closing_settle_s
        if settled and speed_rad_s < p.touch_slowdown_fraction * mean:
            self.squeeze_touched = True
            return
        self._closing_mean_rad_s = mean + (speed_rad_s - mean) * p.closing_mean_weight

    @property
    def first_touch(self) -> tuple[Side | None, RollerMotion] | None:
        """The first roller that turned and which way (side None: both alike), if any."""
        touch = self.touch
        if not touch.direction:
            return None
        side = None if touch.side is None else Side(touch.side)
        return side, RollerMotion.INWARD if touch.direction > 0 else RollerMotion.OUTWARD

    def _classify(self, now_s: float) -> None:
        """A roller turned outward, or both sides touch and the gripper stopped short."""
        p = self.p
        if self.touch.direction >= 0:
            # inward first touch: inside. No roller turned at all (UNDETERMINED): the object
            # is held where the contact forces have no lever on the rollers; the squeezing
            # table finds out (inward roller torques draw it in, or nothing turns: firm)
            self.grasp_type = GraspType.SQUEEZING
            self.classified_as = (
                GraspClass.SQUEEZING if self.touch.direction > 0 else GraspClass.UNDETERMINED
            )
            self.torques = Torques(self.torques.squeeze_nm + p.d_tau_nm, p.tau_l0_nm, p.tau_r0_nm)
            self._enter(Phase.SQUEEZING, Reason.NONE, now_s)
        else:
            self.grasp_type = GraspType.ACQUISITIVE
            self.classified_as = GraspClass.ACQUISITIVE
            self.torques = Torques(self.torques.squeeze_nm, p.tau_l0_nm, p.tau_r0_nm)
            self._acquire_start = (self.motion.left.last_position, self.motion.right.last_position)
            self._enter(Phase.ACQUISITIVE, Reason.NONE, now_s)

    def _iterate(self, now_s: float) -> None:
        """One pass of figure 3 every decision period."""
        if self._timeout(now_s, self.p.grasp_timeout_s, Reason.GRASP_TIMEOUT, since_start=True):
            return
        if self.width_m is not None and self.width_m <= self._closed_limit_m:
            self._fail(now_s, Reason.PUSHED_OUT)  # it was touched, now the hand closed on nothing
            return
        if self._proving_since_s is not None:
            self._prove(now_s)
            return
        if self._cycle % self.decision_every:
            return
        directions = self._directions(now_s)
        if directions is None:
            return
        gripper, left, right = directions
        assert self.grasp_type is not None  # set by _classify before the first iteration
        if self.phase is Phase.ACQUISITIVE and (
            self._held(gripper, left, right) or self._rollers_stalled(left, right)
        ):
            self.grasp_type = GraspType.SQUEEZING
            self._enter(Phase.SQUEEZING, Reason.NONE, now_s)
        cell = decide(self.grasp_type, gripper, left, right)
        self.iterations += 1
        self.last_cell = cell
        self.cell_counts[cell.name] = self.cell_counts.get(cell.name, 0) + 1
        if cell.action is Action.IMPOSSIBLE:
            self.impossible_states += 1
            self._firm_streak = 0
            return
        if cell.action is Action.SUPPORT_AND_STOP:
            self._firm_streak += 1
            if self._firm_streak >= self.p.firm_confirm_steps:
                self._start_proof(now_s)
            return
        self._firm_streak = 0
        self._apply(cell)

    def _held(self, gripper: GripperMotion, left: RollerMotion, right: RollerMotion) -> bool:
        """The acquisitive grasp holds the object: judge it from here as a squeezing grasp.

        Inward travel alone is no evidence: a roller slipping on a lightly touched object (or
        spinning free once the contact is lost) counts inward without drawing anything in, and
        squeezing such an object pushes it out (cell S1-a). An object drawn in between both
        roller pairs is pinned: each finger's two rollers turn opposite ways, so neither can
        turn, and the fingers cannot close on it. So: after `drawn_in_counts` of inward travel,
        the gripper halted and both rollers still for `held_confirm_steps` decisions in a row.
        """
        still = left is RollerMotion.STILL and right is RollerMotion.STILL
        resting = gripper is GripperMotion.HALTS and still
        self._held_streak = self._held_streak + 1 if resting and self._drawn_in() else 0
        return self._held_streak >= self.p.held_confirm_steps

    def _drawn_in(self) -> bool:
        """Both rollers turned inward by `drawn_in_counts` since the acquisitive grasp began."""
        start = self._acquire_start
        if start is None:
            return False
        m = self.motion
        need = self.p.drawn_in_counts
        return m.left.last_position - start[0] >= need and m.right.last_position - start[1] >= need

    def _rollers_stalled(self, left: RollerMotion, right: RollerMotion) -> bool:
        """Both rollers still at their torque limit: they cannot draw the object any further,
        it is held between the roller pairs; from here it is judged as a squeezing grasp."""
        limit = self.p.max_roller_nm
        t = self.torques
        return (
            left is RollerMotion.STILL
            and right is RollerMotion.STILL
            and t.left_nm >= limit
            and t.right_nm >= limit
        )

    def _apply(self, cell: Cell) -> None:
        p, t = self.p, self.torques
        d = p.d_tau_nm
        self.torques = Torques(
            _clamp(t.squeeze_nm + cell.d_squeeze * d, p.min_squeeze_nm, p.max_squeeze_nm),
            _clamp(t.left_nm + cell.d_left * d, 0.0, p.max_roller_nm),
            _clamp(t.right_nm + cell.d_right * d, 0.0, p.max_roller_nm),
        )

    def _positions(self) -> tuple[float, int, int] | None:
        """Width and both roller counts as last sampled (None before the first pot sample)."""
        if self.width_m is None:
            return None
        m = self.motion
        return self.width_m, int(m.left.last_position), int(m.right.last_position)

    def _start_proof(self, now_s: float) -> None:
        """The table says firm: put the support torques on and watch before saying so."""
        positions = self._positions()
        if positions is None:
            return
        p = self.p
        self.torques = Torques(p.support_squeeze_nm, p.support_roller_nm, p.support_roller_nm)
        self.watch.start(*positions)
        self._proving_since_s = now_s

    def _prove(self, now_s: float) -> None:
        """At every SYNC of the proof: a lapse restarts it; prove_s at rest is FIRM."""
        since_s = self._proving_since_s
        positions = self._positions()
        if since_s is None or positions is None:
            return
        if self.watch.check(*positions) is not None:
            # it moved under the support torques: not firm yet. The table has said "support
            # and stop", so the support torques stay; the proof starts again from here. An
            # object on its way out closes the hand to the stop (PUSHED_OUT) or runs into
            # the grasp timeout; one that settles is proven at rest
            self.proofs_failed += 1
            self.watch.start(*positions)
            self._proving_since_s = now_s
            return
        if now_s - since_s >= self.p.prove_s:
            self._proving_since_s = None
            self.firm_at_s = now_s
            self._enter(Phase.FIRM, Reason.NONE, now_s)

    def _watch_firm(self, now_s: float) -> None:
        """FIRM, at every SYNC: still as firm as when declared? Else LOST, and open."""
        positions = self._positions()
        if positions is None:
            return
        lapse = self.watch.check(*positions)
        if lapse is not None:
            self.watch.stop()
            self.torques = Torques(self.p.open_squeeze_nm, 0.0, 0.0)
            self._enter(Phase.LOST, _LAPSE_REASONS[lapse], now_s)

    def _releasing(self, now_s: float) -> None:
        p = self.p
        opened = (
            self.width_m is not None
            and self.width_m >= self.mechanics.full_opening_m - p.release_open_margin_m
        )
        if opened or now_s - self.phase_since_s >= p.release_timeout_s:
            self.torques = ZERO
            self._enter(Phase.IDLE, self.reason, now_s)

    # -- helpers ------------------------------------------------------------------------------
    @property
    def _closed_limit_m(self) -> float:
        """A width at or below this is the closed stop: nothing between the fingers."""
        return self.mechanics.closed_clearance_m + self.p.grasp_margin_m

    def _fail(self, now_s: float, reason: Reason) -> None:
        """A grasp that cannot be: open the hand again and say why."""
        self.torques = Torques(self.p.open_squeeze_nm, 0.0, 0.0)
        self._enter(Phase.FAILED, reason, now_s)

    def _failed(self, now_s: float) -> None:
        p = self.p
        if (
            self.width_m is not None
            and (self.width_m >= self.mechanics.full_opening_m - p.release_open_margin_m)
            or now_s - self.phase_since_s >= p.release_timeout_s
        ):
            self.torques = ZERO

    def _timeout(
        self, now_s: float, limit_s: float, reason: Reason, since_start: bool = False
    ) -> bool:
        origin = self.grasp_started_s if since_start else self.phase_since_s
        if origin is not None and now_s - origin >= limit_s:
            self._fail(now_s, reason)
            return True
        return False

    def _enter(self, phase: Phase, reason: Reason, now_s: float) -> None:
        self.phase = phase
        self.reason = reason
        self.phase_since_s = now_s


def _clamp(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


_PHASE_STEPS: Final = {
    Phase.APPROACH: GraspAlgorithm._approach,
    Phase.SQUEEZING: GraspAlgorithm._iterate,
    Phase.ACQUISITIVE: GraspAlgorithm._iterate,
    Phase.FIRM: GraspAlgorithm._watch_firm,
    Phase.RELEASING: GraspAlgorithm._releasing,
    Phase.FAILED: GraspAlgorithm._failed,
    Phase.LOST: GraspAlgorithm._failed,
}

"""Figure 3 of Rosa & Okada (1998) held as a table: what to do next, for every grasp state.

A state is (grasp type, gripper motion, left roller motion, right roller motion); the answer
is a torque change in units of the fixed step d_tau for (tau_s, tau_l, tau_r), or "support and
stop" (a firm grasp: force/form closure), or "impossible" (a state the paper rules out: the
algorithm then changes nothing and counts it).

Cell names follow the paper's own "2-a" / "3-a": the row is the gripper motion (1 closes,
2 opens, 3 halts), the letter the roller motion, prefixed S (squeezing) or A (acquisitive):

    a  both inward                 f  left inward, right outward  (both upper rollers clockwise)
    b  left inward, right still    g  left outward, right inward  (both counter-clockwise)
    c  left still, right inward    h  left outward, right still
    d  both still                  i  left still, right outward
    e  both outward

Rotation sense: seen with +x right and +y up, the left upper roller turns clockwise when it
turns inward, the right one counter-clockwise (plant/gripper/mechanics.py). So "clockwise" is
left inward or right outward.

The reading (section 2.4 of the seed text, /work/shared/seeds/002_2185ea4c90c42096.txt). The
acquisitive rules for a gripper that opens name the torque to raise by a symbol the text lost:
"When both rollers have the same rotation, [tau] must increase if the rotation is clockwise,
and [tau] must increase if the rotation is counterclockwise. When one of the rollers have a
clockwise motion while the other remains without rotation, [tau] might increase. Similarly,
when one of the rollers have a counterclockwise motion while the other remains without
rotation, [tau] must increase." The rule is keyed by the rotation sense, not by which side is
still (a "raise the still side" reading is not in the text: for h and i it would raise the
other torque than the sense does). The seed cannot settle which symbol stood where; this table
keeps one reading for all of them: clockwise -> raise tau_r, counter-clockwise -> raise tau_l
(the right roller is the one forced outward or lagging when the pair turns clockwise). Every
cell that depends on it (A2-b, c, f, g, h, i) is marked "paper (reading)", and the acquisitive
closing cells, on which the paper is silent ("assumed"), follow the same reading.

Where the paper's text is silent (acquisitive grasp while the gripper closes) the cells are
marked "assumed" and follow the paper's other acquisitive rules; `SOURCE` says which is which.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Final

from canbench.firmware.supervisor.motion import GripperMotion, RollerMotion


class GraspType(Enum):
    SQUEEZING = "squeezing"  # object mostly inside the workspace
    ACQUISITIVE = "acquisitive"  # object mostly outside: to be drawn in


class Action(Enum):
    CHANGE = "change"  # apply (d_s, d_l, d_r) steps
    SUPPORT_AND_STOP = "support and stop"  # firm grasp
    IMPOSSIBLE = "impossible"  # ruled out by the paper


@dataclass(frozen=True)
class Cell:
    name: str
    action: Action
    d_squeeze: int  # steps of d_tau on tau_s
    d_left: int  # steps of d_tau on tau_l
    d_right: int  # steps of d_tau on tau_r
    source: str  # "paper", "paper (reading)", "assumed"

    @property
    def change(self) -> tuple[int, int, int]:
        return (self.d_squeeze, self.d_left, self.d_right)


S, A = GraspType.SQUEEZING, GraspType.ACQUISITIVE
CLOSES, OPENS, HALTS = GripperMotion.CLOSES, GripperMotion.OPENS, GripperMotion.HALTS
IN, OUT, STILL = RollerMotion.INWARD, RollerMotion.OUTWARD, RollerMotion.STILL
CHG, FIRM, NO = Action.CHANGE, Action.SUPPORT_AND_STOP, Action.IMPOSSIBLE
P, R, X = "paper", "paper (reading)", "assumed"

#: roller-motion column letters: (left, right) -> letter
COLUMNS: Final[dict[tuple[RollerMotion, RollerMotion], str]] = {
    (IN, IN): "a",
    (IN, STILL): "b",
    (STILL, IN): "c",
    (STILL, STILL): "d",
    (OUT, OUT): "e",
    (IN, OUT): "f",
    (OUT, IN): "g",
    (OUT, STILL): "h",
    (STILL, OUT): "i",
}
ROWS: Final = {CLOSES: 1, OPENS: 2, HALTS: 3}

# fmt: off
#: (grasp, gripper, left, right,   action, d_s, d_l, d_r, source)   why
_ROWS: Final[tuple[tuple, ...]] = (
    # -- squeezing grasp, gripper closes: raise tau_s; inward rollers also lower their torque;
    #    both rollers turning the same absolute way is slip, excluded by the paper
    (S, CLOSES, IN, IN,          CHG, +1, -1, -1, P),
    (S, CLOSES, IN, STILL,       CHG, +1, -1,  0, R),  # the inward roller's torque lowers
    (S, CLOSES, STILL, IN,       CHG, +1,  0, -1, R),
    (S, CLOSES, STILL, STILL,    CHG, +1,  0,  0, P),
    (S, CLOSES, OUT, OUT,        CHG, +1,  0,  0, P),
    (S, CLOSES, IN, OUT,         NO,   0,  0,  0, P),  # both clockwise: slip
    (S, CLOSES, OUT, IN,         NO,   0,  0,  0, P),  # both counter-clockwise: slip
    (S, CLOSES, OUT, STILL,      CHG, +1,  0,  0, P),
    (S, CLOSES, STILL, OUT,      CHG, +1,  0,  0, P),
    # -- squeezing grasp, gripper opens: keep roller torques, lower tau_s, whatever the
    #    rollers do; opening without roller rotation cannot happen
    (S, OPENS, IN, IN,           CHG, -1,  0,  0, P),
    (S, OPENS, IN, STILL,        CHG, -1,  0,  0, P),
    (S, OPENS, STILL, IN,        CHG, -1,  0,  0, P),
    (S, OPENS, STILL, STILL,     NO,   0,  0,  0, P),
    (S, OPENS, OUT, OUT,         CHG, -1,  0,  0, P),
    (S, OPENS, IN, OUT,          CHG, -1,  0,  0, P),
    (S, OPENS, OUT, IN,          CHG, -1,  0,  0, P),
    (S, OPENS, OUT, STILL,       CHG, -1,  0,  0, P),
    (S, OPENS, STILL, OUT,       CHG, -1,  0,  0, P),
    # -- squeezing grasp, gripper halts: rollers turning -> raise tau_s; no rotation ->
    #    support torques and stop (force/form closure, a firm grasp)
    (S, HALTS, IN, IN,           CHG, +1,  0,  0, P),
    (S, HALTS, IN, STILL,        CHG, +1,  0,  0, P),
    (S, HALTS, STILL, IN,        CHG, +1,  0,  0, P),
    (S, HALTS, STILL, STILL,     FIRM, 0,  0,  0, P),
    (S, HALTS, OUT, OUT,         CHG, +1,  0,  0, P),
    (S, HALTS, IN, OUT,          CHG, +1,  0,  0, P),
    (S, HALTS, OUT, IN,          CHG, +1,  0,  0, P),
    (S, HALTS, OUT, STILL,       CHG, +1,  0,  0, P),
    (S, HALTS, STILL, OUT,       CHG, +1,  0,  0, P),
    # -- acquisitive grasp, gripper closes (the paper's text gives no cells): inward is the
    #    desired motion; otherwise the paper's acquisitive rules for rotation sense and for
    #    "no rotation: lower tau_s, raise tau_l and tau_r"
    (A, CLOSES, IN, IN,          CHG,  0,  0,  0, X),
    (A, CLOSES, IN, STILL,       CHG,  0,  0, +1, X),  # clockwise: raise tau_r
    (A, CLOSES, STILL, IN,       CHG,  0, +1,  0, X),  # counter-clockwise: raise tau_l
    (A, CLOSES, STILL, STILL,    CHG, -1, +1, +1, X),
    (A, CLOSES, OUT, OUT,        CHG, -1, +1, +1, X),
    (A, CLOSES, IN, OUT,         CHG,  0,  0, +1, X),
    (A, CLOSES, OUT, IN,         CHG,  0, +1,  0, X),
    (A, CLOSES, OUT, STILL,      CHG,  0, +1,  0, X),
    (A, CLOSES, STILL, OUT,      CHG,  0,  0, +1, X),
    # -- acquisitive grasp, gripper opens (to let the object in)
    (A, OPENS, IN, IN,           CHG,  0,  0,  0, P),  # cell 2-a: the desired motion
    (A, OPENS, IN, STILL,        CHG,  0,  0, +1, R),  # clockwise, other still: raise tau_r
    (A, OPENS, STILL, IN,        CHG,  0, +1,  0, R),  # counter-clockwise: raise tau_l
    (A, OPENS, STILL, STILL,     NO,   0,  0,  0, P),  # opening without rotation
    (A, OPENS, OUT, OUT,         CHG, +1, +1, +1, P),  # outward: raise all torques
    (A, OPENS, IN, OUT,          CHG,  0,  0, +1, R),  # both clockwise: raise tau_r
    (A, OPENS, OUT, IN,          CHG,  0, +1,  0, R),  # both counter-clockwise: raise tau_l
    (A, OPENS, OUT, STILL,       CHG,  0, +1,  0, R),  # counter-clockwise, other still
    (A, OPENS, STILL, OUT,       CHG,  0,  0, +1, R),  # clockwise, other still
    # -- acquisitive grasp, gripper halts
    (A, HALTS, IN, IN,           CHG, -1, -1, -1, P),  # cell 3-a
    (A, HALTS, IN, STILL,        CHG,  0, -1,  0, P),  # only the left inward: lower tau_l
    (A, HALTS, STILL, IN,        CHG,  0,  0, -1, P),  # only the right inward: lower tau_r
    (A, HALTS, STILL, STILL,     CHG, -1, +1, +1, P),  # no rotation: rollers up, squeeze down
    (A, HALTS, OUT, OUT,         NO,   0,  0,  0, P),  # "the remaining cases are not available"
    (A, HALTS, IN, OUT,          NO,   0,  0,  0, P),
    (A, HALTS, OUT, IN,          NO,   0,  0,  0, P),
    (A, HALTS, OUT, STILL,       NO,   0,  0,  0, P),
    (A, HALTS, STILL, OUT,       NO,   0,  0,  0, P),
)
# fmt: on

StateKey = tuple[GraspType, GripperMotion, RollerMotion, RollerMotion]


def _build(rows: tuple[tuple, ...]) -> dict[StateKey, Cell]:
    table: dict[StateKey, Cell] = {}
    for grasp, gripper, left, right, action, d_s, d_l, d_r, source in rows:
        key = (grasp, gripper, left, right)
        if key in table:
            raise ValueError(f"decision table: duplicate state {key}")
        name = f"{grasp.name[0]}{ROWS[gripper]}-{COLUMNS[(left, right)]}"
        table[key] = Cell(name, action, d_s, d_l, d_r, source)
    return table


#: The figure-3 table: every (grasp, gripper, left, right) state has exactly one cell.
DECISION_TABLE: Final[dict[StateKey, Cell]] = _build(_ROWS)
CELLS_BY_NAME: Final[dict[str, Cell]] = {cell.name: cell for cell in DECISION_TABLE.values()}


def decide(
    grasp: GraspType, gripper: GripperMotion, left: RollerMotion, right: RollerMotion
) -> Cell:
    """The cell for this state (a plain lookup; every state is in the table)."""
    return DECISION_TABLE[(grasp, gripper, left, right)]


def state_of(name: str) -> StateKey:
    """The state whose cell is called `name` ("A3-a"), for tests and logs."""
    for key, cell in DECISION_TABLE.items():
        if cell.name == name:
            return key
    raise KeyError(f"no decision-table cell named {name!r}")

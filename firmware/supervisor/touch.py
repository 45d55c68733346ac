"""The first touch: which roller turned first, and which way, by the paper's rule.

Rosa & Okada (1998) section 2.2: "whenever one of the rollers collides with an object, the
reaction force at the contact induces the roller to rotate inwardly or outwardly, reflecting
the fact that the object is located inside or outside the gripper". The supervisor sees the
encoders once per SYNC, so the rule is read on those samples: the travel of each upper roller
since the approach began,

    d_left = n_left - n_left(start),   d_right = n_right - n_right(start)   (+ inward),

and the first sample in which |d| of either roller exceeds `threshold_counts` (the encoder's
noise: an edge dithering at standstill, one count) decides. Both over the threshold in the
same sample: the larger |d| decides, never the order the code looks at them. Equal |d| with
opposite signs is no decision (`tied`). A grasp that halts before any roller passed the
threshold is UNDETERMINED: reported as such, then handled by the squeezing table.
"""

from __future__ import annotations

from enum import IntEnum


class GraspClass(IntEnum):
    """How the grasp was classified (GripperStatus.GraspType in the DBC)."""

    NONE = 0
    SQUEEZING = 1  # first touch turned a roller inward: the object is inside
    ACQUISITIVE = 2  # outward: the object is mostly outside
    UNDETERMINED = 3  # no roller turned before the gripper halted


class FirstTouch:
    """Travel of both rollers since the approach began; decides on the first sample over the
    threshold. `direction`: +1 inward, -1 outward, 0 none yet (or tied)."""

    def __init__(self, threshold_counts: int) -> None:
        if threshold_counts < 0:
            raise ValueError("first touch threshold must be >= 0 counts")
        self.threshold_counts = threshold_counts
        self.reset()

    def reset(self) -> None:
        self.direction = 0
        self.side: str | None = None  # "left", "right", or None when both moved alike
        self.decided = False
        self.tied = False
        self.travel_counts = (0, 0)
        self._origin: tuple[int, int] | None = None
        self._last: list[int | None] = [None, None]

    def update(self, left_counts: int | None, right_counts: int | None) -> None:
        """One SYNC sample (None: no fresh position of that roller this cycle)."""
        last = self._last
        if left_counts is not None:
            last[0] = left_counts
        if right_counts is not None:
            last[1] = right_counts
        left, right = last
        if self.decided or left is None or right is None:
            return
        if self._origin is None:
            self._origin = (left, right)
            return
        d_left, d_right = left - self._origin[0], right - self._origin[1]
        self.travel_counts = (d_left, d_right)
        a_left, a_right = abs(d_left), abs(d_right)
        limit = self.threshold_counts
        if a_left <= limit and a_right <= limit:
            return
        self.decided = True
        if a_left > a_right:
            self.side, self.direction = "left", _sign(d_left)
        elif a_right > a_left:
            self.side, self.direction = "right", _sign(d_right)
        elif _sign(d_left) == _sign(d_right):
            self.direction = _sign(d_left)  # both alike: the same word from either side
        else:
            self.tied = True  # as far inward as the other outward: no evidence either way


def _sign(value: int) -> int:
    return (value > 0) - (value < 0)

"""Directions of the gripper's joints, read from the drives' PDO positions only.

The algorithm needs three words per joint: the gripper opens / closes / halts (from the
squeeze drive's position, the motor angle estimated from the potentiometer) and each finger's
rollers turn inward / outward / not at all (from the upper-roller encoder counts). No object
pose, no contact sensing: a direction is the sign of the position's rate over a sliding window
of the last n samples (one per SYNC),

    v = (mean of the newer n/2 samples - mean of the older n/2) / (time between their centres),

turned into a word by a Schmitt trigger, so that pot noise and a stray encoder edge do not flip
it: a direction is entered when |v| rises above `enter` and left (back to "still") when |v|
falls below `exit` < `enter`. No sample for longer than a window (a drive that stopped sending)
makes the direction unknown (None) instead of stale.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections import deque
from enum import Enum
from typing import Final

from canbench.firmware.supervisor.config import MotionParams


class GripperMotion(Enum):
    OPENS = "opens"
    CLOSES = "closes"
    HALTS = "halts"


class RollerMotion(Enum):
    INWARD = "inward"
    OUTWARD = "outward"
    STILL = "still"


class DirectionDetector:
    """Schmitt trigger on the windowed rate of one position signal: -1, 0 or +1.

    The rate is the difference of the means of the newer and the older half of the last
    `window_samples` samples over the time between the halves' centres: with white noise of
    sigma per sample its spread is sigma * sqrt(4 / n) / (n/2 * dt), a quarter of a two-point
    difference at n = 16, and it costs O(1) per sample (running sums).
    """

    def __init__(self, window_samples: int, enter_per_s: float, exit_per_s: float) -> None:
        if not 0 <= exit_per_s < enter_per_s:
            raise ValueError("direction detector needs 0 <= exit < enter")
        if window_samples < 2:
            raise ValueError("direction detector needs a window of at least 2 samples")
        self.half = window_samples // 2
        self.enter_per_s = enter_per_s
        self.exit_per_s = exit_per_s
        self.reset()

    def reset(self) -> None:
        self._old: deque[tuple[float, float]] = deque()
        self._new: deque[tuple[float, float]] = deque()
        self._old_sum = 0.0
        self._new_sum = 0.0
        self.direction = 0
        self.rate_per_s = 0.0
        self.last_position = 0.0
        self._last_s: float | None = None

    def update(self, time_s: float, position: float) -> int:
        """Add a sample; returns the direction (-1, 0, +1)."""
        half = self.half
        old, new = self._old, self._new
        new.append((time_s, position))
        self._new_sum += position
        if len(new) > half:
            moved = new.popleft()
            self._new_sum -= moved[1]
            old.append(moved)
            self._old_sum += moved[1]
            if len(old) > half:
                self._old_sum -= old.popleft()[1]
        self._last_s = time_s
        self.last_position = position
        if len(old) < half:
            return self.direction  # not enough history yet: keep the last word
        span_s = 0.5 * ((new[-1][0] + new[0][0]) - (old[-1][0] + old[0][0]))
        if span_s <= 0.0:
            return self.direction
        rate = self.rate_per_s = (self._new_sum - self._old_sum) / (half * span_s)
        if rate > self.enter_per_s:
            self.direction = 1
        elif rate < -self.enter_per_s:
            self.direction = -1
        elif abs(rate) < self.exit_per_s:
            self.direction = 0
        return self.direction

    def fresh(self, now_s: float, max_age_s: float) -> bool:
        return self._last_s is not None and now_s - self._last_s <= max_age_s


_GRIPPER_WORDS: Final = {1: GripperMotion.CLOSES, -1: GripperMotion.OPENS, 0: GripperMotion.HALTS}
_ROLLER_WORDS: Final = {1: RollerMotion.INWARD, -1: RollerMotion.OUTWARD, 0: RollerMotion.STILL}


class MotionObserver:
    """The three joint directions of the gripper from the squeeze angle and two roller counts."""

    def __init__(self, params: MotionParams, sample_period_s: float) -> None:
        p = params
        n = max(2, round(p.window_s / sample_period_s))
        n_roller = max(2, round(p.roller_window_s / sample_period_s))
        self.max_age_s = max(p.window_s, p.roller_window_s)
        self.squeeze = DirectionDetector(n, p.squeeze_enter_rad_s, p.squeeze_exit_rad_s)
        self.left = DirectionDetector(n_roller, p.roller_enter_counts_s, p.roller_exit_counts_s)
        self.right = DirectionDetector(n_roller, p.roller_enter_counts_s, p.roller_exit_counts_s)

    def gripper(self, now_s: float) -> GripperMotion | None:
        """Positive squeeze angle closes the gripper."""
        if not self.squeeze.fresh(now_s, self.max_age_s):
            return None
        return _GRIPPER_WORDS[self.squeeze.direction]

    def left_roller(self, now_s: float) -> RollerMotion | None:
        """Positive roller counts are inward (drive EDS, 0x6064)."""
        return self._word(self.left, now_s)

    def right_roller(self, now_s: float) -> RollerMotion | None:
        return self._word(self.right, now_s)

    def _word(self, detector: DirectionDetector, now_s: float) -> RollerMotion | None:
        if not detector.fresh(now_s, self.max_age_s):
            return None
        return _ROLLER_WORDS[detector.direction]

    def reset(self) -> None:
        for detector in (self.squeeze, self.left, self.right):
            detector.reset()

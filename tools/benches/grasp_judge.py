"""The bench's judge of a grasp: what the plant shows, beside what the firmware says.

The firmware cannot see the object; the plant can. At every SYNC period while the supervisor
reports FIRM on its host status, the judge asks the plant's ground truth whether an object is
held (the issue's Decisions):

- both fingers touch it (a roller of the left and of the right finger in contact);
- its centroid is between the roller pairs, in the region the four rollers enclose: between
  the two fingers' roller surfaces in x, between the lower rollers' bottoms and the upper
  rollers' tops in y (an object perched on the upper rollers' tips has its centroid above);
- it moves slower than `STILL_M_S` (1 mm/s).

`grasped` is then: FIRM reported, no false FIRM, and the truth held at the end. A lapse the
firmware has not answered with LOST within `ALLOWANCE_S` (its own watch needs a few SYNC
samples to see a width change or a roller turn) is a false FIRM, as is a run that ends FIRM
with the object not between the fingers. Both the lapses and the false FIRMs are counted, so
neither hides the other.
"""

from __future__ import annotations

import math
from typing import Any, Final

STILL_M_S: Final = 0.001
ALLOWANCE_S: Final = 0.05  # 10 SYNC periods at 200 Hz


class GraspJudge:
    """Samples the plant's truth; `judge(now_s, firm)` once per SYNC period."""

    def __init__(self, plant) -> None:
        self.plant = plant
        g = plant.config.geometry
        self._y_low_m = g.lower_roller_height_m - g.roller_radius_m
        self._y_high_m = g.upper_roller_height_m + g.roller_radius_m
        self._radius_m = g.roller_radius_m
        self.samples = 0
        self.lapses = 0
        self.first_lapse: tuple[float, list[str]] | None = None
        self.longest_lapse_s = 0.0
        self.false_firm = False
        self.touched = False  # the object ever touched a roller: NO_OBJECT is then untrue
        self._lapse_since_s: float | None = None

    def why_not_held(self) -> list[str]:
        """The conditions of a held object the plant does not show now (empty: held)."""
        m = self.plant.mechanics
        body = m.object_body
        if body is None:
            return ["no object"]
        why = []
        c = m.contact_flags()
        if not (c.left_upper or c.left_lower):
            why.append("no left contact")
        if not (c.right_upper or c.right_lower):
            why.append("no right contact")
        x, y, _ = m.object_pose()
        left_x = m.left_finger.position.x + self._radius_m
        right_x = m.right_finger.position.x - self._radius_m
        if not (left_x < x < right_x and self._y_low_m <= y <= self._y_high_m):
            why.append("centroid outside the roller pairs")
        vx, vy = body.velocity
        if math.hypot(vx, vy) >= STILL_M_S:
            why.append("moving")
        return why

    def judge(self, now_s: float, firm: bool) -> None:
        """One sample: while the firmware says FIRM, does the plant agree?"""
        if not self.touched:
            c = self.plant.mechanics.contact_flags()
            self.touched = c.left_upper or c.left_lower or c.right_upper or c.right_lower
        if not firm:
            self._end_lapse(now_s)
            return
        self.samples += 1
        why = self.why_not_held()
        if not why:
            self._end_lapse(now_s)
            return
        self.lapses += 1
        if self.first_lapse is None:
            self.first_lapse = (now_s, why)
        if self._lapse_since_s is None:
            self._lapse_since_s = now_s
        if now_s - self._lapse_since_s > ALLOWANCE_S:
            self.false_firm = True

    def _end_lapse(self, now_s: float) -> None:
        since = self._lapse_since_s
        if since is not None:
            self.longest_lapse_s = max(self.longest_lapse_s, now_s - since)
            self._lapse_since_s = None

    def result(self, now_s: float, firm_now: bool) -> dict[str, Any]:
        """The summary's view: the plant's truth now, and over the firm samples."""
        why_now = self.why_not_held()
        self._end_lapse(now_s)
        # ends FIRM with the object not between the fingers (a last "moving" sample alone is
        # within the allowance the firmware has to see it)
        false_firm = self.false_firm or (firm_now and any(w != "moving" for w in why_now))
        first = self.first_lapse
        return {
            "grasp_truth": "held" if not why_now else "not held",
            "truth_now": why_now,
            "truth_while_firm": {
                "samples": self.samples,
                "lapses": self.lapses,
                "longest_lapse_s": round(self.longest_lapse_s, 4),
                "first_lapse": None if first is None else [round(first[0], 4), first[1]],
            },
            "false_firm": false_firm,
            "touched": self.touched,
        }

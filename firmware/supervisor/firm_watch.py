"""Is a firm grasp still firm? What the pot and the encoders can tell, at every SYNC.

The supervisor has no contact sensing and must not know the object. What it can know: a held
object keeps the fingers apart at one width and, pinned between the two roller pairs, keeps
the rollers from turning. So a firm grasp is judged against the joint positions it started
from (the moment the support torques went on):

- WIDTH_IMPLAUSIBLE: the width is at the closed stop (within `closed_limit_m`, no object can
  be between the fingers) or at the full opening (nothing between them either);
- DROPPED: the width shrank by more than `width_tolerance_m`: nothing holds the fingers apart
  any more, the object left or is leaving (squeezed out);
- SLIPPED: a roller turned by more than `slip_counts`, or the width grew by more than the
  tolerance: the object moves against the fingers.

The same checks run for `prove_s` under the support torques before FIRM is declared (a firm
grasp must survive the torques it is held with), and at every SYNC after.
"""

from __future__ import annotations

from enum import Enum


class Lapse(Enum):
    """What a firm-grasp check found (the supervisor maps it to its Reason)."""

    WIDTH_IMPLAUSIBLE = "width implausible"
    DROPPED = "dropped"
    SLIPPED = "slipped"


class FirmWatch:
    def __init__(
        self,
        *,
        closed_limit_m: float,
        open_limit_m: float,
        width_tolerance_m: float,
        slip_counts: int,
    ) -> None:
        self.closed_limit_m = closed_limit_m
        self.open_limit_m = open_limit_m
        self.width_tolerance_m = width_tolerance_m
        self.slip_counts = slip_counts
        self.reference: tuple[float, int, int] | None = None

    def start(self, width_m: float, left_counts: int, right_counts: int) -> None:
        """The positions the grasp is judged against from now on."""
        self.reference = (width_m, left_counts, right_counts)

    def stop(self) -> None:
        self.reference = None

    def check(self, width_m: float, left_counts: int, right_counts: int) -> Lapse | None:
        """None while the grasp is as firm as it was at `start`."""
        ref = self.reference
        if ref is None:
            return None
        if width_m <= self.closed_limit_m or width_m >= self.open_limit_m:
            return Lapse.WIDTH_IMPLAUSIBLE
        change_m = width_m - ref[0]
        if change_m < -self.width_tolerance_m:
            return Lapse.DROPPED
        if change_m > self.width_tolerance_m:
            return Lapse.SLIPPED
        slip = self.slip_counts
        if abs(left_counts - ref[1]) > slip or abs(right_counts - ref[2]) > slip:
            return Lapse.SLIPPED
        return None

"""The roller speed limit of the grasp supervisor: free rollers turn slowly, as the paper asks."""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations


class RollerSpeedLimit:
    """Trims one roller's inward torque command while the roller runs faster than a limit.

    The paper picks the initial roller torques "slightly higher than necessary to overcome the
    inertia of the rollers, such that they rotate (when unloaded) with a small and constant
    angular velocity". A current-mode drive holds a torque, not a speed: a roller that loses its
    contact runs up to ~60 000 counts/s (30 rev/s, 1.9 m/s at its surface) in half a second and
    flings the object at the next touch, and a roller slipping on a lightly touched object races
    the same way. So, as the approach trims tau_s on the closing speed,

        tau_cmd = clamp(tau - k (v - v_limit), 0, tau)   while v > v_limit, else tau

    with v the inward rate between the last two encoder samples (one SYNC apart: an unloaded
    roller gains over 1000 counts/s per SYNC period, more than the 80 ms direction window,
    lagging 40 ms, could follow). A roller driven outward by the object is never trimmed.
    """

    def __init__(self, limit_counts_s: float, gain_nm_s_count: float) -> None:
        self.limit_counts_s = limit_counts_s
        self.gain_nm_s_count = gain_nm_s_count
        self.reset()

    def reset(self) -> None:
        self.rate_counts_s = 0.0
        self._last: tuple[float, int] | None = None

    def update(self, now_s: float, counts: int) -> None:
        """A fresh encoder sample: v = (n - n_last) / (t - t_last)."""
        last = self._last
        if last is not None and now_s > last[0]:
            self.rate_counts_s = (counts - last[1]) / (now_s - last[0])
        self._last = (now_s, counts)

    def command_nm(self, torque_nm: float) -> float:
        excess_counts_s = self.rate_counts_s - self.limit_counts_s
        if excess_counts_s <= 0.0 or torque_nm <= 0.0:
            return torque_nm
        return max(0.0, torque_nm - self.gain_nm_s_count * excess_counts_s)

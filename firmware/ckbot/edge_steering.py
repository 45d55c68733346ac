"""The edge-rolling steering controller (seed 000, s.VI-B): a node that closes the loop on h.

It listens to the motion-capture frame (measured grasp parameter h), integrates the axial
error and steers the effector arm M3 with a CKBot position command:

    u(t) = Ki * integral_0^t (h - h0) dt,   limited to [-17, +17] deg

The integral is clamped so that Ki * integral stays within the limit (anti-windup: a saturated
arm does not keep winding up). A motion-capture sample older than `stale_after_s` is not used:
the integral holds instead of integrating an old error (a port that knows its age). With
steering off the controller still runs and commands the arm straight (u = 0).

Frames (also in firmware/canbench.dbc):
    0x050 MotionCapture   h int32 LE micrometres, sequence u8, flags u8 (bit 0: tracked)
    0x051 SteeringState   u int16 centidegrees, h - h0 int16 in 10 um, flags u8
                          (bit 0 steering on, bit 1 sample fresh, bit 2 at the limit)
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Final

from canbench.firmware.ckbot.config import EdgeSteeringParams, load_firmware_params
from canbench.firmware.ckbot.protocol import COMMAND_BASE, check_node_id, position_command
from canbench.firmware.runtime.hal.can import Frame, data_frame
from canbench.firmware.runtime.mcu import Mcu
from canbench.firmware.runtime.rounding import round_half_even

MOCAP_ID: Final = 0x050
STEERING_STATE_ID: Final = 0x051
MOCAP: Final = struct.Struct("<iBB")
STEERING_STATE: Final = struct.Struct("<hhB")
MOCAP_TRACKED: Final = 0x01
STATE_STEERING_ON: Final = 0x01
STATE_FRESH: Final = 0x02
STATE_AT_LIMIT: Final = 0x04
UM_PER_M: Final = 1e6
TEN_UM_PER_M: Final = 1e5
INT16_MAX: Final = 0x7FFF


def mocap_payload(h_m: float, sequence: int, tracked: bool = True) -> bytes:
    return MOCAP.pack(
        round_half_even(h_m * UM_PER_M), sequence & 0xFF, MOCAP_TRACKED if tracked else 0
    )


class EdgeSteeringApp:
    def __init__(
        self, mcu: Mcu, params: EdgeSteeringParams, arm_node_id: int, steering_on: bool
    ) -> None:
        self.mcu = mcu
        self.params = params
        self.arm_node_id = check_node_id(arm_node_id)
        self.steering_on = steering_on
        self.limit_rad = math.radians(params.arm_limit_deg)
        self.integral_m_s = 0.0
        self.u_rad = 0.0
        self.h_m: float | None = None
        self.sample_at_s: float | None = None
        self.samples = 0
        self.rejected_frames = 0
        self.commands_sent = 0
        exact = 0x7FF
        mcu.can.set_filters([{"can_id": MOCAP_ID, "can_mask": exact, "extended": False}])
        mcu.every(params.loop_period_s, self.step, name="steering", cost_s=2e-4)

    def step(self) -> None:
        """Receive; integrate the error if the sample is fresh; command the arm."""
        self._receive()
        p = self.params
        now = self.mcu.now_s
        fresh = self.sample_at_s is not None and now - self.sample_at_s <= p.stale_after_s
        error_m = (self.h_m - p.h0_m) if (fresh and self.h_m is not None) else 0.0
        if self.steering_on and fresh:
            # integral += (h - h0) dt, kept where Ki * integral stays within the limit (with
            # Ki = 0 nothing is steered, and nothing winds up)
            ki = p.ki_rad_per_m_s
            bound = self.limit_rad / ki if ki > 0.0 else 0.0
            integral = self.integral_m_s + error_m * p.loop_period_s
            self.integral_m_s = max(-bound, min(bound, integral))
        self.u_rad = p.ki_rad_per_m_s * self.integral_m_s if self.steering_on else 0.0
        self.u_rad = max(-self.limit_rad, min(self.limit_rad, self.u_rad))
        self._send(COMMAND_BASE + self.arm_node_id, position_command(math.degrees(self.u_rad)))
        self.commands_sent += 1
        flags = (STATE_STEERING_ON if self.steering_on else 0) | (STATE_FRESH if fresh else 0)
        if abs(self.u_rad) >= self.limit_rad - 1e-9:
            flags |= STATE_AT_LIMIT
        error_10um = max(-INT16_MAX, min(INT16_MAX, round_half_even(error_m * TEN_UM_PER_M)))
        u_cdeg = round_half_even(math.degrees(self.u_rad) * 100.0)
        self._send(STEERING_STATE_ID, STEERING_STATE.pack(u_cdeg, error_10um, flags))

    def _receive(self) -> None:
        for msg in self.mcu.can.drain():
            try:
                self._on_frame(msg)
            except Exception:  # noqa: BLE001 - the receive path must survive anything
                self.rejected_frames += 1

    def _on_frame(self, msg: Frame) -> None:
        if msg.arbitration_id != MOCAP_ID or msg.is_remote_frame or msg.is_extended_id:
            self.rejected_frames += 1
            return
        if len(msg.data) != MOCAP.size:
            self.rejected_frames += 1
            return
        h_um, _sequence, flags = MOCAP.unpack(bytes(msg.data))
        if not flags & MOCAP_TRACKED:
            self.rejected_frames += 1  # the cameras lost the marker: no measurement
            return
        self.h_m = h_um / UM_PER_M
        self.sample_at_s = self.mcu.now_s
        self.samples += 1

    def _send(self, arbitration_id: int, data: bytes) -> None:
        self.mcu.can.send(data_frame(arbitration_id, data))

    def shutdown(self) -> None:
        """Nothing to release: the integral is RAM and goes with the reset."""


def edge_steering(
    arm_node_id: int, steering_on: bool = True, params: EdgeSteeringParams | None = None
) -> Callable[[Mcu], EdgeSteeringApp]:
    """App factory for the controller's `Mcu`."""
    resolved = params or load_firmware_params().edge_steering
    return lambda mcu: EdgeSteeringApp(mcu, resolved, arm_node_id, steering_on)

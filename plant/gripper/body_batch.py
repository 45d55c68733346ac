"""Bulk access to a few pymunk bodies: one chipmunk call reads them all, one writes their drive.

This is the one module that uses pymunk's internals (`pymunk._chipmunk`, `Space._space`,
`Space._bodies`, `Buffer._float_arr`); `hil_tests/test_body_batch.py` checks them against
pymunk's public API, so an upgrade that changes them fails there, loudly.

The motor coupling reads the speed, position and angle of four bodies and writes their force or
torque at every plant step (2 kHz). Through pymunk's properties each value is a cffi call and a
`Vec2d` (0.3 to 1.5 us apiece); through `pymunk.batch` the whole space is read into one array
and written from another in a single call each. The record layout is asked of pymunk
(`get_body_layout`), not assumed. The space's bodies must not change once the batch exists.

`get_space_bodies` / `set_space_bodies` build their C arguments anew on every call (about 2 us
in Python); `read` and `write_forces` make the same chipmunk call with arguments built once.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from array import array
from collections.abc import Sequence
from typing import Final

import pymunk
import pymunk.batch as pb
from pymunk._chipmunk import ffi, lib

_STATE: Final = (
    pb.BodyFields.POSITION
    | pb.BodyFields.ANGLE
    | pb.BodyFields.VELOCITY
    | pb.BodyFields.ANGULAR_VELOCITY
)
_DRIVE: Final = pb.BodyFields.FORCE | pb.BodyFields.TORQUE


class BodyBatch:
    """The state of `bodies` (addressed by their index in that sequence) after the last read."""

    def __init__(self, space: pymunk.Space, bodies: Sequence[pymunk.Body]) -> None:
        self._space = space
        self._body_count = len(space._bodies)
        order = self._iteration_order(space)
        if any(body.id not in order for body in bodies):
            raise ValueError("every batched body must be in the space")
        state, drive = pb.get_body_layout(_STATE), pb.get_body_layout(_DRIVE)
        state_base = [order[body.id] * state.float_stride for body in bodies]
        drive_base = [order[body.id] * drive.float_stride for body in bodies]
        self._angle = [base + state[pb.BodyFields.ANGLE][0] for base in state_base]
        self._position_x = [base + state[pb.BodyFields.POSITION][0] for base in state_base]
        self._velocity_x = [base + state[pb.BodyFields.VELOCITY][0] for base in state_base]
        self._angular_velocity = [
            base + state[pb.BodyFields.ANGULAR_VELOCITY][0] for base in state_base
        ]
        self._force_x = [base + drive[pb.BodyFields.FORCE][0] for base in drive_base]
        self._torque = [base + drive[pb.BodyFields.TORQUE][0] for base in drive_base]
        # one spare record: pymunk grows (reallocates) an array that a push would fill up,
        # and these arrays are ours, not its
        records = len(order) + 1
        self._state = array("d", bytes(8 * state.float_stride * records))
        self._drive = array("d", bytes(8 * drive.float_stride * records))
        self._state_buffer, self._read_args = self._each_body_args(
            self._state, _STATE, "pmSpaceBodyGetIteratorFuncBatched"
        )
        self._drive_buffer, self._write_args = self._each_body_args(
            self._drive, _DRIVE, "pmSpaceBodySetIteratorFuncBatched"
        )
        self._state_floats = self._state_buffer._float_arr
        self._drive_floats = self._drive_buffer._float_arr
        self._cp_space = space._space
        self.read()

    def step(self, dt_s: float) -> None:
        """`space.step(dt_s)` without pymunk's bookkeeping for callbacks and for bodies added
        or removed mid-step (about 2 us a call): the batched space has neither, and the batch
        refuses a change of its bodies."""
        lib.cpSpaceStep(self._cp_space, dt_s)

    def _each_body_args(self, floats: array, fields: pb.BodyFields, iterator: str) -> tuple:
        """A Buffer over `floats` and the arguments of cpSpaceEachBody that fill or apply it
        (what `pb.get_space_bodies` / `pb.set_space_bodies` pass)."""
        buffer = pb.Buffer()
        buffer.set_float_buf(floats)
        data = ffi.new("pmBatchedData *")
        data.fields = fields.value
        data.floatArray = buffer._float_arr
        data.intArray = buffer._int_arr
        return buffer, (self._space._space, ffi.addressof(lib, iterator), data)

    @staticmethod
    def _iteration_order(space: pymunk.Space) -> dict[int, int]:
        """Body id -> record number in chipmunk's iteration (static bodies included)."""
        ids = pb.Buffer()
        pb.get_space_bodies(space, pb.BodyFields.BODY_ID, ids)
        return {body_id: n for n, body_id in enumerate(memoryview(ids.int_buf()).cast("P"))}

    def read(self) -> None:
        """Load every body's position, angle and velocities (after a step)."""
        if len(self._space._bodies) != self._body_count:
            # the arrays are sized for the bodies at construction; pymunk would overrun them
            raise RuntimeError("bodies were added to or removed from a batched space")
        self._state_floats.num = 0  # records are appended from the start
        lib.cpSpaceEachBody(*self._read_args)

    def write_forces(self) -> None:
        """Apply the forces and torques set since the last write (zero for the other bodies)."""
        floats = self._drive_floats
        floats.num = 0  # records are taken from the start
        lib.cpSpaceEachBody(*self._write_args)

    def angle(self, body: int) -> float:
        return self._state[self._angle[body]]

    def position_x(self, body: int) -> float:
        return self._state[self._position_x[body]]

    def position_y(self, body: int) -> float:
        return self._state[self._position_x[body] + 1]  # a position is x then y

    def velocity_x(self, body: int) -> float:
        return self._state[self._velocity_x[body]]

    def angular_velocity(self, body: int) -> float:
        return self._state[self._angular_velocity[body]]

    def set_force_x(self, body: int, force_n: float) -> None:
        self._drive[self._force_x[body]] = force_n

    def set_torque(self, body: int, torque_nm: float) -> None:
        self._drive[self._torque[body]] = torque_nm

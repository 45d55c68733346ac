"""The host interface of the supervisor: GripperCommand in, GripperStatus and GripperTorques out.

Frames (project DBC `firmware/canbench.dbc`, encoded and decoded with cantools):

    0x6F0 GripperCommand  HOST -> SUPERVISOR   Command, Sequence, MaxSqueezeTorque (mN m)
    0x6F1 GripperStatus   SUPERVISOR -> HOST   20 Hz and on every phase change
    0x6F2 GripperTorques  SUPERVISOR -> HOST   20 Hz: commanded torques (mN m), width (0.01 mm,
                                               0 until the first pot reading)

A command is validated before it is obeyed. A frame of the wrong length, an unknown command
code or an out-of-range torque limit is answered by a GripperStatus whose CommandResult says
why it was rejected (with the command's Sequence), never by an exception.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from importlib import resources

import cantools
from cantools.database.can import Database

from canbench.firmware.runtime.hal.can import CanFrame, Frame, data_frame

GRIPPER_COMMAND_ID = 0x6F0
GRIPPER_STATUS_ID = 0x6F1
GRIPPER_TORQUES_ID = 0x6F2
DBC_FILE = "canbench.dbc"
MAX_SQUEEZE_LIMIT_MNM = 1400  # the squeeze motor's peak torque (paper: 1.4 N m)
MNM_PER_NM = 1000.0
WIDTH_STEP_M = 1e-5  # OpeningWidth unit 0.01 mm
I16_MIN, I16_MAX = -32768, 32767
U16_MAX = 0xFFFF


class Command(IntEnum):
    """GripperCommand.Command (VAL_ in the DBC)."""

    GRASP = 1
    RELEASE = 2
    ABORT = 3
    RESET_FAULT = 4


class CommandResult(IntEnum):
    """GripperStatus.CommandResult (VAL_ in the DBC)."""

    NONE = 0
    ACCEPTED = 1
    REJECTED_UNKNOWN = 2
    REJECTED_RANGE = 3
    REJECTED_STATE = 4
    REJECTED_MALFORMED = 5


@dataclass(frozen=True, slots=True)
class HostCommand:
    command: Command
    sequence: int
    max_squeeze_nm: float | None  # None: the configured limit


@dataclass(frozen=True, slots=True)
class Rejected:
    result: CommandResult
    sequence: int
    why: str


@lru_cache(maxsize=1)
def project_dbc() -> Database:
    """The one DBC of the project, loaded once per process."""
    text = resources.files("canbench.firmware").joinpath(DBC_FILE).read_text()
    return cantools.database.load_string(text, database_format="dbc", strict=False)


class HostInterface:
    """Encodes and decodes the three host frames; validates commands."""

    def __init__(self, db: Database | None = None) -> None:
        db = db or project_dbc()
        self._command = db.get_message_by_frame_id(GRIPPER_COMMAND_ID)
        self._status = db.get_message_by_frame_id(GRIPPER_STATUS_ID)
        self._torques = db.get_message_by_frame_id(GRIPPER_TORQUES_ID)
        #: the values the DBC defines (VAL_) for each enumerated GripperStatus signal
        self._status_values = {
            signal.name: frozenset(int(value) for value in signal.choices)
            for signal in self._status.signals
            if signal.choices
        }

    def decode_command(self, msg: CanFrame) -> HostCommand | Rejected:
        data = bytes(msg.data)
        sequence = data[1] if len(data) > 1 else 0
        if msg.is_remote_frame or len(data) != self._command.length:
            return Rejected(CommandResult.REJECTED_MALFORMED, sequence, "wrong length")
        fields = self._command.decode(data, decode_choices=False, scaling=False)
        try:
            command = Command(int(fields["Command"]))
        except ValueError:
            return Rejected(CommandResult.REJECTED_UNKNOWN, sequence, "unknown command")
        limit = int(fields["MaxSqueezeTorque"])
        if limit > MAX_SQUEEZE_LIMIT_MNM:
            return Rejected(CommandResult.REJECTED_RANGE, sequence, "torque limit over peak")
        return HostCommand(command, int(fields["Sequence"]), limit / MNM_PER_NM if limit else None)

    def encode_command(self, command: int, sequence: int, max_squeeze_mnm: int = 0) -> bytes:
        """For the host side (bench, tests): raw values, no range check."""
        return self._command.encode(
            {"Command": command, "Sequence": sequence, "MaxSqueezeTorque": max_squeeze_mnm},
            scaling=False,
            strict=False,
        )

    def encode_status(
        self,
        *,
        phase: int,
        grasp_type: int,
        reason: int,
        fault_node: int,
        sequence: int,
        result: int,
        iterations: int,
    ) -> Frame:
        data = self._status.encode(
            {
                "Phase": phase,
                "GraspType": grasp_type,
                "Reason": reason,
                "FaultNode": fault_node,
                "CommandSequence": sequence,
                "CommandResult": result,
                "Iterations": min(iterations, U16_MAX),
            },
            scaling=False,
        )
        return data_frame(GRIPPER_STATUS_ID, data)

    def encode_torques(
        self, squeeze_nm: float, left_nm: float, right_nm: float, width_m: float | None
    ) -> Frame:
        width = 0 if width_m is None else round(max(width_m, 0.0) / WIDTH_STEP_M)
        data = self._torques.encode(
            {
                "SqueezeTorque": _i16(squeeze_nm * MNM_PER_NM),
                "LeftTorque": _i16(left_nm * MNM_PER_NM),
                "RightTorque": _i16(right_nm * MNM_PER_NM),
                "OpeningWidth": min(width, U16_MAX),
            },
            scaling=False,
        )
        return data_frame(GRIPPER_TORQUES_ID, data)

    def decode_status(self, data: bytes) -> dict[str, int]:
        return self._status.decode(data, decode_choices=False, scaling=False)

    def decode_torques(self, data: bytes) -> dict[str, float]:
        return self._torques.decode(data, decode_choices=False)

    def checked_status(self, msg: CanFrame) -> dict[str, int] | None:
        """A GripperStatus as the host may trust it, or None: wrong length, a remote frame, or
        a Phase, GraspType, Reason or CommandResult value the DBC does not define."""
        data = bytes(msg.data)
        if msg.is_remote_frame or len(data) != self._status.length:
            return None
        status = self.decode_status(data)
        for signal, defined in self._status_values.items():
            if status[signal] not in defined:
                return None
        return status

    def checked_torques(self, msg: CanFrame) -> dict[str, float] | None:
        """GripperTorques, or None for a frame of the wrong length or a remote frame (every
        value of its signals is defined)."""
        data = bytes(msg.data)
        if msg.is_remote_frame or len(data) != self._torques.length:
            return None
        return self.decode_torques(data)


def _i16(value: float) -> int:
    return max(I16_MIN, min(I16_MAX, round(value)))

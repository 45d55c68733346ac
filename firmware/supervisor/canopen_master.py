"""The supervisor as CANopen master of the three gripper drives (CiA 301 / CiA 402).

What it does, in the order a drive sees it:

1. waits for the drive's heartbeat (its boot-up message or a periodic one);
2. configures it by expedited SDO: writes 0x6060 modes of operation (10 cyclic synchronous
   torque, or 4 profile torque), reads back 0x6061 and reads 0x6076 rated torque (mN m), which
   turns the supervisor's N m into the drive's per mille, then writes 0x6072 max torque: the
   supervisor's cap for that joint, a limit the drive enforces on every target torque whoever
   sends it (and refuses to change while OPERATION ENABLED);
3. once all three are configured: NMT start (all nodes) so that PDOs flow;
4. takes each drive through the CiA 402 power state machine with the controlword in RPDO1,
   reading the statusword from TPDO1: switch on disabled -> ready to switch on -> switched on
   -> operation enabled (a drive in FAULT gets a fault-reset edge first);
5. every cycle: SYNC, and RPDO1 (controlword, target torque) to each drive; consumes TPDO1
   (statusword, torque, position) and TPDO2 (velocity, current), heartbeats and EMCYs;
6. watches each drive's heartbeat against its consumer time: a drive not heard for longer is
   LOST, reported once; a drive that sends a boot-up message while in use has reset (RAM
   lost): also reported.

It never raises on bad input: a frame of the wrong length or an unknown SDO answer is counted
in `rejected_frames` and dropped.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Final

from canbench.firmware.canopen.cob_id import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT,
    RPDO1_BASE,
    SDO_RX_BASE,
    SDO_TX_BASE,
    SYNC,
    TPDO1_BASE,
    TPDO2_BASE,
    function_code,
    node_of,
)
from canbench.firmware.canopen.nmt_slave import NMT_ALL_NODES, NmtCommand, NmtState
from canbench.firmware.runtime.hal.can import Frame, data_frame
from canbench.firmware.runtime.rounding import round_half_even
from canbench.firmware.supervisor.config import BusParams

# -- CiA 402 objects and words ------------------------------------------------------------------
OD_MODES_OF_OPERATION: Final = 0x6060
OD_MODES_DISPLAY: Final = 0x6061
OD_RATED_TORQUE: Final = 0x6076
OD_MAX_TORQUE: Final = 0x6072

CW_DISABLE_VOLTAGE: Final = 0x0000
CW_SHUTDOWN: Final = 0x0006
CW_SWITCH_ON: Final = 0x0007
CW_ENABLE_OPERATION: Final = 0x000F
CW_FAULT_RESET: Final = 0x0080

STATUS_MASK_SHORT: Final = 0x004F
STATUS_MASK_LONG: Final = 0x006F


class Cia402State(Enum):
    NOT_READY = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


#: (mask, value) -> state, CiA 402 table of statusword bits
_STATUS_PATTERNS: Final = (
    (STATUS_MASK_SHORT, 0x0000, Cia402State.NOT_READY),
    (STATUS_MASK_SHORT, 0x0040, Cia402State.SWITCH_ON_DISABLED),
    (STATUS_MASK_LONG, 0x0021, Cia402State.READY_TO_SWITCH_ON),
    (STATUS_MASK_LONG, 0x0023, Cia402State.SWITCHED_ON),
    (STATUS_MASK_LONG, 0x0027, Cia402State.OPERATION_ENABLED),
    (STATUS_MASK_LONG, 0x0007, Cia402State.QUICK_STOP_ACTIVE),
    (STATUS_MASK_SHORT, 0x000F, Cia402State.FAULT_REACTION_ACTIVE),
    (STATUS_MASK_SHORT, 0x0008, Cia402State.FAULT),
)


def _decode_statusword(statusword: int) -> Cia402State | None:
    for mask, value, state in _STATUS_PATTERNS:
        if statusword & mask == value:
            return state
    return None


#: every pattern's mask lies inside STATUS_MASK_LONG: the state of each of its bit combinations
_STATE_OF_BITS: Final = tuple(_decode_statusword(bits) for bits in range(STATUS_MASK_LONG + 1))


def cia402_state(statusword: int) -> Cia402State | None:
    """The CiA 402 state a statusword reports (None: no valid pattern). The supervisor
    decodes each drive's statusword several times a cycle."""
    return _STATE_OF_BITS[statusword & STATUS_MASK_LONG]


#: the controlword that moves a drive one step toward OPERATION ENABLED
_TOWARD_ENABLED: Final = {
    Cia402State.NOT_READY: CW_DISABLE_VOLTAGE,
    Cia402State.SWITCH_ON_DISABLED: CW_SHUTDOWN,
    Cia402State.READY_TO_SWITCH_ON: CW_SWITCH_ON,
    Cia402State.SWITCHED_ON: CW_ENABLE_OPERATION,
    Cia402State.OPERATION_ENABLED: CW_ENABLE_OPERATION,
    Cia402State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,
    Cia402State.FAULT_REACTION_ACTIVE: CW_DISABLE_VOLTAGE,
}
#: the same for each combination of a statusword's state bits: a dict keyed by an Enum hashes
#: it in interpreted Python, and the master asks three times a cycle (FAULT is handled apart)
_TOWARD_ENABLED_OF_BITS: Final = tuple(
    CW_DISABLE_VOLTAGE if state is None else _TOWARD_ENABLED.get(state, CW_DISABLE_VOLTAGE)
    for state in _STATE_OF_BITS
)

# -- frame layouts (drive EDS / DBC) ------------------------------------------------------------
RPDO1: Final = struct.Struct("<Hh")  # controlword 0x6040, target torque 0x6071 (per mille)
TPDO1: Final = struct.Struct("<Hhi")  # statusword 0x6041, torque actual 0x6077, position 0x6064
TPDO2: Final = struct.Struct("<ih")  # velocity actual 0x606C, current actual 0x6078
EMCY: Final = struct.Struct("<HB5s")  # error code, error register 0x1001, manufacturer bytes
NMT_FRAME: Final = struct.Struct("<BB")
HEARTBEAT_LENGTH: Final = 1
PERMILLE: Final = 1000

# -- expedited SDO client (CiA 301 7.2.4) -------------------------------------------------------
SDO_LENGTH: Final = 8
SDO_HEADER: Final = struct.Struct("<BHB")
CCS_DOWNLOAD_EXPEDITED: Final = {1: 0x2F, 2: 0x2B, 4: 0x23}  # ccs 1, e = 1, s = 1, n = 4 - size
CCS_UPLOAD: Final = 0x40
SCS_DOWNLOAD_RESPONSE: Final = 0x60
SCS_UPLOAD_EXPEDITED_MASK: Final = 0xE3
SCS_UPLOAD_EXPEDITED: Final = 0x43
SCS_ABORT: Final = 0x80
UPLOAD_UNUSED_SHIFT: Final = 2
UPLOAD_UNUSED_MASK: Final = 0x3


class DrivePhase(Enum):
    WAITING = "waiting for heartbeat"
    CONFIGURING = "configuring by SDO"
    CONFIGURED = "configured"
    ENABLING = "enabling (CiA 402)"
    ENABLED = "operation enabled"
    FAILED = "configuration failed"


class SdoRequest:
    def __init__(
        self,
        index: int,
        subindex: int,
        value: int | None,
        size: int,
        signed: bool,
        on_done: Callable[[int | None], None],
        attempts: int = 0,
        sent_s: float = 0.0,
    ) -> None:
        self.index = index
        self.subindex = subindex
        self.value = value  # None: upload
        self.size = size
        self.signed = signed
        self.on_done = on_done  # value read (upload) or None (download)
        self.attempts = attempts
        self.sent_s = sent_s


@dataclass
class DriveProxy:
    """What the master knows of one drive; values carry the time they arrived."""

    node_id: int
    name: str
    phase: DrivePhase = DrivePhase.WAITING
    heard_s: float | None = None
    nmt_state: int | None = None
    lost: bool = False
    resets_seen: int = 0
    statusword: int | None = None
    torque_permille: int = 0
    position: int = 0
    tpdo1_s: float | None = None
    velocity: int = 0
    current_permille: int = 0
    tpdo2_s: float | None = None
    rated_torque_mnm: int | None = None
    mode_display: int | None = None
    emcy: list[tuple[float, int, int, bytes]] = field(default_factory=list)
    sdo_queue: deque[SdoRequest] = field(default_factory=deque)
    sdo_pending: SdoRequest | None = None
    sdo_error: str | None = None
    fault_reset_edge: bool = False

    @property
    def cia402(self) -> Cia402State | None:
        return None if self.statusword is None else cia402_state(self.statusword)

    @property
    def enabled(self) -> bool:
        return self.cia402 is Cia402State.OPERATION_ENABLED


class MasterEvent:
    def __init__(self, kind: str, node_id: int, detail: int = 0) -> None:
        self.kind = kind  # "lost", "reset", "emcy", "config_failed"
        self.node_id = node_id
        self.detail = detail


class CanopenMaster:
    def __init__(
        self,
        params: BusParams,
        drives: dict[int, str],
        send: Callable[[Frame], bool],
        limits_nm: dict[int, float] | None = None,
    ) -> None:
        self.p = params
        self.send = send
        #: each drive's torque cap (N m), written to its 0x6072 at configuration
        self.limits_nm = limits_nm or {}
        self.drives = {node: DriveProxy(node, name) for node, name in drives.items()}
        self.rejected_frames = 0
        self.started = False  # NMT start sent
        self.enable_wanted = False
        self.events: list[MasterEvent] = []
        self.sdo_aborts = 0
        self.sdo_timeouts = 0

    # -- receive ------------------------------------------------------------------------------
    def on_frame(self, msg: Frame, now_s: float) -> bool:
        """Handle a frame; False if it is none of the master's (the caller decides)."""
        if msg.is_extended_id or msg.is_remote_frame:
            return False
        cob = msg.arbitration_id
        node = node_of(cob)
        drive = self.drives.get(node)
        if drive is None:
            return False
        code = function_code(cob)
        data = bytes(msg.data)
        handler = _HANDLERS.get(code)
        if handler is None:
            return False
        if not handler(self, drive, data, now_s):
            self.rejected_frames += 1
        return True

    def _on_heartbeat(self, drive: DriveProxy, data: bytes, now_s: float) -> bool:
        if len(data) != HEARTBEAT_LENGTH:
            return False
        state = data[0]
        if state == NmtState.INITIALISING and drive.phase is not DrivePhase.WAITING:
            # boot-up while in use: the drive reset and forgot its configuration
            drive.resets_seen += 1
            self.events.append(MasterEvent("reset", drive.node_id))
            self._forget(drive)
        drive.nmt_state = state
        drive.heard_s = now_s
        if drive.lost:
            drive.lost = False
        if drive.phase is DrivePhase.WAITING:
            self._configure(drive, now_s)
        elif (
            self.started
            and state == NmtState.PRE_OPERATIONAL
            and drive.phase
            in (
                DrivePhase.CONFIGURED,
                DrivePhase.ENABLING,
                DrivePhase.ENABLED,
            )
        ):
            self._nmt(NmtCommand.START, drive.node_id)  # it fell back (reset comm): restart
        return True

    def _on_tpdo1(self, drive: DriveProxy, data: bytes, now_s: float) -> bool:
        if len(data) != TPDO1.size:
            return False
        drive.statusword, drive.torque_permille, drive.position = TPDO1.unpack(data)
        drive.tpdo1_s = now_s
        return True

    def _on_tpdo2(self, drive: DriveProxy, data: bytes, now_s: float) -> bool:
        if len(data) != TPDO2.size:
            return False
        drive.velocity, drive.current_permille = TPDO2.unpack(data)
        drive.tpdo2_s = now_s
        return True

    def _on_emcy(self, drive: DriveProxy, data: bytes, now_s: float) -> bool:
        if len(data) != EMCY.size:
            return False
        code, register, extra = EMCY.unpack(data)
        drive.emcy.append((now_s, code, register, extra))
        self.events.append(MasterEvent("emcy", drive.node_id, code))
        return True

    def _on_sdo(self, drive: DriveProxy, data: bytes, now_s: float) -> bool:
        request = drive.sdo_pending
        if len(data) != SDO_LENGTH or request is None:
            return False
        command, index, subindex = SDO_HEADER.unpack_from(data)
        if (index, subindex) != (request.index, request.subindex):
            return False
        if command == SCS_ABORT:
            code = int.from_bytes(data[4:8], "little")
            self.sdo_aborts += 1
            self._sdo_failed(drive, f"SDO abort 0x{code:08X} on 0x{index:04X}:{subindex}")
            return True
        if request.value is not None:
            if command != SCS_DOWNLOAD_RESPONSE:
                return False
            result = None
        else:
            if command & SCS_UPLOAD_EXPEDITED_MASK != SCS_UPLOAD_EXPEDITED:
                return False
            size = 4 - ((command >> UPLOAD_UNUSED_SHIFT) & UPLOAD_UNUSED_MASK)
            result = int.from_bytes(data[4 : 4 + size], "little", signed=request.signed)
        drive.sdo_pending = None
        request.on_done(result)
        self._sdo_next(drive, now_s)
        return True

    # -- configuration ------------------------------------------------------------------------
    def _configure(self, drive: DriveProxy, now_s: float) -> None:
        drive.phase = DrivePhase.CONFIGURING
        drive.sdo_error = None
        mode = self.p.operation_mode

        def check_mode(value: int | None) -> None:
            drive.mode_display = value
            if value != mode:
                self._sdo_failed(drive, f"0x6061 reads {value}, wanted mode {mode}")

        def rated(value: int | None) -> None:
            if not value or value <= 0:
                self._sdo_failed(drive, f"0x6076 rated torque reads {value}")
                return
            drive.rated_torque_mnm = value
            limit_nm = self.limits_nm.get(drive.node_id)
            if limit_nm is None:
                configured(None)
                return
            limit = abs(self.permille(drive, limit_nm))
            self._sdo(drive, OD_MAX_TORQUE, 0, limit, 2, False, configured)

        def configured(_value: int | None) -> None:
            if drive.phase is DrivePhase.CONFIGURING:
                drive.phase = DrivePhase.CONFIGURED

        self._sdo(drive, OD_MODES_OF_OPERATION, 0, mode, 1, True, lambda _v: None)
        self._sdo(drive, OD_MODES_DISPLAY, 0, None, 1, True, check_mode)
        self._sdo(drive, OD_RATED_TORQUE, 0, None, 4, False, rated)
        self._sdo_next(drive, now_s)

    def _sdo(self, drive, index, subindex, value, size, signed, on_done) -> None:
        drive.sdo_queue.append(SdoRequest(index, subindex, value, size, signed, on_done))

    def _sdo_next(self, drive: DriveProxy, now_s: float) -> None:
        if drive.sdo_pending is not None or not drive.sdo_queue:
            return
        drive.sdo_pending = drive.sdo_queue.popleft()
        self._sdo_send(drive, now_s)

    def _sdo_send(self, drive: DriveProxy, now_s: float) -> None:
        r = drive.sdo_pending
        assert r is not None  # _sdo_next and the retry path send only a pending request
        r.attempts += 1
        r.sent_s = now_s
        if r.value is None:
            payload = SDO_HEADER.pack(CCS_UPLOAD, r.index, r.subindex) + bytes(4)
        else:
            value = r.value.to_bytes(r.size, "little", signed=r.signed).ljust(4, b"\0")
            payload = SDO_HEADER.pack(CCS_DOWNLOAD_EXPEDITED[r.size], r.index, r.subindex) + value
        self.send(data_frame(SDO_RX_BASE + drive.node_id, payload))

    def _sdo_failed(self, drive: DriveProxy, why: str) -> None:
        drive.sdo_pending = None
        drive.sdo_queue.clear()
        drive.sdo_error = why
        drive.phase = DrivePhase.FAILED
        self.events.append(MasterEvent("config_failed", drive.node_id))

    def _forget(self, drive: DriveProxy) -> None:
        drive.phase = DrivePhase.WAITING
        drive.statusword = None
        drive.tpdo1_s = drive.tpdo2_s = None
        drive.sdo_pending = None
        drive.sdo_queue.clear()

    # -- the cycle ----------------------------------------------------------------------------
    def poll(self, now_s: float) -> list[MasterEvent]:
        """SDO timeouts, NMT start, heartbeat watch; returns (and clears) the new events."""
        for drive in self.drives.values():
            r = drive.sdo_pending
            if r is not None and now_s - r.sent_s >= self.p.sdo_timeout_s:
                self.sdo_timeouts += 1
                if r.attempts > self.p.sdo_retries:
                    self._sdo_failed(drive, f"SDO timeout on 0x{r.index:04X}:{r.subindex}")
                else:
                    self._sdo_send(drive, now_s)
            if (
                drive.heard_s is not None
                and not drive.lost
                and now_s - drive.heard_s > self.p.drive_heartbeat_timeout_s
            ):
                drive.lost = True
                self.events.append(MasterEvent("lost", drive.node_id))
        if not self.started and all(d.phase is DrivePhase.CONFIGURED for d in self.drives.values()):
            self._nmt(NmtCommand.START, NMT_ALL_NODES)
            self.started = True
            for drive in self.drives.values():
                drive.phase = DrivePhase.ENABLING
        if self.started:
            for drive in self.drives.values():
                if drive.phase is DrivePhase.CONFIGURED:  # re-configured after a reset
                    self._nmt(NmtCommand.START, drive.node_id)
                    drive.phase = DrivePhase.ENABLING
                if drive.phase is DrivePhase.ENABLING and drive.enabled:
                    drive.phase = DrivePhase.ENABLED
        events, self.events = self.events, []
        return events

    @property
    def all_connected(self) -> bool:
        """Every drive heard within its heartbeat time."""
        return all(d.heard_s is not None and not d.lost for d in self.drives.values())

    @property
    def all_enabled(self) -> bool:
        return all(d.phase is DrivePhase.ENABLED and d.enabled for d in self.drives.values())

    def sync(self) -> None:
        self.send(data_frame(SYNC, b""))

    def send_targets(self, torques_nm: dict[int, float]) -> None:
        """RPDO1 to every started drive: the controlword its state needs, and its torque."""
        if not self.started:
            return
        for node, drive in self.drives.items():
            if drive.phase not in (DrivePhase.ENABLING, DrivePhase.ENABLED) or drive.lost:
                continue
            controlword = self._controlword(drive)
            permille = 0
            if controlword == CW_ENABLE_OPERATION and drive.enabled:
                permille = self.permille(drive, torques_nm.get(node, 0.0))
            self.send(data_frame(RPDO1_BASE + node, RPDO1.pack(controlword, permille)))

    def _controlword(self, drive: DriveProxy) -> int:
        statusword = drive.statusword
        if not self.enable_wanted or statusword is None:
            return CW_DISABLE_VOLTAGE
        if cia402_state(statusword) is Cia402State.FAULT:
            # a fault reset is the rising edge of bit 7: alternate 0 and 0x80
            drive.fault_reset_edge = not drive.fault_reset_edge
            return CW_FAULT_RESET if drive.fault_reset_edge else CW_DISABLE_VOLTAGE
        return _TOWARD_ENABLED_OF_BITS[statusword & STATUS_MASK_LONG]

    @staticmethod
    def permille(drive: DriveProxy, torque_nm: float) -> int:
        """Per mille of the drive's rated torque 0x6076 (mN m), clamped to +-1000."""
        if not drive.rated_torque_mnm:
            return 0
        value = round_half_even(torque_nm * 1e3 * PERMILLE / drive.rated_torque_mnm)
        return max(-PERMILLE, min(PERMILLE, value))

    @staticmethod
    def torque_nm(drive: DriveProxy, permille: int) -> float:
        if not drive.rated_torque_mnm:
            return 0.0
        return permille * drive.rated_torque_mnm / (1e3 * PERMILLE)

    def disable_all(self) -> None:
        """Safe state: every drive gets "disable voltage" (torque off) from the next cycle."""
        self.enable_wanted = False

    def enable_all(self) -> None:
        self.enable_wanted = True

    def _nmt(self, command: NmtCommand, node: int) -> None:
        self.send(data_frame(NMT, NMT_FRAME.pack(command, node)))


_HANDLERS: Final = {
    HEARTBEAT_BASE: CanopenMaster._on_heartbeat,
    TPDO1_BASE: CanopenMaster._on_tpdo1,
    TPDO2_BASE: CanopenMaster._on_tpdo2,
    EMCY_BASE: CanopenMaster._on_emcy,
    SDO_TX_BASE: CanopenMaster._on_sdo,
}

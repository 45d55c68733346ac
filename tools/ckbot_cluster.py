"""Host side of CKBot: a cluster of modules on any python-can bus, in the spirit of CKBot's own.

Host software, so it lives in tools/ (on top of the layers), not in firmware/ (it never runs on a
module) nor in busdrivers/ (it is not a bus): it needs only a python-can bus and the protocol
codec in `canbench.firmware.ckbot.protocol`. The same class runs

- in lockstep: blocking calls (`discover`, `get_pos`, SDO reads and writes) wait in
  `bus.recv(timeout)`, which on the simulated wire runs virtual time forward;
- inside the simulation, as a node's logic: a kernel task calls `poll()` (never blocks) and
  uses the non-blocking calls (`set_pos`, `set_speed`, `go_slack`, `request_*`, cached status);
- on a real adapter: the same, with the wall clock as its clock.

Modules are discovered from their heartbeats and named by node id; a module not heard from for
`drop_after_s` (2.0 s, as CKBot's host does) is dropped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from canbench.firmware.canopen import sdo_abort
from canbench.firmware.ckbot.protocol import (
    COMMAND_BASE,
    EMCY,
    EMCY_BASE,
    FUNCTION_MASK,
    HEARTBEAT_BASE,
    NMT,
    NMT_ID,
    SDO,
    SDO_ABORT,
    SDO_REQUEST_BASE,
    SDO_RESPONSE_BASE,
    SDO_SCS_DOWNLOAD,
    SDO_SCS_UPLOAD,
    STATUS,
    STATUS_BASE,
    STATUS_PERIOD_INDEX,
    STATUS_PERIOD_SUBINDEX,
    ErrorFlag,
    ModuleType,
    NmtCommand,
    NmtState,
    check_node_id,
    expedited_data,
    node_of,
    position_command,
    sdo_download_request,
    sdo_upload_request,
    slack_command,
    speed_command,
)
from canbench.tools.host_send import queued

DROP_AFTER_S = 2.0  # CKBot host: a module silent for 2.0 s is gone
SDO_TIMEOUT_S = 0.1  # assumed: a module answers within a few of its 10 ms loops
OD_TYPE = 0x1000
OD_MEASURED_POSITION = 0x1051
OD_MEASURED_TORQUE = 0x1052
OD_STATUS_PERIOD = (STATUS_PERIOD_INDEX, STATUS_PERIOD_SUBINDEX)
NO_ANGLE_CDEG = 9001
MIN_WAIT_S = 1e-6  # below this a wait is over (float clocks: do not spin on a rounding rest)
KNOWN_TYPES = frozenset(t.value for t in ModuleType)


class ClusterError(ValueError):
    """A host request that cannot be met: unknown module, timeout, or the module's SDO abort."""


class SdoAbortError(ClusterError):
    def __init__(self, node_id: int, index: int, subindex: int, code: int) -> None:
        name = sdo_abort.ABORT_NAMES.get(code, "unknown")
        super().__init__(
            f"module {node_id}: SDO 0x{index:04X}:{subindex} aborted, 0x{code:08X} ({name})"
        )
        self.node_id = node_id
        self.index = index
        self.subindex = subindex
        self.code = code


@dataclass
class ModuleInfo:
    """What the host knows about one module, from its heartbeats, status and EMCY frames."""

    node_id: int
    kind: ModuleType | int
    nmt_state: int
    errors: ErrorFlag
    first_seen_s: float
    last_seen_s: float
    heartbeats: int = 0
    position_deg: float | None = None  # from the status message
    speed_rpm: float | None = None
    torque_nm: float | None = None
    mode: int | None = None
    status_at_s: float | None = None
    emcy: list[tuple[float, int, bytes]] = field(default_factory=list)


@dataclass
class _PendingSdo:
    index: int
    subindex: int
    sent_s: float
    callback: Callable[[bytes | None, int | None], None] | None = None
    reply: bytes | None = None
    abort: int | None = None
    done: bool = False


def _default_clock(bus: can.BusABC) -> Callable[[], float]:
    kernel = getattr(bus, "kernel", None)
    if kernel is not None:
        return lambda: kernel.now_s  # the simulated wire: virtual time
    return time.monotonic  # a real adapter: the host's own clock


class Cluster:
    def __init__(
        self,
        bus: can.BusABC,
        *,
        drop_after_s: float = DROP_AFTER_S,
        sdo_timeout_s: float = SDO_TIMEOUT_S,
        clock: Callable[[], float] | None = None,
    ) -> None:
        if not drop_after_s > 0:
            raise ClusterError(f"drop_after_s must be positive, got {drop_after_s}")
        self.bus = bus
        self.drop_after_s = drop_after_s
        self.sdo_timeout_s = sdo_timeout_s
        self.clock = clock or _default_clock(bus)
        self.modules: dict[int, ModuleInfo] = {}
        self.dropped: list[tuple[float, int]] = []
        self.discovered: list[tuple[float, int]] = []
        self.rejected_frames = 0
        self.tx_failures = 0
        self.on_discover: Callable[[ModuleInfo], None] | None = None
        self.on_drop: Callable[[int], None] | None = None
        self.on_emcy: Callable[[int, int, bytes], None] | None = None
        self._pending: dict[int, _PendingSdo] = {}

    # -- receiving ----------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> int:
        """Handle every frame waiting (waiting up to `timeout_s` for the first); drop the silent."""
        handled = 0
        msg = self.bus.recv(timeout_s)
        while msg is not None:
            self.on_message(msg)
            handled += 1
            msg = self.bus.recv(0.0)
        self.check_drops()
        return handled

    def on_message(self, msg: can.Message) -> None:
        """Feed one received frame (also usable as a python-can Listener callback)."""
        try:
            self._dispatch(msg)
        except Exception:  # noqa: BLE001 - a bad frame must not take the host down
            self.rejected_frames += 1

    def _dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        arbitration_id = msg.arbitration_id
        function = arbitration_id & FUNCTION_MASK
        node_id = node_of(arbitration_id)
        if node_id == 0:
            return
        data = bytes(msg.data)
        now = self.clock()
        if function == HEARTBEAT_BASE:
            self._on_heartbeat(node_id, data, now)
        elif function == STATUS_BASE:
            self._on_status(node_id, data, now)
        elif function == SDO_RESPONSE_BASE:
            self._on_sdo(node_id, data)
        elif function == EMCY_BASE:
            self._on_emcy(node_id, data, now)

    def _on_heartbeat(self, node_id: int, data: bytes, now: float) -> None:
        if len(data) < 1:
            self.rejected_frames += 1
            return
        state = data[0]
        kind = data[1] if len(data) > 1 else 0
        errors = ErrorFlag(data[2] & 0xFF) if len(data) > 2 else ErrorFlag.NONE
        info = self.modules.get(node_id)
        if info is None:
            kind = ModuleType(kind) if kind in KNOWN_TYPES else kind
            info = ModuleInfo(node_id, kind, state, errors, now, now)
            self.modules[node_id] = info
            self.discovered.append((now, node_id))
            if self.on_discover is not None:
                self.on_discover(info)
        info.nmt_state = state
        info.errors = errors
        info.last_seen_s = now
        if state != NmtState.INITIALISING:
            info.heartbeats += 1

    def _on_status(self, node_id: int, data: bytes, now: float) -> None:
        info = self.modules.get(node_id)
        if info is None or len(data) != STATUS.size:
            self.rejected_frames += 1
            return
        value, torque_mnm, mode, errors = STATUS.unpack(data)
        info.mode = mode
        info.errors = ErrorFlag(errors)
        info.torque_nm = torque_mnm / 1000.0
        info.status_at_s = now
        if info.kind == ModuleType.WHEEL:
            info.speed_rpm = value / 45.0
        else:
            info.position_deg = None if value == NO_ANGLE_CDEG else value / 100.0

    def _on_emcy(self, node_id: int, data: bytes, now: float) -> None:
        if len(data) != EMCY.size:
            self.rejected_frames += 1
            return
        code, _register, detail = EMCY.unpack(data)
        info = self.modules.get(node_id)
        if info is not None:
            info.emcy.append((now, code, detail))
        if self.on_emcy is not None:
            self.on_emcy(node_id, code, detail)

    def _on_sdo(self, node_id: int, data: bytes) -> None:
        pending = self._pending.get(node_id)
        if pending is None or len(data) != SDO.size:
            self.rejected_frames += 1
            return
        command, index, subindex, payload = SDO.unpack(data)
        if (index, subindex) != (pending.index, pending.subindex):
            self.rejected_frames += 1
            return
        if command == SDO_ABORT:
            pending.abort = int.from_bytes(payload, "little")
        elif command & 0xE0 == SDO_SCS_UPLOAD:
            pending.reply = expedited_data(command, payload)
        elif command & 0xE0 == SDO_SCS_DOWNLOAD:
            pending.reply = b""
        else:
            self.rejected_frames += 1
            return
        self._finish(node_id, pending)

    def _finish(self, node_id: int, pending: _PendingSdo) -> None:
        pending.done = True
        del self._pending[node_id]
        if pending.callback is not None:
            pending.callback(pending.reply, pending.abort)

    def check_drops(self) -> list[int]:
        """Drop every module silent for more than `drop_after_s`; expire stale SDO requests."""
        now = self.clock()
        gone = [n for n, m in self.modules.items() if now - m.last_seen_s > self.drop_after_s]
        for node_id in gone:
            del self.modules[node_id]
            self.dropped.append((now, node_id))
            if self.on_drop is not None:
                self.on_drop(node_id)
        for node_id, pending in list(self._pending.items()):
            if now - pending.sent_s > self.sdo_timeout_s:
                pending.abort = sdo_abort.SDO_PROTOCOL_TIMED_OUT
                self._finish(node_id, pending)
        return gone

    # -- commands (never block) ---------------------------------------------------------------
    def _send(self, arbitration_id: int, data: bytes) -> bool:
        if queued(self.bus, arbitration_id, data):
            return True
        self.tx_failures += 1
        return False

    def _module(self, node_id: int) -> ModuleInfo:
        check_node_id(node_id)
        info = self.modules.get(node_id)
        if info is None:
            raise ClusterError(f"no module {node_id} on the bus (known: {sorted(self.modules)})")
        return info

    def set_pos(self, node_id: int, degrees: float) -> bool:
        """Position command in degrees, clamped to +-90 (CKBot's +-9000 centidegrees)."""
        self._module(node_id)
        if not math.isfinite(degrees):
            raise ClusterError(f"module {node_id}: position must be a finite number of degrees")
        return self._send(COMMAND_BASE + node_id, position_command(degrees))

    def go_slack(self, node_id: int) -> bool:
        self._module(node_id)
        return self._send(COMMAND_BASE + node_id, slack_command())

    def set_speed(self, node_id: int, rpm: float) -> bool:
        """Motor-mode speed in RPM, sent as RPM x 45 clamped to +-9000."""
        info = self._module(node_id)
        if info.kind == ModuleType.SERVO:
            raise ClusterError(f"module {node_id} is a servo module: it has no motor mode")
        if not math.isfinite(rpm):
            raise ClusterError(f"module {node_id}: speed must be a finite number of rpm")
        return self._send(COMMAND_BASE + node_id, speed_command(rpm))

    def nmt(self, command: NmtCommand, node_id: int = 0) -> bool:
        return self._send(NMT_ID, NMT.pack(command, node_id))

    def request(
        self,
        node_id: int,
        index: int,
        subindex: int = 0,
        data: bytes | None = None,
        callback: Callable[[bytes | None, int | None], None] | None = None,
    ) -> _PendingSdo:
        """Start an SDO read (data None) or write; the answer comes through `poll`."""
        check_node_id(node_id)
        if node_id in self._pending:
            raise ClusterError(f"module {node_id}: an SDO transfer is already in progress")
        payload = (
            sdo_upload_request(index, subindex)
            if data is None
            else sdo_download_request(index, subindex, data)
        )
        pending = _PendingSdo(index, subindex, self.clock(), callback)
        self._pending[node_id] = pending
        if not self._send(SDO_REQUEST_BASE + node_id, payload):
            del self._pending[node_id]
            raise ClusterError(f"module {node_id}: the bus refused the SDO request")
        return pending

    # -- blocking calls (lockstep or a real bus) ----------------------------------------------
    def discover(self, duration_s: float = 1.1) -> list[int]:
        """Listen for heartbeats for `duration_s` (one heartbeat period and a bit)."""
        end = self.clock() + duration_s
        while (remaining := end - self.clock()) > MIN_WAIT_S:
            self._poll_waiting(remaining, "discover")
        return sorted(self.modules)

    def _poll_waiting(self, timeout_s: float, what: str) -> None:
        """poll() that must make progress: a bus that cannot wait is an error, not a spin."""
        before = self.clock()
        if self.poll(timeout_s) == 0 and self.clock() == before:
            raise ClusterError(
                f"{what} blocks, and this bus cannot wait (inside a simulation event?): "
                "use the non-blocking calls and poll() there"
            )

    def _wait(self, node_id: int, pending: _PendingSdo) -> bytes:
        end = pending.sent_s + self.sdo_timeout_s
        while not pending.done:
            remaining = end - self.clock()
            if remaining <= MIN_WAIT_S:
                self.check_drops()
                break
            try:
                self._poll_waiting(remaining, f"module {node_id}: a blocking SDO transfer")
            except ClusterError:
                self._pending.pop(node_id, None)
                raise
        if not pending.done:
            self._pending.pop(node_id, None)
            pending.abort = sdo_abort.SDO_PROTOCOL_TIMED_OUT
        if pending.abort is not None:
            raise SdoAbortError(node_id, pending.index, pending.subindex, pending.abort)
        return pending.reply or b""

    def sdo_read(self, node_id: int, index: int, subindex: int = 0) -> bytes:
        return self._wait(node_id, self.request(node_id, index, subindex))

    def sdo_write(self, node_id: int, index: int, subindex: int, data: bytes) -> None:
        self._wait(node_id, self.request(node_id, index, subindex, data))

    def get_pos(self, node_id: int) -> float:
        """Measured position in degrees (object 0x1051), read now."""
        self._module(node_id)
        data = self.sdo_read(node_id, OD_MEASURED_POSITION)
        return int.from_bytes(data[:2], "little", signed=True) / 100.0

    def get_torque(self, node_id: int) -> float:
        """Measured output torque in N m (object 0x1052, from the module's current sense)."""
        self._module(node_id)
        data = self.sdo_read(node_id, OD_MEASURED_TORQUE)
        return int.from_bytes(data[:2], "little", signed=True) / 1000.0

    def get_type(self, node_id: int) -> str:
        self._module(node_id)
        return self.sdo_read(node_id, OD_TYPE).decode("ascii", "replace")

    def set_status_period(self, node_id: int, period_ms: int) -> None:
        index, subindex = OD_STATUS_PERIOD
        self.sdo_write(node_id, index, subindex, int(period_ms).to_bytes(2, "little"))

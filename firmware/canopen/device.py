"""One CANopen device on an MCU's CAN controller: the services of this package, wired together.

`CanopenDevice.poll()` is the body of the node's communication task: it drains the RX FIFO,
hands each frame to its service by COB-ID and runs the heartbeat producer and consumer on the
MCU's clock. The controller's acceptance filters pass only the COB-IDs this device consumes, so
traffic of other nodes never reaches the FIFO (as on an MCU with hardware filters).

What each NMT state lets through (CiA 301 table 85):
    PRE-OPERATIONAL  NMT, SYNC, SDO, heartbeat, EMCY          (PDOs refused)
    OPERATIONAL      all of the above plus PDOs
    STOPPED          NMT and heartbeat only                   (SDO, SYNC, PDO refused, no EMCY)
Frames refused by rule or malformed are counted in `rejected_frames`; none raises.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Final

from canbench.firmware.canopen import cob_id
from canbench.firmware.canopen.emcy import EmcyProducer
from canbench.firmware.canopen.heartbeat import HeartbeatConsumer, HeartbeatProducer
from canbench.firmware.canopen.nmt_slave import NmtSlave, NmtState
from canbench.firmware.canopen.object_dictionary import ObjectDictionary
from canbench.firmware.canopen.pdo import COB_ID_MASK_11BIT, Rpdo, Tpdo, build_pdos
from canbench.firmware.canopen.sdo_abort import CANNOT_TRANSFER_DEVICE_STATE, SdoAbort
from canbench.firmware.canopen.sdo_server import SdoServer
from canbench.firmware.runtime.hal.can import Frame, data_frame
from canbench.firmware.runtime.mcu import Mcu

DEVICE_TYPE: Final = 0x1000
ERROR_REGISTER: Final = 0x1001
COB_ID_SYNC: Final = 0x1005
CONSUMER_HEARTBEAT_TIME: Final = 0x1016
PRODUCER_HEARTBEAT_TIME: Final = 0x1017
IDENTITY: Final = 0x1018
ERROR_CODE_402: Final = 0x603F
COMMUNICATION_AREA: Final = (0x1000, 0x1FFF)
SYNC_MAX_LENGTH: Final = 1  # SYNC carries no data or a 1-byte counter
BOOT_UP: Final = bytes([NmtState.INITIALISING])
EMCY_PDO_LENGTH: Final = 0x8210  # PDO not processed due to length error
EMCY_REGISTER_COMMUNICATION: Final = 0x10
STANDARD_MASK: Final = 0x7FF


class CanopenDevice:
    def __init__(
        self,
        mcu: Mcu,
        node_id: int,
        eds_path: Path | str,
        *,
        config_locked: Callable[[], bool] = lambda: False,
        on_sync: Callable[[], None] | None = None,
        on_heartbeat_lost: Callable[[int], None] | None = None,
        on_nmt_state: Callable[[NmtState, NmtState], None] | None = None,
        on_reset_node: Callable[[], None] | None = None,
    ) -> None:
        """`on_sync` runs at every SYNC in OPERATIONAL after the RPDOs are applied and before
        the TPDOs are sampled: the application publishes its values there."""
        self.mcu = mcu
        self._can = mcu.can  # the MCU's controller peripheral: there for the MCU's lifetime
        self.node_id = cob_id.check_node_id(node_id)
        self.od = ObjectDictionary(eds_path, node_id)
        self._config_locked = config_locked
        self._on_sync = on_sync
        self._on_heartbeat_lost = on_heartbeat_lost
        self._on_nmt_state = on_nmt_state
        self._on_reset_node = on_reset_node
        self.rejected_frames = 0
        #: exceptions the receive path caught: a firmware bug, never a rule (stays 0 in fuzzing)
        self.internal_errors = 0
        self.tx_failed = 0
        self.syncs = 0
        self._halted = False
        self.rpdos: list[Rpdo] = []
        self.tpdos: list[Tpdo] = []
        self.sdo = SdoServer(self.od)
        self.emcy = EmcyProducer(self._send_emcy, lambda: mcu.now_s, self._mirror_error)
        self.nmt = NmtSlave(
            node_id,
            on_state_change=self._nmt_changed,
            on_reset_node=self._reset_node,
            on_reset_communication=self._reset_communication,
        )
        self.heartbeat = HeartbeatProducer(self._send_heartbeat, 0)
        self.consumer = HeartbeatConsumer(self._heartbeat_lost)
        self._sdo_tx = cob_id.SDO_TX_BASE + node_id
        self._sdo_rx = cob_id.SDO_RX_BASE + node_id
        self._emcy_cob = cob_id.EMCY_BASE + node_id
        self._heartbeat_cob = cob_id.HEARTBEAT_BASE + node_id
        self._init_communication()

    # -- set-up ---------------------------------------------------------------------------------
    def _init_communication(self) -> None:
        od = self.od
        od.restore_defaults(*COMMUNICATION_AREA)
        self.heartbeat.set_period_ms(int(od.get(PRODUCER_HEARTBEAT_TIME)))
        od.set_hook(PRODUCER_HEARTBEAT_TIME, 0, lambda v: self.heartbeat.set_period_ms(int(v)))
        od.set_hook(COB_ID_SYNC, 0, self._write_sync_cob)
        self.rpdos, self.tpdos = build_pdos(od, self._config_locked, self._rebuild_routes)
        self._consumer_subs = range(1, int(od.get(CONSUMER_HEARTBEAT_TIME, 0)) + 1)
        for sub in self._consumer_subs:
            od.set_hook(CONSUMER_HEARTBEAT_TIME, sub, self._consumer_hook(sub))
        self._configure_consumer({})
        self._send(self._heartbeat_cob, BOOT_UP)
        self.nmt.state = NmtState.INITIALISING
        self.nmt.boot_complete()

    def _consumer_hook(self, sub: int) -> Callable[[int | float], None]:
        def hook(value: int | float) -> None:
            if self._config_locked():
                raise SdoAbort(CANNOT_TRANSFER_DEVICE_STATE, "heartbeat supervision locked")
            self._configure_consumer({sub: int(value)})

        return hook

    def _configure_consumer(self, override: dict[int, int]) -> None:
        entries = [
            override.get(sub, int(self.od.get(CONSUMER_HEARTBEAT_TIME, sub)))
            for sub in self._consumer_subs
        ]
        self.consumer.configure(entries)
        self._rebuild_routes()

    def _write_sync_cob(self, value: int | float) -> None:
        self._rebuild_routes(sync_cob=int(value) & COB_ID_MASK_11BIT)

    def _rebuild_routes(self, sync_cob: int | None = None) -> None:
        if sync_cob is None:
            sync_cob = int(self.od.get(COB_ID_SYNC)) & COB_ID_MASK_11BIT
        routes: dict[int, Callable[[Frame], None]] = {
            cob_id.NMT: self._rx_nmt,
            sync_cob: self._rx_sync,
            self._sdo_rx: self._rx_sdo,
        }
        for node in self.consumer.watched_nodes:
            routes[cob_id.HEARTBEAT_BASE + node] = self._rx_heartbeat
        self._rpdo_by_cob = {p.cob_id: p for p in self.rpdos if p.valid}
        for cob in self._rpdo_by_cob:
            routes[cob] = self._rx_rpdo
        self._routes = routes
        self._can.set_filters(
            [{"can_id": cob, "can_mask": STANDARD_MASK, "extended": False} for cob in routes]
        )

    # -- the communication task -------------------------------------------------------------------
    def poll(self) -> None:
        """Drain the RX FIFO, then run the heartbeat producer and consumer."""
        can_peripheral = self._can
        while not self._halted and (msg := can_peripheral.receive()) is not None:
            self._dispatch(msg)
        if self._halted:
            return
        now_s = self.mcu.now_s
        self.heartbeat.poll(now_s, self.nmt.state)
        self.consumer.poll(now_s)

    def _dispatch(self, msg: Frame) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            self.rejected_frames += 1
            return
        handler = self._routes.get(msg.arbitration_id)
        if handler is None:
            self.rejected_frames += 1  # passed a stale filter: not ours any more
            return
        try:
            handler(msg)
        except Exception:  # noqa: BLE001 - a firmware bug must not escape the receive path
            self.internal_errors += 1
            self.rejected_frames += 1

    def _rx_nmt(self, msg: Frame) -> None:
        if not self.nmt.on_command(bytes(msg.data)):
            self.rejected_frames += 1

    def _rx_sync(self, msg: Frame) -> None:
        state = self.nmt.state
        if state is NmtState.STOPPED or msg.dlc > SYNC_MAX_LENGTH:
            self.rejected_frames += 1
            return
        self.syncs += 1
        if state is not NmtState.OPERATIONAL:
            return
        for rpdo in self.rpdos:
            rpdo.on_sync()
        if self._on_sync is not None:
            self._on_sync()
        for tpdo in self.tpdos:
            if tpdo.valid:
                payload = tpdo.on_sync()
                if payload is not None:
                    self._send(tpdo.cob_id, payload)

    def _rx_sdo(self, msg: Frame) -> None:
        if self.nmt.state is NmtState.STOPPED:
            self.rejected_frames += 1
            return
        aborts_before = self.sdo.aborts_sent
        response = self.sdo.on_request(bytes(msg.data))
        if self.sdo.aborts_sent != aborts_before:
            self.rejected_frames += 1  # a request answered with an abort was refused
        if response is not None:
            self._send(self._sdo_tx, response)

    def _rx_rpdo(self, msg: Frame) -> None:
        if self.nmt.state is not NmtState.OPERATIONAL:
            self.rejected_frames += 1
            return
        rpdo = self._rpdo_by_cob[msg.arbitration_id]
        if not rpdo.on_frame(bytes(msg.data)):
            self.rejected_frames += 1
            self.emcy.signal(EMCY_PDO_LENGTH, EMCY_REGISTER_COMMUNICATION, source=rpdo.number)

    def _rx_heartbeat(self, msg: Frame) -> None:
        if msg.dlc != 1:
            self.rejected_frames += 1
            return
        node = msg.arbitration_id - cob_id.HEARTBEAT_BASE
        self.consumer.on_heartbeat(node, msg.data[0], self.mcu.now_s)

    # -- services' outputs ----------------------------------------------------------------------
    def _send(self, arbitration_id: int, data: bytes) -> bool:
        ok = self._can.send(data_frame(arbitration_id, data))
        if not ok:
            self.tx_failed += 1
        return ok

    def _send_heartbeat(self, state: int) -> None:
        self._send(self._heartbeat_cob, bytes([state]))

    def _send_emcy(self, payload: bytes) -> bool:
        return self._send(self._emcy_cob, payload)

    def _mirror_error(self, register: int, code: int) -> None:
        self.od.set(ERROR_REGISTER, 0, register)
        if (ERROR_CODE_402, 0) in self.od:
            self.od.set(ERROR_CODE_402, 0, code)

    def _heartbeat_lost(self, node_id: int) -> None:
        if self._on_heartbeat_lost is not None:
            self._on_heartbeat_lost(node_id)

    def _nmt_changed(self, previous: NmtState, state: NmtState) -> None:
        self.emcy.enabled = state is not NmtState.STOPPED
        if self._on_nmt_state is not None:
            self._on_nmt_state(previous, state)

    def _reset_node(self) -> None:
        self._halted = True
        if self._on_reset_node is not None:
            self._on_reset_node()
        else:
            self.mcu.reset("NMT reset node")

    def _reset_communication(self) -> None:
        self._init_communication()

    @property
    def operational(self) -> bool:
        return self.nmt.state is NmtState.OPERATIONAL

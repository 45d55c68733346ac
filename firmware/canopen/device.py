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

CiA 301 details kept here, each where the EDS has the object:
- SYNC (0x1005 COB-ID, 0x1019 counter overflow): a SYNC carries one counter byte when 0x1019 is
  above 0 and none otherwise; a SYNC of any other length is not processed and raises EMCY 0x8240,
  reset by the next correct SYNC. 0x1006 (communication cycle period, us): no SYNC for 1.5
  periods raises EMCY 0x8100 (as CANopenNode does), reset by the next SYNC.
- RPDO length errors: EMCY 0x8210 (too short) / 0x8220 (too long), reset at the next RPDO of
  the right length; the reset EMCY 0x0000 goes when no error is left.
- 0x1029 sub 1 (error behaviour, communication error = a heartbeat consumer event): 0 enter
  PRE-OPERATIONAL, 1 no change, 2 enter STOPPED.
- 0x1F80 bit 2 (NMT start-up, CANopenNode's convention for a slave): the node starts itself and
  enters OPERATIONAL after its boot-up message.
- reset communication restores the communication parameters; read-only objects (the serial
  number 0x1018:04, the error register) and the EMCY producer's active errors stay.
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
from canbench.firmware.canopen.pdo import COB_ID_MASK_11BIT, RTR_SYNC, Rpdo, Tpdo, build_pdos
from canbench.firmware.canopen.sdo_abort import CANNOT_TRANSFER_DEVICE_STATE, SdoAbort
from canbench.firmware.canopen.sdo_server import SDO_SERVER_TIMEOUT_S, SdoServer
from canbench.firmware.canopen.sync_monitor import SyncMonitor
from canbench.firmware.runtime.hal.can import Frame, data_frame
from canbench.firmware.runtime.mcu import Mcu

DEVICE_TYPE: Final = 0x1000
ERROR_REGISTER: Final = 0x1001
COB_ID_SYNC: Final = 0x1005
CONSUMER_HEARTBEAT_TIME: Final = 0x1016
PRODUCER_HEARTBEAT_TIME: Final = 0x1017
IDENTITY: Final = 0x1018
ERROR_BEHAVIOUR: Final = 0x1029
SUB_COMMUNICATION_ERROR: Final = 1
NMT_STARTUP: Final = 0x1F80
STARTUP_SELF_START: Final = 0x04
ERROR_CODE_402: Final = 0x603F
COMMUNICATION_AREA: Final = (0x1000, 0x1FFF)
ON_ERROR_PRE_OPERATIONAL: Final = 0
ON_ERROR_STOPPED: Final = 2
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
        on_publish: Callable[[], None] | None = None,
        on_reset_communication: Callable[[], None] | None = None,
        heartbeat_tail: Callable[[], bytes] | None = None,
        sdo_timeout_s: float = SDO_SERVER_TIMEOUT_S,
    ) -> None:
        """`on_sync` runs at every SYNC in OPERATIONAL after the RPDOs are applied and before
        the TPDOs are sampled: the application publishes its values there. `on_publish` does
        the same before a TPDO is sampled outside a SYNC (remote frame, event, event timer).
        `heartbeat_tail` gives bytes a node's own protocol appends to the NMT state in its
        boot-up and heartbeat frames (CKBot: module type and error flags)."""
        self.mcu = mcu
        self._can = mcu.can  # the MCU's controller peripheral: there for the MCU's lifetime
        self.node_id = cob_id.check_node_id(node_id)
        self.od = ObjectDictionary(eds_path, node_id)
        self._config_locked = config_locked
        self._on_sync = on_sync
        self._on_heartbeat_lost = on_heartbeat_lost
        self._on_nmt_state = on_nmt_state
        self._on_reset_node = on_reset_node
        self._on_publish = on_publish
        self._on_reset_communication = on_reset_communication
        self._heartbeat_tail = heartbeat_tail
        self.rejected_frames = 0
        #: exceptions the receive path caught: a firmware bug, never a rule (stays 0 in fuzzing)
        self.internal_errors = 0
        self.tx_failed = 0
        self.syncs = 0
        self._halted = False
        self.rpdos: list[Rpdo] = []
        self.tpdos: list[Tpdo] = []
        self.sdo = SdoServer(self.od, sdo_timeout_s)
        self.emcy = EmcyProducer(self._send_emcy, lambda: mcu.now_s, self._mirror_error)
        self.sync = SyncMonitor(self.od, self.emcy)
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
        self.sync.configure()
        self.rpdos, self.tpdos = build_pdos(od, self._config_locked, self._rebuild_routes)
        consumers = (
            int(od.get(CONSUMER_HEARTBEAT_TIME, 0)) if (CONSUMER_HEARTBEAT_TIME, 0) in od else 0
        )
        self._consumer_subs = range(1, consumers + 1)
        for sub in self._consumer_subs:
            od.set_hook(CONSUMER_HEARTBEAT_TIME, sub, self._consumer_hook(sub))
        self._configure_consumer({})
        self._send_heartbeat(NmtState.INITIALISING)  # the boot-up message
        self.nmt.state = NmtState.INITIALISING
        self.nmt.boot_complete()
        if (NMT_STARTUP, 0) in od and int(od.get(NMT_STARTUP)) & STARTUP_SELF_START:
            self.nmt.enter(NmtState.OPERATIONAL)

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
        self._rtr_tpdos = {p.cob_id: p for p in self.tpdos if p.valid and p.rtr_allowed}
        self._event_tpdos = [p for p in self.tpdos if p.valid and p.event_driven]
        self._routes = routes
        accepted = [*routes, *(cob for cob in self._rtr_tpdos if cob not in routes)]
        self._can.set_filters(
            [{"can_id": cob, "can_mask": STANDARD_MASK, "extended": False} for cob in accepted]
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
        self._flush_sdo(self.sdo.poll(now_s))
        state = self.nmt.state
        self.heartbeat.poll(now_s, state)
        self.consumer.poll(now_s)
        if state is NmtState.STOPPED:
            return
        self.sync.poll(now_s)
        if state is NmtState.OPERATIONAL and self._event_tpdos:
            self._send_event_tpdos(now_s)

    def _send_event_tpdos(self, now_s: float) -> None:
        published = False
        for tpdo in self._event_tpdos:
            if tpdo.due(now_s):
                if not published and self._on_publish is not None:
                    self._on_publish()
                    published = True
                self._send(tpdo.cob_id, tpdo.sample())

    def _dispatch(self, msg: Frame) -> None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_fd:
            self.rejected_frames += 1
            return
        if msg.is_remote_frame:
            self._rx_remote(msg)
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

    def _rx_remote(self, msg: Frame) -> None:
        tpdo = self._rtr_tpdos.get(msg.arbitration_id)
        if tpdo is None or self.nmt.state is not NmtState.OPERATIONAL:
            self.rejected_frames += 1
            return
        if tpdo.trans_type != RTR_SYNC and self._on_publish is not None:
            self._on_publish()
        payload = tpdo.on_remote()
        if payload is not None:
            self._send(tpdo.cob_id, payload)

    def _rx_sync(self, msg: Frame) -> None:
        state = self.nmt.state
        if state is NmtState.STOPPED or not self.sync.on_sync(msg.dlc, self.mcu.now_s):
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
        response = self.sdo.on_request(bytes(msg.data), self.mcu.now_s)
        if self.sdo.aborts_sent != aborts_before:
            self.rejected_frames += 1  # a request answered with an abort was refused
        self._flush_sdo(response)

    def _flush_sdo(self, response: bytes | None) -> None:
        """The response, then block segments while the TX queue takes them (the rest waits)."""
        if response is not None:
            self._send(self._sdo_tx, response)
        outbox = self.sdo.outbox
        while outbox and self._can.send(data_frame(self._sdo_tx, outbox[0])):
            outbox.popleft()

    def _rx_rpdo(self, msg: Frame) -> None:
        if self.nmt.state is not NmtState.OPERATIONAL:
            self.rejected_frames += 1
            return
        rpdo = self._rpdo_by_cob[msg.arbitration_id]
        error = rpdo.on_frame(bytes(msg.data))
        if error:
            self.rejected_frames += 1  # (a long one is still used from its first bytes)
        if error != rpdo.length_error:
            self._length_error_changed(rpdo, error)

    def _length_error_changed(self, rpdo: Rpdo, error: int) -> None:
        """EMCY for a new length error; the error reset once no RPDO has the old one."""
        previous, rpdo.length_error = rpdo.length_error, error
        if error:
            self.emcy.signal(error, EMCY_REGISTER_COMMUNICATION, source=rpdo.number)
        if previous and not any(p.length_error == previous for p in self.rpdos):
            self.emcy.clear(previous)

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
        tail = self._heartbeat_tail() if self._heartbeat_tail is not None else b""
        self._send(self._heartbeat_cob, bytes([state]) + tail)

    def _send_emcy(self, payload: bytes) -> bool:
        return self._send(self._emcy_cob, payload)

    def _mirror_error(self, register: int, code: int) -> None:
        self.od.set(ERROR_REGISTER, 0, register)
        if (ERROR_CODE_402, 0) in self.od:
            self.od.set(ERROR_CODE_402, 0, code)

    def _heartbeat_lost(self, node_id: int) -> None:
        if self._on_heartbeat_lost is not None:
            self._on_heartbeat_lost(node_id)
        self._communication_error()

    def _communication_error(self) -> None:
        """What 0x1029 sub 1 says a communication error does to an OPERATIONAL node."""
        if (ERROR_BEHAVIOUR, SUB_COMMUNICATION_ERROR) not in self.od:
            return
        if self.nmt.state is not NmtState.OPERATIONAL:
            return
        behaviour = int(self.od.get(ERROR_BEHAVIOUR, SUB_COMMUNICATION_ERROR))
        if behaviour == ON_ERROR_PRE_OPERATIONAL:
            self.nmt.enter(NmtState.PRE_OPERATIONAL)
        elif behaviour == ON_ERROR_STOPPED:
            self.nmt.enter(NmtState.STOPPED)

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
        if self._on_reset_communication is not None:
            self._on_reset_communication()  # the application's hooks on the communication area

    @property
    def operational(self) -> bool:
        return self.nmt.state is NmtState.OPERATIONAL

"""The CKBot module application: one code base for servo and wheel modules on the MCU runtime.

HAL the module expects (names in `Hal`): adc "current" (current-sense volts), pwm "motor"
(signed duty to the H-bridge), gpio "enable" (bridge enable: low is slack), and either adc
"pot" (a servo module: the joint potentiometer) or qdec "encoder" (a wheel module: output
shaft counts). The hardware present decides the kind; the node id is the module's name.

Tasks, declared here with their rates: the control loop (`loop_period_s`; receive, sample,
check, estimate, control, drive), the heartbeat (object 0x1017, 1 s) and the optional status
message (object 0x1802:05). See `protocol.py` for the frames and `_build_dictionary` for the
objects.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final

from canbench.firmware.ckbot.config import CkbotFirmwareParams, load_firmware_params
from canbench.firmware.ckbot.control import (
    SLACK,
    DriveDemand,
    PositionLoop,
    PotMonitor,
    SpeedLoop,
    TorqueSense,
)
from canbench.firmware.ckbot.object_dictionary import (
    I16,
    STRING4,
    U8,
    U16,
    U32,
    ObjectDictionary,
    OdEntry,
    SdoServer,
)
from canbench.firmware.ckbot.protocol import (
    COMMAND,
    COMMAND_BASE,
    COMMAND_DLC,
    EMCY_BASE,
    ERROR_REGISTER_GENERIC,
    HEARTBEAT,
    HEARTBEAT_BASE,
    NMT,
    NMT_ID,
    POSITION_LIMIT_CDEG,
    POT_FAULTS,
    SDO_REQUEST_BASE,
    SDO_RESPONSE_BASE,
    SLACK_CDEG,
    SPEED_LIMIT,
    SPEED_UNITS_PER_RPM,
    STATUS,
    STATUS_BASE,
    STATUS_PERIOD_INDEX,
    STATUS_PERIOD_SUBINDEX,
    EmcyCode,
    ErrorFlag,
    ModuleMode,
    ModuleType,
    NmtCommand,
    NmtState,
    SdoAbort,
    check_node_id,
    emcy_payload,
)
from canbench.firmware.runtime.hal.can import Frame, data_frame
from canbench.firmware.runtime.mcu import Mcu
from canbench.firmware.runtime.task import FirmwareTask

RAD_S_PER_SPEED_UNIT: Final = 2.0 * math.pi / 60.0 / SPEED_UNITS_PER_RPM
INT16_MAX: Final = 0x7FFF
HEARTBEAT_MIN_MS: Final = 50
STATUS_MIN_MS: Final = 5
PERIOD_MAX_MS: Final = 60_000


def _clamp_i16(value: float) -> int:
    return max(-INT16_MAX, min(INT16_MAX, round(value)))


class CkbotModuleApp:
    def __init__(self, mcu: Mcu, node_id: int, params: CkbotFirmwareParams) -> None:
        self.mcu = mcu
        self.node_id = check_node_id(node_id)
        self.params = params
        hal = mcu.hal
        self.kind = ModuleType.SERVO if "pot" in hal.adc else ModuleType.WHEEL
        if self.kind is ModuleType.WHEEL and "encoder" not in hal.qdec:
            raise ValueError(f"{mcu.name}: a CKBot module needs adc 'pot' or qdec 'encoder'")
        self.pwm = hal.pwm["motor"]
        self.enable = hal.gpio["enable"]
        self.current_adc = hal.adc["current"]
        period_s = params.module.loop_period_s
        alpha = params.module.torque_filter_alpha
        if self.kind is ModuleType.SERVO:
            servo = params.servo
            self.pot_adc = hal.adc["pot"]
            self.monitor = PotMonitor(servo)
            self.position = PositionLoop(servo, period_s)
            self.torque = TorqueSense(
                servo.current_offset_v, servo.current_gain_v_a, servo.torque_per_amp_nm_a, alpha
            )
            self.type_string = servo.type_string
            self.torque_limit_max_nm = servo.torque_limit_max_nm
        else:
            wheel = params.wheel
            self.encoder = hal.qdec["encoder"]
            self.speed = SpeedLoop(wheel, period_s)
            self.torque = TorqueSense(
                wheel.current_offset_v, wheel.current_gain_v_a, wheel.torque_per_amp_nm_a, alpha
            )
            self.type_string = wheel.type_string
            self.torque_limit_max_nm = wheel.torque_limit_max_nm
        # state
        self.nmt_state = NmtState.OPERATIONAL
        self.mode = ModuleMode.SLACK
        limit = params.module.position_limit_cdeg
        self.position_min_cdeg = -limit
        self.position_max_cdeg = limit
        self.target_cdeg = 0
        self.speed_units = 0
        self.errors = ErrorFlag.NONE
        self.rejected_frames = 0
        self.internal_errors = 0
        self.emcy_sent = 0
        self.demand: DriveDemand = SLACK
        self.heartbeat_period_ms = params.module.heartbeat_period_ms
        self.status_period_ms = params.module.status_period_ms
        self.sdo = SdoServer(self._build_dictionary())
        # wire: accept only what is addressed to this module
        exact = 0x7FF
        mcu.can.set_filters(
            [
                {"can_id": NMT_ID, "can_mask": exact, "extended": False},
                {"can_id": COMMAND_BASE + node_id, "can_mask": exact, "extended": False},
                {"can_id": SDO_REQUEST_BASE + node_id, "can_mask": exact, "extended": False},
            ]
        )
        self._send(HEARTBEAT_BASE, HEARTBEAT.pack(NmtState.INITIALISING, self.kind, 0))
        self.loop = mcu.every(period_s, self.step, name="control", cost_s=params.module.loop_cost_s)
        self._heartbeat_task: FirmwareTask | None = None
        self._status_task: FirmwareTask | None = None
        self._start_heartbeat()
        self._start_status()

    # -- the control loop ---------------------------------------------------------------------
    def step(self) -> None:
        """One loop: receive; sample sensors; check; estimate; control; drive."""
        self._receive()
        torque_nm = self.torque.update(self.current_adc.read_volts())
        if self.kind is ModuleType.SERVO:
            demand = self._servo_step(torque_nm)
        else:
            demand = self._wheel_step(torque_nm)
        if self.nmt_state is not NmtState.OPERATIONAL:
            demand = SLACK
        if demand.torque_limited:
            self.errors |= ErrorFlag.TORQUE_LIMIT
        else:
            self.errors &= ~ErrorFlag.TORQUE_LIMIT
        self._drive(demand)

    def _servo_step(self, torque_nm: float) -> DriveDemand:
        volts = self.pot_adc.read_volts()
        new_faults = self.monitor.update(volts)
        if new_faults:
            self._on_pot_fault(new_faults)
        if self.monitor.faults:
            self.position.forget()
            return SLACK
        if not self.monitor.valid:
            return SLACK  # an implausible reading: no torque from it, fault or glitch
        self.position.estimate(self.params.servo.pot_angle_rad(volts))
        if self.mode is not ModuleMode.POSITION:
            return SLACK
        return self.position.control(math.radians(self.target_cdeg / 100.0), torque_nm)

    def _wheel_step(self, torque_nm: float) -> DriveDemand:
        self.speed.estimate(self.encoder.read())
        if self.mode is not ModuleMode.MOTOR:
            self.speed.release()
            return SLACK
        return self.speed.control(self.speed_units * RAD_S_PER_SPEED_UNIT, torque_nm)

    def _drive(self, demand: DriveDemand) -> None:
        self.demand = demand
        if not demand.enabled:
            self.pwm.set_duty(0.0)
            self.enable.write(False)
            return
        self.pwm.set_duty(demand.duty)
        self.enable.write(True)

    def _on_pot_fault(self, new_faults: ErrorFlag) -> None:
        """A broken pot never becomes a torque: go slack, flag it, send the EMCY."""
        self.errors |= new_faults
        self.mode = ModuleMode.SLACK
        self._emcy(EmcyCode.SENSOR, bytes([int(self.errors & POT_FAULTS)]))

    # -- receiving ----------------------------------------------------------------------------
    def _receive(self) -> None:
        for msg in self.mcu.can.drain():
            try:
                self._on_frame(msg)
            except Exception:  # noqa: BLE001 - the receive path must survive anything
                self.internal_errors += 1
                self.rejected_frames += 1

    def _on_frame(self, msg: Frame) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            self.rejected_frames += 1
            return
        arbitration_id = msg.arbitration_id
        data = bytes(msg.data)
        if arbitration_id == NMT_ID:
            self._on_nmt(data)
        elif self.nmt_state is NmtState.STOPPED:
            self.rejected_frames += 1  # a stopped node answers only NMT
        elif arbitration_id == COMMAND_BASE + self.node_id:
            self._on_command(data)
        elif arbitration_id == SDO_REQUEST_BASE + self.node_id:
            response = self.sdo.on_request(data)
            if response[:1] == b"\x80":
                self.rejected_frames += 1
            if response:
                self._send(SDO_RESPONSE_BASE, response)
        else:
            self.rejected_frames += 1

    def _on_nmt(self, data: bytes) -> None:
        if len(data) != NMT.size:
            self.rejected_frames += 1
            return
        command, target = NMT.unpack(data)
        if target not in (0, self.node_id):
            return  # addressed to another node: not ours, not refused
        if command == NmtCommand.START:
            self.nmt_state = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.nmt_state = NmtState.STOPPED
            self.mode = ModuleMode.SLACK
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self.nmt_state = NmtState.PRE_OPERATIONAL
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self.mcu.kernel.call_later(0.0, lambda: self.mcu.reset("nmt reset"))
        else:
            self.rejected_frames += 1

    def _on_command(self, data: bytes) -> None:
        if len(data) != COMMAND_DLC:
            self._refuse(EmcyCode.PDO_LENGTH, data)
            return
        (value,) = COMMAND.unpack(data)
        if value == SLACK_CDEG:
            self.go_slack()
            return
        if self.kind is ModuleType.WHEEL:
            if not -SPEED_LIMIT <= value <= SPEED_LIMIT:
                self._refuse(EmcyCode.PARAMETER, data)
                return
            self._accepted()
            self.speed_units = value
            self.mode = ModuleMode.MOTOR
            return
        if not -POSITION_LIMIT_CDEG <= value <= POSITION_LIMIT_CDEG:
            self._refuse(EmcyCode.PARAMETER, data)
            return
        if self.monitor.faults:
            self.rejected_frames += 1  # no position loop without a pot; the EMCY already said so
            return
        self._accepted()
        self.set_target(value)

    def _accepted(self) -> None:
        self.errors &= ~ErrorFlag.COMMAND_REFUSED

    def _refuse(self, code: EmcyCode, data: bytes) -> None:
        self.rejected_frames += 1
        self.errors |= ErrorFlag.COMMAND_REFUSED
        self._emcy(code, data)

    # -- actions ------------------------------------------------------------------------------
    def set_target(self, centidegrees: int) -> None:
        """Clamp to the position limits (objects 0x1055/0x1056) and hold it."""
        self.target_cdeg = max(self.position_min_cdeg, min(self.position_max_cdeg, centidegrees))
        self.mode = ModuleMode.POSITION

    def go_slack(self) -> None:
        self.mode = ModuleMode.SLACK

    # -- sending ------------------------------------------------------------------------------
    def _send(self, base: int, data: bytes) -> bool:
        return self.mcu.can.send(data_frame(base + self.node_id, data))

    def _emcy(self, code: EmcyCode, detail: bytes) -> None:
        register = ERROR_REGISTER_GENERIC if self.errors & POT_FAULTS else 0
        self.emcy_sent += 1
        self._send(EMCY_BASE, emcy_payload(code, register, detail))

    def send_heartbeat(self) -> None:
        flags = int(self.errors) & 0xFF
        self._send(HEARTBEAT_BASE, HEARTBEAT.pack(self.nmt_state, self.kind, flags))

    def send_status(self) -> None:
        if self.nmt_state is not NmtState.OPERATIONAL:
            return
        self._send(
            STATUS_BASE,
            STATUS.pack(
                self._measured_value(),
                _clamp_i16(self.torque.torque_nm * 1000.0),
                self.mode,
                int(self.errors) & 0xFF,
            ),
        )

    def _measured_value(self) -> int:
        """Status word 0: the pot angle (servo) or the measured speed (wheel)."""
        if self.kind is ModuleType.WHEEL:
            return _clamp_i16(self.speed.speed_rad_s / RAD_S_PER_SPEED_UNIT)
        angle = self.position.angle_rad
        return SLACK_CDEG if angle is None else _clamp_i16(math.degrees(angle) * 100.0)

    def _restart(
        self, task: FirmwareTask | None, period_ms: int, step: Callable[[], None], name: str
    ) -> FirmwareTask | None:
        if task is not None:
            task.stop()
        if period_ms <= 0:
            return None
        return self.mcu.every(period_ms / 1000.0, step, name=name, cost_s=2e-5)

    def _start_heartbeat(self) -> None:
        self._heartbeat_task = self._restart(
            self._heartbeat_task, self.heartbeat_period_ms, self.send_heartbeat, "heartbeat"
        )

    def _start_status(self) -> None:
        self._status_task = self._restart(
            self._status_task, self.status_period_ms, self.send_status, "status"
        )

    def shutdown(self) -> None:
        """The runtime stops the tasks; the bridge goes to its reset state with the outputs."""
        self.demand = SLACK

    # -- object dictionary --------------------------------------------------------------------
    def _build_dictionary(self) -> ObjectDictionary:
        od = ObjectDictionary()
        servo = self.kind is ModuleType.SERVO
        for entry in (
            OdEntry(0x1000, 0, "module type", STRING4, lambda: self.type_string.encode("ascii")),
            OdEntry(0x1001, 0, "error register", U8, self._error_register),
            OdEntry(
                0x1017,
                0,
                "heartbeat time ms",
                U16,
                lambda: self.heartbeat_period_ms,
                self._set_heartbeat,
                0,
                PERIOD_MAX_MS,
            ),
            OdEntry(
                0x1050,
                0,
                "commanded position cdeg",
                I16,
                self._commanded_position,
                self._write_position,
                -POSITION_LIMIT_CDEG,
                SLACK_CDEG,
            ),
            OdEntry(0x1051, 0, "measured position cdeg", I16, self._measured_position),
            OdEntry(
                0x1052,
                0,
                "measured torque mNm",
                I16,
                lambda: _clamp_i16(self.torque.torque_nm * 1000.0),
            ),
            OdEntry(
                0x1053,
                0,
                "motor current mA",
                I16,
                lambda: _clamp_i16(self.torque.current_a * 1000.0),
            ),
            OdEntry(
                0x1054,
                0,
                "torque limit mNm",
                U16,
                self._torque_limit_mnm,
                self._set_torque_limit,
                1,
                round(self.torque_limit_max_nm * 1000.0),
            ),
            OdEntry(
                0x1060,
                0,
                "mode",
                U8,
                lambda: int(self.mode),
                self._set_mode,
                0,
                max(ModuleMode),
            ),
            OdEntry(
                0x1061,
                0,
                "commanded speed rpm*45",
                I16,
                lambda: self.speed_units,
                self._write_speed,
                -SPEED_LIMIT,
                SPEED_LIMIT,
            ),
            OdEntry(
                0x1062,
                0,
                "measured speed rpm*45",
                I16,
                lambda: (
                    _clamp_i16(self.speed.speed_rad_s / RAD_S_PER_SPEED_UNIT)
                    if not servo
                    else _clamp_i16(self.position.speed_rad_s / RAD_S_PER_SPEED_UNIT)
                ),
            ),
            OdEntry(
                0x1070,
                0,
                "error flags",
                U8,
                lambda: int(self.errors) & 0xFF,
                self._clear_errors,
                0,
                0,
            ),
            OdEntry(0x1071, 0, "rejected frames", U32, lambda: self.rejected_frames & 0xFFFFFFFF),
            OdEntry(
                STATUS_PERIOD_INDEX,
                STATUS_PERIOD_SUBINDEX,
                "status period ms",
                U16,
                lambda: self.status_period_ms,
                self._set_status_period,
                0,
                PERIOD_MAX_MS,
            ),
        ):
            od.add(entry)
        if servo:
            for entry in (
                OdEntry(
                    0x1055,
                    0,
                    "position min cdeg",
                    I16,
                    lambda: self.position_min_cdeg,
                    self._set_position_min,
                    -POSITION_LIMIT_CDEG,
                    POSITION_LIMIT_CDEG,
                ),
                OdEntry(
                    0x1056,
                    0,
                    "position max cdeg",
                    I16,
                    lambda: self.position_max_cdeg,
                    self._set_position_max,
                    -POSITION_LIMIT_CDEG,
                    POSITION_LIMIT_CDEG,
                ),
                OdEntry(
                    0x1057,
                    0,
                    "kp mNm/rad",
                    U16,
                    lambda: round(self.position.kp_nm_per_rad * 1e3),
                    self._set_kp,
                    0,
                    20_000,
                ),
                OdEntry(
                    0x1058,
                    0,
                    "kd mNm s/rad",
                    U16,
                    lambda: round(self.position.kd_nm_s_per_rad * 1e3),
                    self._set_kd,
                    0,
                    2_000,
                ),
            ):
                od.add(entry)
        return od

    def _error_register(self) -> int:
        return ERROR_REGISTER_GENERIC if self.errors & POT_FAULTS else 0

    def _commanded_position(self) -> int | SdoAbort:
        if self.kind is ModuleType.WHEEL:
            return SdoAbort.DEVICE_STATE
        return SLACK_CDEG if self.mode is ModuleMode.SLACK else self.target_cdeg

    def _measured_position(self) -> int | SdoAbort:
        if self.kind is ModuleType.WHEEL:
            degrees = math.degrees(self.speed.angle_rad) % 360.0
            return _clamp_i16((degrees - 360.0 if degrees >= 180.0 else degrees) * 100.0)
        if self.monitor.faults or self.position.angle_rad is None:
            return SdoAbort.DEVICE_STATE  # no trustworthy angle: say so, do not invent one
        return _clamp_i16(math.degrees(self.position.angle_rad) * 100.0)

    def _write_position(self, value: int) -> SdoAbort | None:
        if self.kind is ModuleType.WHEEL:
            return SdoAbort.DEVICE_STATE
        if value == SLACK_CDEG:
            self.go_slack()
            return None
        if self.monitor.faults:
            return SdoAbort.DEVICE_STATE
        self.set_target(value)
        return None

    def _write_speed(self, value: int) -> SdoAbort | None:
        if self.kind is ModuleType.SERVO:
            return SdoAbort.DEVICE_STATE  # hard stops: a servo module has no motor mode
        self.speed_units = value
        self.mode = ModuleMode.MOTOR
        return None

    def _set_mode(self, value: int) -> SdoAbort | None:
        mode = ModuleMode(value)
        if mode is ModuleMode.MOTOR and self.kind is ModuleType.SERVO:
            return SdoAbort.DEVICE_STATE
        if mode is ModuleMode.POSITION and self.kind is ModuleType.WHEEL:
            return SdoAbort.DEVICE_STATE
        if mode is ModuleMode.POSITION and self.monitor.faults:
            return SdoAbort.DEVICE_STATE
        if mode is ModuleMode.POSITION and self.position.angle_rad is not None:
            self.set_target(_clamp_i16(math.degrees(self.position.angle_rad) * 100.0))
        self.mode = mode
        return None

    def _torque_limit_mnm(self) -> int:
        loop = self.position if self.kind is ModuleType.SERVO else self.speed
        return round(loop.torque_limit_nm * 1000.0)

    def _set_torque_limit(self, value: int) -> None:
        loop = self.position if self.kind is ModuleType.SERVO else self.speed
        loop.torque_limit_nm = value / 1000.0

    def _set_position_min(self, value: int) -> SdoAbort | None:
        if value > self.position_max_cdeg:
            return SdoAbort.VALUE_TOO_HIGH
        self.position_min_cdeg = value
        self.target_cdeg = max(value, self.target_cdeg)
        return None

    def _set_position_max(self, value: int) -> SdoAbort | None:
        if value < self.position_min_cdeg:
            return SdoAbort.VALUE_TOO_LOW
        self.position_max_cdeg = value
        self.target_cdeg = min(value, self.target_cdeg)
        return None

    def _set_kp(self, value: int) -> None:
        self.position.kp_nm_per_rad = value / 1000.0

    def _set_kd(self, value: int) -> None:
        self.position.kd_nm_s_per_rad = value / 1000.0

    def _clear_errors(self, _value: int) -> None:
        """Writing 0 clears latched faults; a pot still broken is declared again next loop."""
        had_faults = bool(self.errors & POT_FAULTS)
        self.errors = ErrorFlag.NONE
        if self.kind is ModuleType.SERVO:
            self.monitor.clear()
        if had_faults:
            self._send(EMCY_BASE, emcy_payload(EmcyCode.NO_ERROR, 0))

    def _set_heartbeat(self, value: int) -> SdoAbort | None:
        if 0 < value < HEARTBEAT_MIN_MS:
            return SdoAbort.VALUE_TOO_LOW
        self.heartbeat_period_ms = value
        self._start_heartbeat()
        return None

    def _set_status_period(self, value: int) -> SdoAbort | None:
        if 0 < value < STATUS_MIN_MS:
            return SdoAbort.VALUE_TOO_LOW
        self.status_period_ms = value
        self._start_status()
        return None


def ckbot_module(
    node_id: int, params: CkbotFirmwareParams | None = None
) -> Callable[[Mcu], CkbotModuleApp]:
    """The app factory for an `Mcu`: `Mcu(world, "module3", ckbot_module(3), hal=...)`."""
    check_node_id(node_id)
    resolved = params or load_firmware_params()
    return lambda mcu: CkbotModuleApp(mcu, node_id, resolved)

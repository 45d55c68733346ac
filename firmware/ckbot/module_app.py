"""The CKBot module application: one code base for servo and wheel modules on the MCU runtime.

HAL the module expects (names in `Hal`): adc "current" (current-sense volts), pwm "motor"
(signed duty to the H-bridge), gpio "enable" (bridge enable: low is slack), and either adc
"pot" (a servo module: the joint potentiometer) or qdec "encoder" (a wheel module: output
shaft counts). The hardware present decides the kind; the node id is the module's name.

One task, declared here with its rate: the control loop (`loop_period_s`; communication,
sample, check, estimate, control, drive). Its communication stage is the common CANopen stack
(`firmware/canopen`) on the module's own EDS (`ckbot_module.eds`): NMT, the heartbeat (0x1017,
1 s, with CKBot's module type and error flags after the state byte), the SDO server, the
command message as RPDO1 (0x100 + id, object 0x2100), the status message as an event-timer
TPDO3 (0x380 + id, 0x1802:05) and EMCY. See `protocol.py` for the frames.

The command's value is clamped to +-9000 centidegrees, as CKBot's protocol says, then to the
module's limits 0x1055/0x1056; 9001 makes the module slack. A wheel's speed beyond +-9000 is
refused (EMCY 0x6320, reset by the next accepted command).
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Final

from canbench.firmware.canopen import sdo_abort
from canbench.firmware.canopen.device import CanopenDevice
from canbench.firmware.canopen.emcy import ERROR_REGISTER_GENERIC
from canbench.firmware.canopen.nmt_slave import NmtState
from canbench.firmware.canopen.object_dictionary import ReadHook, Value, WriteHook
from canbench.firmware.canopen.sdo_abort import SdoAbort
from canbench.firmware.ckbot.config import CkbotFirmwareParams, load_firmware_params
from canbench.firmware.ckbot.control import (
    SLACK,
    DriveDemand,
    PositionLoop,
    PotMonitor,
    SpeedLoop,
    TorqueSense,
)
from canbench.firmware.ckbot.protocol import (
    POSITION_LIMIT_CDEG,
    POT_FAULTS,
    SLACK_CDEG,
    SPEED_LIMIT,
    SPEED_UNITS_PER_RPM,
    STATUS_PERIOD_INDEX,
    STATUS_PERIOD_SUBINDEX,
    EmcyCode,
    ErrorFlag,
    ModuleMode,
    ModuleType,
    check_node_id,
)
from canbench.firmware.runtime.mcu import Mcu
from canbench.firmware.runtime.rounding import round_half_even

RAD_S_PER_SPEED_UNIT: Final = 2.0 * math.pi / 60.0 / SPEED_UNITS_PER_RPM
INT16_MAX: Final = 0x7FFF
HEARTBEAT_MIN_MS: Final = 50
STATUS_MIN_MS: Final = 5
MODULE_TYPE: Final = 0x1000
PRODUCER_HEARTBEAT_TIME: Final = 0x1017
COMMANDED_POSITION: Final = 0x1050
MEASURED_POSITION: Final = 0x1051
MEASURED_TORQUE: Final = 0x1052
MOTOR_CURRENT: Final = 0x1053
TORQUE_LIMIT: Final = 0x1054
POSITION_MIN: Final = 0x1055
POSITION_MAX: Final = 0x1056
KP: Final = 0x1057
KD: Final = 0x1058
MODE: Final = 0x1060
COMMANDED_SPEED: Final = 0x1061
MEASURED_SPEED: Final = 0x1062
ERROR_FLAGS: Final = 0x1070
REJECTED_FRAMES: Final = 0x1071
PROCESS_COMMAND: Final = 0x2100
MEASURED_VALUE: Final = 0x2101
U32_MASK: Final = 0xFFFFFFFF


def eds_path() -> Path:
    """The module's EDS (one for servo and wheel modules)."""
    return Path(__file__).with_name("ckbot_module.eds")


def _clamp_i16(value: float) -> int:
    return max(-INT16_MAX, min(INT16_MAX, round_half_even(value)))


def _device_state(why: str) -> SdoAbort:
    return SdoAbort(sdo_abort.CANNOT_TRANSFER_DEVICE_STATE, why)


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
        self.mode = ModuleMode.SLACK
        limit = params.module.position_limit_cdeg
        self.position_min_cdeg = -limit
        self.position_max_cdeg = limit
        self.target_cdeg = 0
        self.speed_units = 0
        self.errors = ErrorFlag.NONE
        self.refused_commands = 0  # commands the application refused (a broken pot, a range)
        self.demand: DriveDemand = SLACK
        self.device = CanopenDevice(
            mcu,
            node_id,
            eds_path(),
            on_nmt_state=self._on_nmt_state,
            on_publish=self._publish_status,
            on_reset_communication=self._install_communication_hooks,
            heartbeat_tail=lambda: bytes([self.kind, int(self.errors) & 0xFF]),
        )
        self._setup_dictionary()
        self.loop = mcu.every(period_s, self.step, name="control", cost_s=params.module.loop_cost_s)

    @property
    def nmt_state(self) -> NmtState:
        return self.device.nmt.state

    @property
    def rejected_frames(self) -> int:
        return self.device.rejected_frames + self.refused_commands

    @property
    def internal_errors(self) -> int:
        return self.device.internal_errors

    # -- the control loop ---------------------------------------------------------------------
    def step(self) -> None:
        """One loop: communicate; sample sensors; check; estimate; control; drive."""
        self.device.poll()
        if self.mcu.app is not self:
            return  # an NMT reset node: this application is gone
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
        flags = int(self.errors & POT_FAULTS)
        self.device.emcy.signal(EmcyCode.SENSOR, ERROR_REGISTER_GENERIC, source=flags)

    def _on_nmt_state(self, previous: NmtState, state: NmtState) -> None:
        if state is NmtState.STOPPED:
            self.mode = ModuleMode.SLACK

    # -- the command message (RPDO1 -> 0x2100) --------------------------------------------------
    def _on_command(self, value: int | float) -> None:
        command = int(value)
        if command == SLACK_CDEG:
            self._accepted()
            self.go_slack()
        elif self.kind is ModuleType.WHEEL:
            self._on_speed_command(command)
        elif self.monitor.faults:
            raise self._refusal("no position loop without a pot; the EMCY already said so")
        else:
            self._accepted()
            self.set_target(max(-POSITION_LIMIT_CDEG, min(POSITION_LIMIT_CDEG, command)))

    def _on_speed_command(self, command: int) -> None:
        if not -SPEED_LIMIT <= command <= SPEED_LIMIT:
            self.errors |= ErrorFlag.COMMAND_REFUSED
            self.device.emcy.signal(EmcyCode.PARAMETER, ERROR_REGISTER_GENERIC, detail=command)
            raise self._refusal(f"speed {command} beyond +-{SPEED_LIMIT}")
        self._accepted()
        self.speed_units = command
        self.mode = ModuleMode.MOTOR

    def _accepted(self) -> None:
        self.errors &= ~ErrorFlag.COMMAND_REFUSED
        self.device.emcy.clear(EmcyCode.PARAMETER)

    def _refusal(self, why: str) -> SdoAbort:
        """A command the application refuses: counted; the RPDO drops it (and counts it too)."""
        self.refused_commands += 1
        return _device_state(why)

    # -- actions ------------------------------------------------------------------------------
    def set_target(self, centidegrees: int) -> None:
        """Clamp to the position limits (objects 0x1055/0x1056) and hold it."""
        self.target_cdeg = max(self.position_min_cdeg, min(self.position_max_cdeg, centidegrees))
        self.mode = ModuleMode.POSITION

    def go_slack(self) -> None:
        self.mode = ModuleMode.SLACK

    def shutdown(self) -> None:
        """The runtime stops the tasks; the bridge goes to its reset state with the outputs."""
        self.demand = SLACK

    # -- status (TPDO3) -----------------------------------------------------------------------
    def _publish_status(self) -> None:
        od = self.device.od
        od.set(MEASURED_VALUE, 0, self._measured_value())
        od.set(MEASURED_TORQUE, 0, _clamp_i16(self.torque.torque_nm * 1000.0))
        od.set(MODE, 0, int(self.mode))
        od.set(ERROR_FLAGS, 0, int(self.errors) & 0xFF)

    def _measured_value(self) -> int:
        """Status word 0: the pot angle (servo) or the measured speed (wheel)."""
        if self.kind is ModuleType.WHEEL:
            return _clamp_i16(self.speed.speed_rad_s / RAD_S_PER_SPEED_UNIT)
        angle = self.position.angle_rad
        return SLACK_CDEG if angle is None else _clamp_i16(math.degrees(angle) * 100.0)

    # -- object dictionary --------------------------------------------------------------------
    def _setup_dictionary(self) -> None:
        od = self.device.od
        od.set(MODULE_TYPE, 0, self.type_string.encode("ascii"))
        self._install_communication_hooks()
        self._serve(COMMANDED_POSITION, self._commanded_position, self._write_position)
        self._serve(MEASURED_POSITION, self._measured_position)
        self._serve(MEASURED_TORQUE, lambda: _clamp_i16(self.torque.torque_nm * 1000.0))
        self._serve(MOTOR_CURRENT, lambda: _clamp_i16(self.torque.current_a * 1000.0))
        self._serve(TORQUE_LIMIT, self._torque_limit_mnm, self._set_torque_limit)
        self._serve(MODE, lambda: int(self.mode), self._set_mode)
        self._serve(COMMANDED_SPEED, lambda: self.speed_units, self._write_speed)
        self._serve(MEASURED_SPEED, self._measured_speed)
        self._serve(ERROR_FLAGS, lambda: int(self.errors) & 0xFF, self._clear_errors)
        self._serve(REJECTED_FRAMES, lambda: self.rejected_frames & U32_MASK)
        self._serve(MEASURED_VALUE, self._measured_value)
        od.set_hook(PROCESS_COMMAND, 0, self._on_command)
        self._serve(POSITION_MIN, self._servo_only(lambda: self.position_min_cdeg), self._set_min)
        self._serve(POSITION_MAX, self._servo_only(lambda: self.position_max_cdeg), self._set_max)
        self._serve(KP, self._servo_only(self._kp), self._set_kp)
        self._serve(KD, self._servo_only(self._kd), self._set_kd)

    def _serve(self, index: int, read: ReadHook, write: WriteHook | None = None) -> None:
        od = self.device.od
        od.set_read_hook(index, 0, read)
        if write is not None:
            od.set_hook(index, 0, write)

    def _install_communication_hooks(self) -> None:
        """Hooks on the communication area (set again after a reset communication)."""
        od = self.device.od
        od.set_hook(PRODUCER_HEARTBEAT_TIME, 0, self._set_heartbeat)
        status_hook = od.entry(STATUS_PERIOD_INDEX, STATUS_PERIOD_SUBINDEX).hook

        def set_status_period(value: int | float) -> None:
            if 0 < int(value) < STATUS_MIN_MS:
                raise SdoAbort(sdo_abort.VALUE_TOO_LOW, f"status period below {STATUS_MIN_MS} ms")
            if status_hook is not None:
                status_hook(value)

        od.set_hook(STATUS_PERIOD_INDEX, STATUS_PERIOD_SUBINDEX, set_status_period)

    def _set_heartbeat(self, value: int | float) -> None:
        if 0 < int(value) < HEARTBEAT_MIN_MS:
            raise SdoAbort(sdo_abort.VALUE_TOO_LOW, f"heartbeat below {HEARTBEAT_MIN_MS} ms")
        self.device.heartbeat.set_period_ms(int(value))

    def _servo_only(self, read: Callable[[], int]) -> ReadHook:
        def servo_read() -> Value:
            if self.kind is not ModuleType.SERVO:
                raise _device_state("a wheel module has no position loop")
            return read()

        return servo_read

    def _commanded_position(self) -> Value:
        if self.kind is ModuleType.WHEEL:
            raise _device_state("a wheel module takes speeds")
        return SLACK_CDEG if self.mode is ModuleMode.SLACK else self.target_cdeg

    def _measured_position(self) -> Value:
        if self.kind is ModuleType.WHEEL:
            degrees = math.degrees(self.speed.angle_rad) % 360.0
            return _clamp_i16((degrees - 360.0 if degrees >= 180.0 else degrees) * 100.0)
        if self.monitor.faults or self.position.angle_rad is None:
            raise _device_state("no trustworthy angle")  # say so, do not invent one
        return _clamp_i16(math.degrees(self.position.angle_rad) * 100.0)

    def _measured_speed(self) -> Value:
        loop = self.speed if self.kind is ModuleType.WHEEL else self.position
        return _clamp_i16(loop.speed_rad_s / RAD_S_PER_SPEED_UNIT)

    def _write_position(self, value: int | float) -> None:
        if self.kind is ModuleType.WHEEL:
            raise _device_state("a wheel module takes speeds")
        if int(value) == SLACK_CDEG:
            self.go_slack()
            return
        if self.monitor.faults:
            raise _device_state("no position loop without a pot")
        self.set_target(int(value))

    def _write_speed(self, value: int | float) -> None:
        if self.kind is ModuleType.SERVO:
            raise _device_state("hard stops: a servo module has no motor mode")
        self.speed_units = int(value)
        self.mode = ModuleMode.MOTOR

    def _set_mode(self, value: int | float) -> None:
        mode = ModuleMode(int(value))
        if mode is ModuleMode.MOTOR and self.kind is ModuleType.SERVO:
            raise _device_state("a servo module has no motor mode")
        if mode is ModuleMode.POSITION and self.kind is ModuleType.WHEEL:
            raise _device_state("a wheel module has no position loop")
        if mode is ModuleMode.POSITION and self.monitor.faults:
            raise _device_state("no position loop without a pot")
        if mode is ModuleMode.POSITION and self.position.angle_rad is not None:
            self.set_target(_clamp_i16(math.degrees(self.position.angle_rad) * 100.0))
        self.mode = mode

    def _loop(self) -> PositionLoop | SpeedLoop:
        return self.position if self.kind is ModuleType.SERVO else self.speed

    def _torque_limit_mnm(self) -> Value:
        return round_half_even(self._loop().torque_limit_nm * 1000.0)

    def _set_torque_limit(self, value: int | float) -> None:
        if int(value) > round_half_even(self.torque_limit_max_nm * 1000.0):
            raise SdoAbort(sdo_abort.VALUE_TOO_HIGH, "beyond the electronics' current limit")
        self._loop().torque_limit_nm = int(value) / 1000.0

    def _set_min(self, value: int | float) -> None:
        if self.kind is not ModuleType.SERVO:
            raise _device_state("a wheel module has no position limits")
        if int(value) > self.position_max_cdeg:
            raise SdoAbort(sdo_abort.VALUE_TOO_HIGH, "above the upper limit")
        self.position_min_cdeg = int(value)
        self.target_cdeg = max(int(value), self.target_cdeg)

    def _set_max(self, value: int | float) -> None:
        if self.kind is not ModuleType.SERVO:
            raise _device_state("a wheel module has no position limits")
        if int(value) < self.position_min_cdeg:
            raise SdoAbort(sdo_abort.VALUE_TOO_LOW, "below the lower limit")
        self.position_max_cdeg = int(value)
        self.target_cdeg = min(int(value), self.target_cdeg)

    def _kp(self) -> int:
        return round_half_even(self.position.kp_nm_per_rad * 1e3)

    def _kd(self) -> int:
        return round_half_even(self.position.kd_nm_s_per_rad * 1e3)

    def _set_kp(self, value: int | float) -> None:
        if self.kind is not ModuleType.SERVO:
            raise _device_state("a wheel module has no position loop")
        self.position.kp_nm_per_rad = int(value) / 1000.0

    def _set_kd(self, value: int | float) -> None:
        if self.kind is not ModuleType.SERVO:
            raise _device_state("a wheel module has no position loop")
        self.position.kd_nm_s_per_rad = int(value) / 1000.0

    def _clear_errors(self, _value: int | float) -> None:
        """Writing 0 clears latched faults; a pot still broken is declared again next loop."""
        self.errors = ErrorFlag.NONE
        if self.kind is ModuleType.SERVO:
            self.monitor.clear()
        self.device.emcy.clear(EmcyCode.SENSOR)


def ckbot_module(
    node_id: int, params: CkbotFirmwareParams | None = None
) -> Callable[[Mcu], CkbotModuleApp]:
    """The app factory for an `Mcu`: `Mcu(world, "module3", ckbot_module(3), hal=...)`."""
    check_node_id(node_id)
    resolved = params or load_firmware_params()
    return lambda mcu: CkbotModuleApp(mcu, node_id, resolved)

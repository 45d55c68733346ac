"""The DD drive application: one servo amplifier in current mode behind a CANopen CiA 402 node.

Tasks (declared here, ODrive style, each stage in a fixed order):

    fast loop, `fast_loop_hz` (2 kHz):
        1 sample sensors     current-sense ADC
        2 checks, watchdog   over-current / current-sensor checks, kick the watchdog
        3 estimators         every `estimator_decimation`-th tick: pot or encoder -> Kalman
                             (position, speed), pot and encoder checks
        4 controller         CiA 402 state -> current demand (target torque / Kt, ramps)
        5 current loop       PI -> volts -> PWM
    communication, `comm_poll_hz` (1 kHz): drain the CAN FIFO (NMT, SYNC, SDO, RPDO,
        heartbeats), produce the heartbeat, watch the supervisor's.

Torque is commanded in per mille of rated torque (0x6071): i_ref = tq/1000 * tau_rated / Kt,
limited by 0x6072 whoever writes 0x6071 (SDO or RPDO, the master or a spoofer), and the
measured current held to that limit by the current loop's foldback (current_loop.py); 0x6072
itself is refused (SDO abort 0x08000022) while OPERATION ENABLED. Mode 10 (cyclic synchronous
torque) takes the target as it is, applied at SYNC through the synchronous RPDO1; mode 4 (profile
torque) applies an RPDO at once and ramps the demand at the torque slope 0x6087. The fast
loop touches no dictionary entry: SDO/PDO writes land in cached fields through write hooks, and
the values TPDOs carry are published at each SYNC (and continuously while not OPERATIONAL, so
SDO reads are fresh).
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from importlib import resources
from typing import Final

from canbench.firmware.canopen import sdo_abort
from canbench.firmware.canopen.device import CanopenDevice
from canbench.firmware.canopen.nmt_slave import NmtState
from canbench.firmware.canopen.sdo_abort import SdoAbort
from canbench.firmware.drive.cia402 import (
    ABORT_CONNECTION_CODES,
    DISABLE_OPERATION_CODES,
    FAULT_REACTION_CODES,
    POWERED,
    QUICK_STOP_CODES,
    SHUTDOWN_CODES,
    SW_CST_FOLLOWS,
    SW_INTERNAL_LIMIT,
    SW_TARGET_REACHED,
    Cia402,
    Ramp,
    State,
)
from canbench.firmware.drive.config import DriveConfig
from canbench.firmware.drive.current_loop import CurrentLoop, CurrentLoopParams
from canbench.firmware.drive.estimator import (
    ConstantVelocityKalman,
    EncoderAngleSensor,
    PotAngleSensor,
)
from canbench.firmware.drive.safety import (
    CurrentChecks,
    EncoderCheck,
    Fault,
    PotCheck,
)
from canbench.firmware.runtime.mcu import Mcu
from canbench.firmware.runtime.rounding import round_half_even

ADC_CURRENT: Final = "current"
ADC_POT: Final = "pot"
QDEC_ENCODER: Final = "encoder"
PWM_MOTOR: Final = "motor"
GPIO_BRIDGE_ENABLE: Final = "bridge_enable"
EDS_FILE: Final = "dd_drive.eds"

ABORT_CONNECTION: Final = 0x6007
QUICK_STOP_OPTION: Final = 0x605A
SHUTDOWN_OPTION: Final = 0x605B
DISABLE_OPERATION_OPTION: Final = 0x605C
FAULT_REACTION_OPTION: Final = 0x605E
IDENTITY: Final = 0x1018
SUB_SERIAL: Final = 4
DIAGNOSTICS: Final = 0x2000
SUB_REJECTED: Final = 1
SUB_FAULTS: Final = 2
SUB_CLEAR: Final = 3
CONTROLWORD: Final = 0x6040
STATUSWORD: Final = 0x6041
MODES_OF_OPERATION: Final = 0x6060
MODES_DISPLAY: Final = 0x6061
POSITION_ACTUAL: Final = 0x6064
VELOCITY_ACTUAL: Final = 0x606C
TARGET_TORQUE: Final = 0x6071
MAX_TORQUE: Final = 0x6072
RATED_CURRENT: Final = 0x6075
RATED_TORQUE: Final = 0x6076
TORQUE_ACTUAL: Final = 0x6077
CURRENT_ACTUAL: Final = 0x6078
TORQUE_SLOPE: Final = 0x6087

MODE_PROFILE_TORQUE: Final = 4
MODE_CYCLIC_SYNC_TORQUE: Final = 10
SUPPORTED_MODES: Final = (MODE_PROFILE_TORQUE, MODE_CYCLIC_SYNC_TORQUE)
PERMILLE: Final = 1000.0
MILLI: Final = 1000.0
POT_POSITION_UNITS_PER_RAD: Final = 1.0e4  # squeeze position 0x6064 in 1e-4 rad
I16_MAX: Final = 2**15 - 1
I32_MAX: Final = 2**31 - 1


#: the stop option codes and the codes this drive supports (cia402.py)
OPTION_CODES: Final[dict[int, tuple[int, ...]]] = {
    QUICK_STOP_OPTION: tuple(QUICK_STOP_CODES),
    SHUTDOWN_OPTION: tuple(SHUTDOWN_CODES),
    DISABLE_OPERATION_OPTION: tuple(DISABLE_OPERATION_CODES),
    FAULT_REACTION_OPTION: tuple(FAULT_REACTION_CODES),
    ABORT_CONNECTION: ABORT_CONNECTION_CODES,
}


def eds_path() -> str:
    return str(resources.files("canbench.firmware.drive").joinpath(EDS_FILE))


def _clamp(value: float, limit: int) -> int:
    rounded = round_half_even(value)
    return limit if rounded > limit else -limit if rounded < -limit else rounded


class DriveApp:
    def __init__(self, mcu: Mcu, config: DriveConfig) -> None:
        self.mcu = mcu
        self.config = config
        hal = mcu.hal
        self._adc_i = hal.adc[ADC_CURRENT]
        self._pwm = hal.pwm[PWM_MOTOR]
        self._bridge = hal.gpio[GPIO_BRIDGE_ENABLE]  # high: the H-bridge drives the motor
        self._polarity = config.polarity
        # current sense: i = polarity * (counts * vref/full_scale - offset) / gain
        amps_per_volt = config.polarity / config.current_sense_gain_v_per_a
        self._a_per_count = self._adc_i.vref_v / self._adc_i.full_scale * amps_per_volt
        self._a_offset = config.current_sense_offset_v * amps_per_volt
        self._r = config.resistance_ohm
        # torque scaling: i = permille * tau_rated / (1000 Kt)
        self._a_per_permille = config.rated_current_a / PERMILLE
        self._permille_per_a = PERMILLE / config.rated_current_a
        self._dt = config.fast_period_s
        self._quick_stop_step = config.rated_current_a * self._dt / config.quick_stop_time_s
        self._fault_step = config.rated_current_a * self._dt / config.fault_reaction_time_s

        self._pot: PotAngleSensor | None = None
        self._encoder: EncoderAngleSensor | None = None
        if config.position_sensor == "pot":
            self._pot = PotAngleSensor(hal.adc[ADC_POT], config)
            self._position_units_per_rad = POT_POSITION_UNITS_PER_RAD
        else:
            self._encoder = EncoderAngleSensor(hal.qdec[QDEC_ENCODER], config)
            self._position_units_per_rad = config.encoder_counts_per_rad
        self.kalman = ConstantVelocityKalman(
            config.estimator_period_s,
            config.kalman_q_rad2_s3,
            config.position_noise_rad,
            full=config.kalman_gain == "full",
        )
        self.loop = CurrentLoop(CurrentLoopParams.from_config(config))
        self.current_checks = CurrentChecks(config, self._adc_i.full_scale)
        self.pot_check = PotCheck(config)
        self.encoder_check = EncoderCheck(config)

        # state (RAM: lost at every reset)
        self.current_a = 0.0
        self.current_counts = 0  # the last ADC reading of the current sense
        self.volts = 0.0
        self.speed_rad_s = 0.0
        self.faults = 0
        self.fault_log: list[tuple[float, Fault]] = []
        self._current_trusted = True
        self._powered = False
        self._mode = MODE_CYCLIC_SYNC_TORQUE
        self._max_permille = PERMILLE
        self._target_permille = 0
        self._target_a = 0.0
        self._demand_a = 0.0
        self._goal_a = 0.0
        self._step_a = math.inf
        self._slope_step_a = math.inf
        self._stopping = False
        self._limited = False
        self._i_sum = 0.0
        self._i_n = 0
        self._countdown = config.estimator_decimation

        self.cia402 = Cia402(on_state=self._on_state, fault_resettable=self._fault_resettable)
        self.device = CanopenDevice(
            mcu,
            config.node_id,
            eds_path(),
            config_locked=lambda: self._powered,
            on_sync=self.publish,
            on_heartbeat_lost=self._on_heartbeat_lost,
            on_nmt_state=self._on_nmt_state,
        )
        self._setup_dictionary()
        self.watchdog = mcu.start_watchdog(config.watchdog_timeout_s)
        self.fast_task = mcu.every(
            config.fast_period_s,
            self.fast_tick,
            name="fast",
            cost_s=config.fast_loop_cost_s,
        )
        self.comm_task = mcu.every(
            1.0 / config.comm_poll_hz, self.comm_tick, name="comm", cost_s=config.comm_cost_s
        )
        self.cia402.initialised()  # transition 1: parameters loaded, peripherals up

    # -- dictionary ---------------------------------------------------------------------------
    def _setup_dictionary(self) -> None:
        od, c = self.device.od, self.config
        od.set(IDENTITY, SUB_SERIAL, c.serial_number)
        od.set(RATED_CURRENT, 0, round_half_even(c.rated_current_a * MILLI))
        od.set(RATED_TORQUE, 0, round_half_even(c.rated_torque_nm * MILLI))
        od.set_hook(CONTROLWORD, 0, lambda v: self.cia402.on_controlword(int(v)))
        od.set_hook(MODES_OF_OPERATION, 0, self._write_mode)
        od.set_hook(TARGET_TORQUE, 0, self._write_target)
        od.set_hook(MAX_TORQUE, 0, self._write_max_torque)
        od.set_hook(TORQUE_SLOPE, 0, self._write_slope)
        od.set_hook(DIAGNOSTICS, SUB_CLEAR, self._clear_diagnostics)
        for index in OPTION_CODES:
            self._write_option(index, od.get(index, 0))  # the EDS default
        od.set_hook(QUICK_STOP_OPTION, 0, lambda v: self._write_option(QUICK_STOP_OPTION, v))
        od.set_hook(SHUTDOWN_OPTION, 0, lambda v: self._write_option(SHUTDOWN_OPTION, v))
        od.set_hook(
            DISABLE_OPERATION_OPTION, 0, lambda v: self._write_option(DISABLE_OPERATION_OPTION, v)
        )
        od.set_hook(
            FAULT_REACTION_OPTION, 0, lambda v: self._write_option(FAULT_REACTION_OPTION, v)
        )
        od.set_hook(ABORT_CONNECTION, 0, lambda v: self._write_option(ABORT_CONNECTION, v))
        self._mode = int(od.get(MODES_OF_OPERATION))
        od.set(MODES_DISPLAY, 0, self._mode)
        self._max_permille = float(od.get(MAX_TORQUE))
        self.loop.limit_a = self._max_permille * self._a_per_permille
        self._write_slope(od.get(TORQUE_SLOPE))
        self._e_status = od.entry(STATUSWORD, 0)
        self._e_torque = od.entry(TORQUE_ACTUAL, 0)
        self._e_current = od.entry(CURRENT_ACTUAL, 0)
        self._e_position = od.entry(POSITION_ACTUAL, 0)
        self._e_velocity = od.entry(VELOCITY_ACTUAL, 0)
        self._e_rejected = od.entry(DIAGNOSTICS, SUB_REJECTED)
        self._e_faults = od.entry(DIAGNOSTICS, SUB_FAULTS)
        self._apply_mode_to_rpdos()
        self.publish()

    def _write_option(self, index: int, value: int | float) -> None:
        """A stop option code (0x605A/B/C/E, 0x6007): supported codes only."""
        code = int(value)
        if code not in OPTION_CODES[index]:
            raise SdoAbort(sdo_abort.VALUE_RANGE_EXCEEDED, f"option code {code} of {index:#06x}")
        options = self.cia402.options
        if index == QUICK_STOP_OPTION:
            options.quick_stop = code
        elif index == SHUTDOWN_OPTION:
            options.shutdown = code
        elif index == DISABLE_OPERATION_OPTION:
            options.disable_operation = code
        elif index == FAULT_REACTION_OPTION:
            options.fault_reaction = code
        else:
            options.abort_connection = code

    def _write_mode(self, value: int | float) -> None:
        if value not in SUPPORTED_MODES:
            raise SdoAbort(sdo_abort.VALUE_RANGE_EXCEEDED, f"mode {value} not supported")
        self._mode = int(value)
        self.device.od.set(MODES_DISPLAY, 0, self._mode)
        self._apply_mode_to_rpdos()
        self._configure_ramp()

    def _apply_mode_to_rpdos(self) -> None:
        for rpdo in self.device.rpdos:
            rpdo.apply_on_reception = self._mode == MODE_PROFILE_TORQUE

    def _write_target(self, value: int | float) -> None:
        self._target_permille = int(value)
        self._update_target()

    def _write_max_torque(self, value: int | float) -> None:
        """The torque limit is configuration: fixed while the drive can produce torque, so a
        frame from any node (CANopen has no authentication) cannot raise it mid-grasp."""
        if self.cia402.state is State.OPERATION_ENABLED:
            raise SdoAbort(sdo_abort.CANNOT_TRANSFER_DEVICE_STATE, "max torque while enabled")
        self._max_permille = float(value)
        self._update_target()

    def _update_target(self) -> None:
        limit = self._max_permille
        self.loop.limit_a = limit * self._a_per_permille
        permille = min(limit, max(-limit, self._target_permille))
        self._limited = permille != self._target_permille
        self._target_a = permille * self._a_per_permille
        if self.cia402.state is State.OPERATION_ENABLED and self.cia402.stopping_to is None:
            self._goal_a = self._target_a

    def _write_slope(self, value: int | float) -> None:
        self._slope_step_a = float(value) * self._dt * self._a_per_permille
        self._configure_ramp()

    def _clear_diagnostics(self, value: int | float) -> None:
        self.device.rejected_frames = 0

    # -- CiA 402 ------------------------------------------------------------------------------
    def _configure_ramp(self) -> None:
        """The demand's goal and step per fast tick in this state (and stop under way)."""
        cia = self.cia402
        state = cia.state
        ramping_in_oe = state is State.OPERATION_ENABLED and cia.stopping_to is not None
        self._stopping = ramping_in_oe or state in (
            State.QUICK_STOP_ACTIVE,
            State.FAULT_REACTION_ACTIVE,
        )
        if state is State.OPERATION_ENABLED and not ramping_in_oe:
            self._goal_a = self._target_a
            profile = self._mode == MODE_PROFILE_TORQUE
            self._step_a = self._slope_step_a if profile else math.inf
        elif self._stopping:
            self._goal_a, self._step_a = 0.0, self._ramp_step(cia.ramp, state)
        else:
            self._goal_a, self._step_a, self._demand_a = 0.0, math.inf, 0.0

    def _ramp_step(self, ramp: Ramp, state: State) -> float:
        """Current step per fast tick of a reaction's ramp to zero. The quick-stop ramp of a
        fault reaction is the fault-reaction time; an untrusted current is cut at once."""
        if state is State.FAULT_REACTION_ACTIVE and not self._current_trusted:
            return math.inf
        if ramp is Ramp.SLOW_DOWN:
            return self._slope_step_a
        if ramp is Ramp.QUICK_STOP:
            fault = state is State.FAULT_REACTION_ACTIVE
            return self._fault_step if fault else self._quick_stop_step
        return math.inf

    def _on_state(self, previous: State, state: State) -> None:
        self._powered = state in POWERED
        self._bridge.write(self._powered)
        entered = previous is not state
        if state is State.OPERATION_ENABLED and entered and previous is not State.QUICK_STOP_ACTIVE:
            self.loop.reset()
            self._demand_a = 0.0
        if previous is State.FAULT and state is State.SWITCH_ON_DISABLED:
            self._clear_faults()
        self._configure_ramp()
        if self._stopping and (entered or self.cia402.stopping_to is not None):
            # a stop begins: the PI's integral may have wound up while the bridge voltage was
            # at the supply (a motor run up to top speed), and would then hold a current the
            # ramp to zero does not ask for; the feedforward carries the ramp without it
            self.loop.reset()
        self._e_status.value = self.cia402.statusword_base
        if state is State.FAULT_REACTION_ACTIVE and not self._current_trusted:
            self.cia402.fault_reaction_done()  # the current is unknown: cut the bridge now

    def _fault_resettable(self) -> bool:
        consumer = self.device.consumer
        return not any(consumer.is_lost(node) for node in consumer.watched_nodes)

    def _clear_faults(self) -> None:
        self.faults = 0
        self._current_trusted = True
        self.current_checks.reset()
        self.pot_check.reset()
        self.encoder_check.reset(self._encoder.count if self._encoder else 0)
        self.device.emcy.clear_all()

    def _on_fault(self, fault: Fault, detail: int = 0) -> None:
        spec = fault.value
        if self.faults & spec.flag:
            return
        self.faults |= spec.flag
        self.fault_log.append((self.mcu.now_s, fault))
        self._current_trusted = self._current_trusted and spec.current_trusted
        self.device.emcy.signal(spec.emcy_code, spec.register_bits, spec.source, detail)
        self.cia402.fault()

    def _on_heartbeat_lost(self, node_id: int) -> None:
        """The abort connection option 0x6007: a fault, a command, or nothing."""
        if self.cia402.connection_lost():
            self._on_fault(Fault.HEARTBEAT, node_id)

    def _on_nmt_state(self, previous: NmtState, state: NmtState) -> None:
        if previous is NmtState.OPERATIONAL and state is not NmtState.OPERATIONAL:
            self.cia402.quick_stop()  # the master left OPERATIONAL: no more torque commands

    # -- tasks --------------------------------------------------------------------------------
    def fast_tick(self) -> None:
        """The fast loop, its stages in a fixed order (ODrive's shape): sense, check, estimate
        (every `estimator_decimation` ticks), control and output."""
        current = self.sense()
        self.check(current)
        self._countdown -= 1
        if not self._countdown:
            self._countdown = self.config.estimator_decimation
            self.estimate()
        self.control(current)

    def sense(self) -> float:
        """Stage 1: the armature current from the ADC."""
        counts = self._adc_i.read_counts()
        current = counts * self._a_per_count - self._a_offset
        self.current_a = current
        self.current_counts = counts
        return current

    def check(self, current: float) -> None:
        """Stage 2: the watchdog, the current checks, the encoder check's sample."""
        self.watchdog.kick()
        fault = self.current_checks.check(self.current_counts, current)
        if fault is not None:
            self._on_fault(fault, _clamp(current * MILLI, I16_MAX))
        self.encoder_check.add(self.volts - self._r * current, current)
        self._i_sum += current
        self._i_n += 1

    def control(self, current: float) -> None:
        """Stages 4 and 5: the demand's ramp, the current loop, the PWM."""
        if self._powered:
            demand, goal, step = self._demand_a, self._goal_a, self._step_a
            if demand != goal:
                if demand < goal:
                    demand = goal if goal - demand <= step else demand + step
                else:
                    demand = goal if demand - goal <= step else demand - step
                self._demand_a = demand
            elif self._stopping and demand == 0.0:
                self._stop_done()
            volts = self.loop.step(demand, current, self.speed_rad_s) if self._powered else 0.0
        else:
            volts = 0.0
        if volts != self.volts:
            self.volts = volts
            self._pwm.set_volts(volts * self._polarity)

    def _stop_done(self) -> None:
        cia = self.cia402
        state = cia.state
        if state is State.OPERATION_ENABLED:
            cia.stop_done()  # a ramped 5, 6 or 8
        elif state is State.QUICK_STOP_ACTIVE:
            cia.quick_stop_done()
            if cia.stays_in_quick_stop:
                self._stopping = False  # codes 5, 6: hold zero current in QUICK STOP ACTIVE
        else:
            cia.fault_reaction_done()

    def estimate(self) -> None:
        """Stage 3: position and speed from the pot or the encoder (Kalman), their checks."""
        if self._pot is not None:
            z = self._pot.read()
            fault = self.pot_check.check(self._pot.volts, z is not None, self.mcu.now_s)
            if fault is not None:
                self._on_fault(fault, _clamp(self._pot.volts * MILLI, I16_MAX))
        else:
            encoder = self._encoder
            assert encoder is not None  # a drive has a pot or an encoder (see __init__)
            z = encoder.read()
            fault = self.encoder_check.check(encoder.count)
            if fault is not None and self._current_trusted:
                self._on_fault(fault)
        self.kalman.step(z)
        # a speed predicted without a measurement is no base for back-EMF feedforward
        self.speed_rad_s = self.kalman.speed_rad_s if z is not None else 0.0

    def comm_tick(self) -> None:
        self.device.poll()
        if self.mcu.app is self and not self.device.operational:
            self.publish()

    # -- published values ---------------------------------------------------------------------
    def publish(self) -> None:
        """Copy the live values into the entries the TPDOs map (at SYNC)."""
        n = self._i_n
        current = self._i_sum / n if n else self.current_a
        self._i_sum, self._i_n = 0.0, 0
        torque_permille = current * self._permille_per_a  # same scale: tau/tau_r = i/i_r
        status = self.cia402.statusword_base
        if self.cia402.state is State.OPERATION_ENABLED:
            error = abs(torque_permille - self._goal_a * self._permille_per_a)
            if error <= self.config.torque_window_permille:
                status |= SW_TARGET_REACHED
            if self._mode == MODE_CYCLIC_SYNC_TORQUE:
                status |= SW_CST_FOLLOWS
        if self._limited or self.loop.saturated:
            status |= SW_INTERNAL_LIMIT
        self._e_status.value = status
        self._e_torque.value = _clamp(torque_permille, I16_MAX)
        self._e_current.value = _clamp(torque_permille, I16_MAX)
        if self._encoder is not None:
            position = float(self._encoder.count)
        else:
            position = self.kalman.position_rad * self._position_units_per_rad
        self._e_position.value = _clamp(position, I32_MAX)
        self._e_velocity.value = _clamp(self.speed_rad_s * self._position_units_per_rad, I32_MAX)
        self._e_rejected.value = self.device.rejected_frames
        self._e_faults.value = self.faults

    def shutdown(self) -> None:
        """Nothing to release: the MCU stops the tasks and returns the PWM to 0 V."""

    @property
    def rejected_frames(self) -> int:
        return self.device.rejected_frames

    @property
    def internal_errors(self) -> int:
        return self.device.internal_errors

    @property
    def state(self) -> State:
        return self.cia402.state

"""One boot of C firmware on an `Mcu`: the answers to its HAL calls (canbench_hal.h).

A `CRuntime` is the application object `Mcu` keeps for a C firmware between a boot and the next
reset. It binds every service of the header (cffi's `extern "Python+C"` functions of the loaded
module copy) to its own methods, calls the firmware's `cb_main`, and from then on runs the
firmware's tasks on the MCU's timer. Handles are indexes into its peripheral lists, in the order
the firmware opened them.

After a reset the instance is dead: `shutdown` marks it, every later call answers
CB_ERR_STOPPED and does nothing (the next boot runs a fresh copy of the module, fresh RAM).
An exception in one of these methods is a simulator bug, not a firmware one: it is kept and
raised once the C code returns to the task that called it, never swallowed by cffi.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import TYPE_CHECKING, Any, Final

from canbench.firmware.runtime.hal.can import CanPeripheral, Frame, data_frame
from canbench.firmware.runtime.mcu import NS_PER_S, Mcu

if TYPE_CHECKING:
    from canbench.firmware.c.loader import CFirmware

CB_OK: Final = 0
CB_ERR_NO_DEVICE: Final = -1
CB_ERR_FULL: Final = -2
CB_ERR_INVALID: Final = -3
CB_ERR_NO_KEY: Final = -4
CB_ERR_TYPE: Final = -5
CB_ERR_STOPPED: Final = -6
FRAME_EXTENDED: Final = 0x01
FRAME_REMOTE: Final = 0x02
STANDARD_ID_LIMIT: Final = 1 << 11
EXTENDED_ID_LIMIT: Final = 1 << 29
MAX_DLC: Final = 8
MAX_FILTERS: Final = 32
RESET_CAUSES: Final = {"watchdog": 1, "software": 2, "fault": 3, "brown-out": 4}
RESET_POWER_ON: Final = 0
RESET_EXTERNAL: Final = 5
SOFTWARE_PREFIX: Final = "software"
FAULT_PREFIX: Final = "fault"

#: the header's services, each answered by the method of the same name
SERVICES: Final = (
    "cb_every",
    "cb_now_ns",
    "cb_adc_open",
    "cb_adc_read_counts",
    "cb_adc_read_volts",
    "cb_adc_info",
    "cb_qdec_open",
    "cb_qdec_read",
    "cb_pwm_open",
    "cb_pwm_set_duty",
    "cb_dac_open",
    "cb_dac_write_volts",
    "cb_gpio_open",
    "cb_gpio_write",
    "cb_gpio_read",
    "cb_can_open",
    "cb_can_send",
    "cb_can_receive",
    "cb_can_set_filters",
    "cb_can_on_receive",
    "cb_can_error_counters",
    "cb_watchdog_start",
    "cb_watchdog_kick",
    "cb_reset",
    "cb_fault",
    "cb_reset_cause_get",
    "cb_config_int",
    "cb_config_double",
    "cb_config_string",
    "cb_random_u32",
    "cb_log_write",
    "cb_stat",
)
#: what a service returns when the simulator failed inside it (the error is raised afterwards)
_FLOAT_SERVICES: Final = ("cb_adc_read_volts",)
_VOID_SERVICES: Final = ("cb_log_write", "cb_stat")


class CRuntime:
    def __init__(self, mcu: Mcu, module: ModuleType, firmware: CFirmware) -> None:
        self.mcu = mcu
        self.ffi: Any = module.ffi
        self.lib: Any = module.lib
        self.firmware = firmware
        self.alive = True
        self.failure: BaseException | None = None
        self._adc: list[Any] = []
        self._qdec: list[Any] = []
        self._pwm: list[Any] = []
        self._dac: list[Any] = []
        self._gpio: list[Any] = []
        self._can: list[CanPeripheral] = []
        self._rx_frame = self.ffi.new("cb_frame *")
        #: what the firmware reported with cb_stat, by name
        self.stats: dict[str, int] = {}
        self._bind()
        self.enter(self.lib.cb_main)

    # -- calling into C -------------------------------------------------------------------------
    def _bind(self) -> None:
        for name in SERVICES:
            error: Any = None if name in _VOID_SERVICES else 0
            if name in _FLOAT_SERVICES:
                error = 0.0
            self.ffi.def_extern(name=name, error=error, onerror=self._on_error)(getattr(self, name))

    def _on_error(self, exc_type: type, exc: BaseException, traceback: Any) -> None:
        if self.failure is None:
            self.failure = exc.with_traceback(traceback)

    def enter(self, function: Callable[[], None]) -> None:
        """Call into the firmware; a simulator error inside a HAL call is raised here."""
        if not self.alive:
            return
        self.firmware.enter_c(self, function)
        self.raise_failure()

    def raise_failure(self) -> None:
        if self.failure is not None:
            failure, self.failure = self.failure, None
            raise failure

    def shutdown(self) -> None:
        """The MCU halts (reset, brown-out): this instance never runs again."""
        self.alive = False
        for peripheral in self._can:
            peripheral.rx_interrupt = None

    # -- helpers --------------------------------------------------------------------------------
    def _text(self, pointer: Any) -> str:
        if pointer == self.ffi.NULL:
            return ""
        return self.ffi.string(pointer).decode("utf-8", "replace")

    @staticmethod
    def _item(items: list[Any], handle: int) -> Any:
        return items[handle] if 0 <= handle < len(items) else None

    def _open(self, table: dict[str, Any], items: list[Any], name_pointer: Any) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        part = table.get(self._text(name_pointer))
        if part is None:
            return CB_ERR_NO_DEVICE
        items.append(part)
        return len(items) - 1

    # -- tasks and time -------------------------------------------------------------------------
    def cb_every(
        self, name: Any, period_ns: int, offset_ns: int, budget_ns: int, cost_ns: int, step: Any
    ) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        if step == self.ffi.NULL or period_ns <= 0 or budget_ns > period_ns:
            return CB_ERR_INVALID
        task_name = self._text(name) or "task"
        budget_s = (budget_ns if budget_ns > 0 else period_ns) / NS_PER_S
        full_name = f"{self.mcu.name}:{task_name}"
        self.mcu.every(
            period_ns / NS_PER_S,
            lambda: self.firmware.run_task(self, full_name, budget_s, step),
            name=task_name,
            budget_s=budget_s,
            cost_s=cost_ns / NS_PER_S,
            offset_s=offset_ns / NS_PER_S,
        )
        return len(self.mcu.tasks) - 1

    def cb_now_ns(self) -> int:
        return self.mcu.now_ns

    # -- analog in, counters, outputs, GPIO ----------------------------------------------------
    def cb_adc_open(self, name: Any) -> int:
        return self._open(self.mcu.hal.adc, self._adc, name)

    def cb_adc_read_counts(self, handle: int) -> int:
        adc = self._item(self._adc, handle)
        if not self.alive:
            return CB_ERR_STOPPED
        return CB_ERR_NO_DEVICE if adc is None else adc.read_counts()

    def cb_adc_read_volts(self, handle: int) -> float:
        adc = self._item(self._adc, handle)
        return 0.0 if adc is None or not self.alive else adc.read_volts()

    def cb_adc_info(self, handle: int, vref_v: Any, full_scale: Any) -> int:
        adc = self._item(self._adc, handle)
        if adc is None:
            return CB_ERR_NO_DEVICE
        if vref_v != self.ffi.NULL:
            vref_v[0] = adc.vref_v
        if full_scale != self.ffi.NULL:
            full_scale[0] = adc.full_scale
        return CB_OK

    def cb_qdec_open(self, name: Any) -> int:
        return self._open(self.mcu.hal.qdec, self._qdec, name)

    def cb_qdec_read(self, handle: int) -> int:
        qdec = self._item(self._qdec, handle)
        if not self.alive:
            return CB_ERR_STOPPED
        return CB_ERR_NO_DEVICE if qdec is None else qdec.read()

    def cb_pwm_open(self, name: Any) -> int:
        return self._open(self.mcu.hal.pwm, self._pwm, name)

    def cb_pwm_set_duty(self, handle: int, duty: float) -> int:
        return self._write(self._pwm, handle, lambda pwm: pwm.set_duty(duty))

    def cb_dac_open(self, name: Any) -> int:
        return self._open(self.mcu.hal.dac, self._dac, name)

    def cb_dac_write_volts(self, handle: int, volts: float) -> int:
        return self._write(self._dac, handle, lambda dac: dac.write_volts(volts))

    def cb_gpio_open(self, name: Any) -> int:
        return self._open(self.mcu.hal.gpio, self._gpio, name)

    def cb_gpio_write(self, handle: int, level: bool) -> int:
        return self._write(self._gpio, handle, lambda pin: pin.write(bool(level)))

    def cb_gpio_read(self, handle: int) -> int:
        pin = self._item(self._gpio, handle)
        if not self.alive:
            return CB_ERR_STOPPED
        return CB_ERR_NO_DEVICE if pin is None else int(pin.read())

    def _write(self, items: list[Any], handle: int, action: Callable[[Any], None]) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        part = self._item(items, handle)
        if part is None:
            return CB_ERR_NO_DEVICE
        if not part_accepts(action, part):
            return CB_ERR_INVALID
        return CB_OK

    # -- CAN ------------------------------------------------------------------------------------
    def cb_can_open(self, channel: Any) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        name = self._text(channel)
        peripheral = self.mcu.hal.can.get(name) if name else self.mcu.can
        if peripheral is None:
            return CB_ERR_NO_DEVICE
        self._can.append(peripheral)
        return len(self._can) - 1

    def cb_can_send(self, handle: int, pointer: Any) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        peripheral = self._item(self._can, handle)
        if peripheral is None:
            return CB_ERR_NO_DEVICE
        frame = self._frame_from_c(pointer)
        if frame is None:
            return CB_ERR_INVALID
        return CB_OK if peripheral.send(frame) else CB_ERR_FULL

    def _frame_from_c(self, pointer: Any) -> Frame | None:
        if pointer == self.ffi.NULL:
            return None
        c = pointer[0]
        extended = bool(c.flags & FRAME_EXTENDED)
        remote = bool(c.flags & FRAME_REMOTE)
        limit = EXTENDED_ID_LIMIT if extended else STANDARD_ID_LIMIT
        if c.flags & ~(FRAME_EXTENDED | FRAME_REMOTE) or c.dlc > MAX_DLC or c.id >= limit:
            return None
        if not (extended or remote):
            return data_frame(c.id, bytes(self.ffi.buffer(c.data, c.dlc)))
        data = b"" if remote else bytes(self.ffi.buffer(c.data, c.dlc))
        return Frame(c.id, data, c.dlc, is_extended_id=extended, is_remote_frame=remote)

    def _frame_to_c(self, frame: Frame, pointer: Any) -> None:
        c = pointer[0]
        c.id = frame.arbitration_id
        c.dlc = frame.dlc
        c.flags = (FRAME_EXTENDED if frame.is_extended_id else 0) | (
            FRAME_REMOTE if frame.is_remote_frame else 0
        )
        data = bytes(frame.data[:MAX_DLC]).ljust(MAX_DLC, b"\0")
        self.ffi.memmove(c.data, data, MAX_DLC)

    def cb_can_receive(self, handle: int, pointer: Any) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        peripheral = self._item(self._can, handle)
        if peripheral is None:
            return CB_ERR_NO_DEVICE
        if pointer == self.ffi.NULL:
            return CB_ERR_INVALID
        frame = peripheral.receive()
        if frame is None:
            return 0
        self._frame_to_c(frame, pointer)
        return 1

    def cb_can_set_filters(self, handle: int, filters: Any, count: int) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        peripheral = self._item(self._can, handle)
        if peripheral is None:
            return CB_ERR_NO_DEVICE
        if count > MAX_FILTERS or (count and filters == self.ffi.NULL):
            return CB_ERR_INVALID
        chosen = [
            {"can_id": f.id, "can_mask": f.mask, "extended": bool(f.extended)}
            for f in (filters[i] for i in range(count))
        ]
        peripheral.set_filters(chosen or None)
        return CB_OK

    def cb_can_on_receive(self, handle: int, on_frame: Any) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        peripheral = self._item(self._can, handle)
        if peripheral is None:
            return CB_ERR_NO_DEVICE
        if on_frame == self.ffi.NULL:
            peripheral.rx_interrupt = None
        else:
            peripheral.rx_interrupt = lambda: self._interrupt(peripheral, on_frame)
        return CB_OK

    def _interrupt(self, peripheral: CanPeripheral, on_frame: Any) -> None:
        """The RX interrupt: each frame waiting in the FIFO to the firmware's handler."""
        while self.alive and (frame := peripheral.receive()) is not None:
            self._frame_to_c(frame, self._rx_frame)
            self.firmware.run_handler(self, on_frame, self._rx_frame)

    def cb_can_error_counters(self, handle: int, tec: Any, rec: Any, bus_off: Any) -> int:
        peripheral = self._item(self._can, handle)
        if peripheral is None:
            return CB_ERR_NO_DEVICE
        controller = peripheral.controller
        counters = None if controller is None else controller.counters
        for pointer, value in (
            (tec, 0 if counters is None else counters.tec),
            (rec, 0 if counters is None else counters.rec),
            (bus_off, False if counters is None else counters.bus_off),
        ):
            if pointer != self.ffi.NULL:
                pointer[0] = value
        return CB_OK

    # -- watchdog, reset, faults ---------------------------------------------------------------
    def cb_watchdog_start(self, timeout_ns: int) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        if timeout_ns <= 0:
            return CB_ERR_INVALID
        self.mcu.start_watchdog(timeout_ns / NS_PER_S)
        return CB_OK

    def cb_watchdog_kick(self) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        if self.mcu.watchdog is None:
            return CB_ERR_NO_DEVICE
        self.mcu.watchdog.kick()
        return CB_OK

    def cb_reset(self, reason: Any) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        self.mcu.reset(f"{SOFTWARE_PREFIX}: {self._text(reason)}")
        return CB_OK

    def cb_fault(self, reason: Any) -> int:
        if not self.alive:
            return CB_ERR_STOPPED
        text = self._text(reason)
        self.firmware.faults.append((self.mcu.kernel.now_s, text))
        self.mcu.reset(f"{FAULT_PREFIX}: {text}")
        return CB_OK

    def cb_reset_cause_get(self) -> int:
        if not self.mcu.resets:
            return RESET_POWER_ON
        reason = self.mcu.resets[-1].reason
        return RESET_CAUSES.get(reason.partition(":")[0], RESET_EXTERNAL)

    # -- configuration, randomness, log --------------------------------------------------------
    def _config(self, key: Any) -> Any:
        return self.firmware.config.get(self._text(key))

    def cb_config_int(self, key: Any, out: Any) -> int:
        value = self._config(key)
        if value is None:
            return CB_ERR_NO_KEY
        if isinstance(value, bool) or not isinstance(value, int):
            return CB_ERR_TYPE
        out[0] = value
        return CB_OK

    def cb_config_double(self, key: Any, out: Any) -> int:
        value = self._config(key)
        if value is None:
            return CB_ERR_NO_KEY
        if isinstance(value, bool) or not isinstance(value, int | float):
            return CB_ERR_TYPE
        out[0] = float(value)
        return CB_OK

    def cb_config_string(self, key: Any, buffer: Any, size: int) -> int:
        value = self._config(key)
        if value is None:
            return CB_ERR_NO_KEY
        if not isinstance(value, str):
            return CB_ERR_TYPE
        encoded = value.encode("utf-8") + b"\0"
        if len(encoded) > size:
            return CB_ERR_FULL
        self.ffi.memmove(buffer, encoded, len(encoded))
        return CB_OK

    def cb_random_u32(self) -> int:
        return self.firmware.random_u32()

    def cb_log_write(self, line: Any) -> None:
        self.firmware.log(self.mcu.kernel.now_s, self._text(line))

    def cb_stat(self, name: Any, value: int) -> None:
        self.stats[self._text(name)] = value

    @property
    def rejected_frames(self) -> int:
        """The firmware's "rejected_frames" statistic (0 until it reports one)."""
        return self.stats.get("rejected_frames", 0)


def part_accepts(action: Callable[[Any], None], part: Any) -> bool:
    """Run an output write; False if the peripheral refuses the value (NaN duty, bad volts)."""
    try:
        action(part)
    except ValueError:
        return False
    return True

"""Process data objects (CiA 301 section 7.2.2): RPDOs and TPDOs mapped from the dictionary.

Each PDO reads its communication parameter (0x1400+n / 0x1800+n: COB-ID, transmission type)
and its mapping (0x1600+n / 0x1A00+n: `index << 16 | sub-index << 8 | bit length` per entry)
from the object dictionary and compiles the mapping once into a `struct.Struct`, so a frame is
packed or unpacked in one call.

Transmission types (CiA 301 table 71, sub-index 2 of the communication parameter):
- RPDO 0..240 (synchronous): the data received between two SYNCs are applied at the next SYNC
  (the last one wins); `apply_on_reception` makes the device apply them at once instead (the
  drive sets it in profile torque mode); 254/255 (event-driven) apply on reception;
- TPDO 1..240: sampled and sent at every n-th SYNC (n = the type); 0 (acyclic synchronous):
  sent at the first SYNC after the application signalled an event (`trigger`); 252: sampled at
  SYNC, sent when a remote frame asks; 253: sampled and sent when a remote frame asks; 254/255
  (event-driven): sent at an application event or when the event timer (sub 5, ms) runs out, never
  sooner than the inhibit time (sub 3, 100 us) after the last one. A TPDO whose COB-ID allows
  RTR (bit 30 clear) answers a remote frame in every type: with the data of the last SYNC for 252,
  with the present values otherwise.

An RPDO shorter than its mapping is not processed (EMCY 0x8210), one longer is processed from its
first bytes (EMCY 0x8220, CiA 301 section 7.2.2.2); the device resets the error at the next PDO
of the right length. A mapped value the application's write hook refuses is dropped and counted
(`refused_values`), the others of the frame are still applied.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Final

from canbench.firmware.canopen import sdo_abort
from canbench.firmware.canopen.object_dictionary import EdsError, Entry, ObjectDictionary
from canbench.firmware.canopen.sdo_abort import SdoAbort

RPDO_COMM_BASE: Final = 0x1400
RPDO_MAP_BASE: Final = 0x1600
TPDO_COMM_BASE: Final = 0x1800
TPDO_MAP_BASE: Final = 0x1A00
SUB_COB_ID: Final = 1
SUB_TRANSMISSION_TYPE: Final = 2
SUB_INHIBIT_TIME: Final = 3
SUB_EVENT_TIMER: Final = 5
COB_ID_INVALID: Final = 1 << 31
COB_ID_NO_RTR: Final = 1 << 30
COB_ID_EXTENDED: Final = 1 << 29
COB_ID_MASK_11BIT: Final = 0x7FF
SYNC_TYPE_MIN: Final = 1
SYNC_TYPE_MAX: Final = 240
ACYCLIC_SYNC: Final = 0
RTR_SYNC: Final = 252
RTR_ONLY: Final = 253
ASYNC_TYPES: Final = (254, 255)
TPDO_TYPES: Final = frozenset(
    {*range(ACYCLIC_SYNC, SYNC_TYPE_MAX + 1), RTR_SYNC, RTR_ONLY, *ASYNC_TYPES}
)
RPDO_TYPES: Final = frozenset({*range(ACYCLIC_SYNC, SYNC_TYPE_MAX + 1), *ASYNC_TYPES})
EMCY_PDO_TOO_SHORT: Final = 0x8210  # PDO not processed due to length error
EMCY_PDO_TOO_LONG: Final = 0x8220  # PDO length exceeded
INHIBIT_UNIT_S: Final = 100e-6
EVENT_TIMER_UNIT_S: Final = 1e-3
MAP_INDEX_SHIFT: Final = 16
MAP_SUB_SHIFT: Final = 8
MAP_BYTE_MASK: Final = 0xFF

#: a guard returning True locks PDO communication parameters (device state forbids changes)
ConfigGuard = Callable[[], bool]


def _compile(od: ObjectDictionary, map_index: int) -> tuple[tuple[Entry, ...], struct.Struct]:
    count = int(od.get(map_index, 0))
    entries: list[Entry] = []
    codes = "<"
    for sub in range(1, count + 1):
        word = int(od.get(map_index, sub))
        index = word >> MAP_INDEX_SHIFT
        subindex = (word >> MAP_SUB_SHIFT) & MAP_BYTE_MASK
        bits = word & MAP_BYTE_MASK
        try:
            entry = od.entry(index, subindex)
        except SdoAbort:
            raise EdsError(
                f"0x{map_index:04X}sub{sub} maps a missing object {word:#010x}"
            ) from None
        if not entry.pdo_mappable or bits != entry.bit_length:
            raise EdsError(f"0x{map_index:04X}sub{sub}: {entry.name} is not mappable as {bits} bit")
        entries.append(entry)
        codes += entry.codec.format[1:]
    return tuple(entries), struct.Struct(codes)


class _Pdo:
    def __init__(
        self,
        od: ObjectDictionary,
        number: int,
        comm_base: int,
        map_base: int,
        guard: ConfigGuard,
        on_change: Callable[[], None],
    ) -> None:
        self.od = od
        self.number = number
        self.comm_index = comm_base + number - 1
        self.map_index = map_base + number - 1
        self._guard = guard
        self._on_change = on_change
        self.entries, self.codec = _compile(od, self.map_index)
        self.length = self.codec.size
        self._load_comm(int(od.get(self.comm_index, SUB_COB_ID)))
        self.trans_type = int(od.get(self.comm_index, SUB_TRANSMISSION_TYPE))
        od.set_hook(self.comm_index, SUB_COB_ID, self._write_cob_id)
        od.set_hook(self.comm_index, SUB_TRANSMISSION_TYPE, self._write_trans_type)

    def _load_comm(self, word: int) -> None:
        self.valid = not word & COB_ID_INVALID
        self.rtr_allowed = not word & COB_ID_NO_RTR
        self.cob_id = word & COB_ID_MASK_11BIT

    def _check_unlocked(self) -> None:
        if self._guard():
            raise SdoAbort(sdo_abort.CANNOT_TRANSFER_DEVICE_STATE, "PDO parameters locked")

    def _write_cob_id(self, value: int | float) -> None:
        word = int(value)
        self._check_unlocked()
        if word & COB_ID_EXTENDED:
            raise SdoAbort(sdo_abort.VALUE_RANGE_EXCEEDED, "29-bit PDO COB-IDs not supported")
        new_cob = word & COB_ID_MASK_11BIT
        if self.valid and not word & COB_ID_INVALID and new_cob != self.cob_id:
            # CiA 301: the COB-ID of a valid PDO changes only after it is made invalid
            raise SdoAbort(sdo_abort.VALUE_RANGE_EXCEEDED, "invalidate the PDO first")
        self._load_comm(word)
        self._on_change()

    def _write_trans_type(self, value: int | float) -> None:
        self._check_unlocked()
        if not self._accepts_type(int(value)):
            raise SdoAbort(sdo_abort.VALUE_RANGE_EXCEEDED, f"transmission type {value}")
        self.trans_type = int(value)
        self._on_change()

    def _accepts_type(self, trans_type: int) -> bool:
        return trans_type in RPDO_TYPES


class Rpdo(_Pdo):
    def __init__(self, od, number, guard, on_change) -> None:
        super().__init__(od, number, RPDO_COMM_BASE, RPDO_MAP_BASE, guard, on_change)
        self.pending: bytes | None = None
        self.apply_on_reception = False
        self.received = 0
        self.applied = 0
        self.refused_values = 0
        self.length_error = 0  # the EMCY code of the last frame's length error, 0 if none

    @property
    def synchronous(self) -> bool:
        return self.trans_type not in ASYNC_TYPES and not self.apply_on_reception

    def on_frame(self, data: bytes) -> int:
        """A received RPDO: 0, or the EMCY code of its length error (too short: not processed)."""
        if len(data) < self.length:
            return EMCY_PDO_TOO_SHORT
        self.received += 1
        if self.synchronous:
            self.pending = bytes(data[: self.length])
        else:
            self.pending = None
            self._apply(data)
        return EMCY_PDO_TOO_LONG if len(data) > self.length else 0

    def on_sync(self) -> None:
        if self.pending is not None:
            data, self.pending = self.pending, None
            self._apply(data)

    def _apply(self, data: bytes) -> None:
        self.applied += 1
        values = self.codec.unpack_from(data)  # one value per entry: the codec is the mapping's
        for index, entry in enumerate(self.entries):
            try:
                self.od.write_value(entry, values[index])
            except SdoAbort:
                self.refused_values += 1


class Tpdo(_Pdo):
    def __init__(self, od, number, guard, on_change) -> None:
        super().__init__(od, number, TPDO_COMM_BASE, TPDO_MAP_BASE, guard, on_change)
        self._syncs = 0
        self.sent = 0
        self.triggered = False
        self._sampled: bytes | None = None  # type 252: the data of the last SYNC
        self._next_event_s = 0.0
        self._inhibit_until_s = 0.0
        self.inhibit_s = self._timer(SUB_INHIBIT_TIME, INHIBIT_UNIT_S)
        self.event_timer_s = self._timer(SUB_EVENT_TIMER, EVENT_TIMER_UNIT_S)

    def _timer(self, subindex: int, unit_s: float) -> float:
        if (self.comm_index, subindex) not in self.od:
            return 0.0
        self.od.set_hook(self.comm_index, subindex, lambda v: self._set_timer(subindex, v))
        return int(self.od.get(self.comm_index, subindex)) * unit_s

    def _set_timer(self, subindex: int, value: int | float) -> None:
        if subindex == SUB_INHIBIT_TIME:
            self._check_unlocked()
            self.inhibit_s = int(value) * INHIBIT_UNIT_S
        else:
            self.event_timer_s = int(value) * EVENT_TIMER_UNIT_S
            self._next_event_s = 0.0
        self._on_change()

    def _accepts_type(self, trans_type: int) -> bool:
        return trans_type in TPDO_TYPES

    @property
    def event_driven(self) -> bool:
        return self.trans_type in ASYNC_TYPES

    def trigger(self) -> None:
        """An application event: type 0 goes at the next SYNC, 254/255 at the next poll."""
        self.triggered = True

    def sample(self) -> bytes:
        """The mapped values packed now, counted as sent."""
        self.sent += 1
        return self._pack()

    def _pack(self) -> bytes:
        return self.codec.pack(*[entry.value for entry in self.entries])

    def on_sync(self) -> bytes | None:
        """The payload if this SYNC sends the TPDO, else None."""
        trans_type = self.trans_type
        if trans_type == ACYCLIC_SYNC:
            if not self.triggered:
                return None
            self.triggered = False
            return self.sample()
        if trans_type == RTR_SYNC:
            self._sampled = self._pack()
            return None
        if trans_type > SYNC_TYPE_MAX:
            return None
        self._syncs += 1
        if self._syncs < trans_type:
            return None
        self._syncs = 0
        return self.sample()

    def on_remote(self) -> bytes | None:
        """The answer to a remote frame (None when RTR is not allowed or nothing was sampled)."""
        if not self.rtr_allowed:
            return None
        if self.trans_type == RTR_SYNC:
            sampled, self._sampled = self._sampled, None
            if sampled is not None:
                self.sent += 1
            return sampled
        return self.sample()

    def due(self, now_s: float) -> bool:
        """An event-driven TPDO whose event or timer says send, past its inhibit time."""
        if self._next_event_s == 0.0 and self.event_timer_s > 0.0:
            self._next_event_s = now_s + self.event_timer_s
        timer_expired = self.event_timer_s > 0.0 and now_s >= self._next_event_s
        if not (self.triggered or timer_expired) or now_s < self._inhibit_until_s:
            return False
        self.triggered = False
        self._inhibit_until_s = now_s + self.inhibit_s
        if timer_expired:
            # keep the timer's cadence (a poll lands a little late); after a gap, restart it
            self._next_event_s += self.event_timer_s
            if self._next_event_s <= now_s:
                self._next_event_s = now_s + self.event_timer_s
        elif self.event_timer_s > 0.0:
            self._next_event_s = now_s + self.event_timer_s  # an event restarts the timer
        return True


def build_pdos(
    od: ObjectDictionary, guard: ConfigGuard, on_change: Callable[[], None]
) -> tuple[list[Rpdo], list[Tpdo]]:
    """Every RPDO and TPDO whose communication and mapping objects the EDS defines."""
    rpdos = [
        Rpdo(od, n, guard, on_change)
        for n in range(1, 513)
        if (RPDO_COMM_BASE + n - 1, SUB_COB_ID) in od and (RPDO_MAP_BASE + n - 1, 0) in od
    ]
    tpdos = [
        Tpdo(od, n, guard, on_change)
        for n in range(1, 513)
        if (TPDO_COMM_BASE + n - 1, SUB_COB_ID) in od and (TPDO_MAP_BASE + n - 1, 0) in od
    ]
    return rpdos, tpdos

"""Assertions that wait in virtual time: a frame within a delay, a signal value by a deadline.

Both run the bench's kernel forward (lockstep; never the wall clock) only as far as needed, and
fail with an `AssertionError` that says what was expected, over which virtual interval, and what
was seen instead. They accept a `CanWire`, a `Bench` (its primary wire) or, for `expect_frame`,
a python-can bus of the bench (`CanbenchBus`), whose queue they read.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
from cantools.database import Database, Message

from canbench.busdrivers.interface import CanbenchBus
from canbench.plant.can.wire import CanWire, WireEvent, WireEventKind
from canbench.plant.kernel import NS_PER_S
from canbench.tools.decode import load_dbc

Check = Callable[[Any], bool] | tuple[float, float] | float | int | str
SEEN_IDS_SHOWN = 8


def _wire_of(source: Any) -> CanWire:
    if isinstance(source, CanWire):
        return source
    wire = getattr(source, "wire", None)  # a Bench, or anything that carries its wire
    if isinstance(wire, CanWire):
        return wire
    raise TypeError(f"expected a CanWire, a Bench or a CanbenchBus, got {type(source).__name__}")


def _message(db: Database, message: int | str) -> Message:
    try:
        if isinstance(message, str):
            return db.get_message_by_name(message)
        return db.get_message_by_frame_id(message)
    except KeyError:
        label = message if isinstance(message, str) else f"0x{message:X}"
        raise AssertionError(f"the DBC has no message {label}") from None


def _resolve_id(can_id: int | str, dbc: str | Path | None) -> int:
    if isinstance(can_id, str):
        return _message(load_dbc(dbc), can_id).frame_id
    return can_id


def _id_text(can_id: int | str) -> str:
    return can_id if isinstance(can_id, str) else f"0x{can_id:03X}"


def _seen_text(seen: Counter[int]) -> str:
    if not seen:
        return "no frames at all"
    common = ", ".join(f"0x{can_id:03X} x{n}" for can_id, n in seen.most_common(SEEN_IDS_SHOWN))
    more = len(seen) - SEEN_IDS_SHOWN
    return f"seen {common}" + (f" and {more} more ids" if more > 0 else "")


def expect_frame(
    source: CanWire | CanbenchBus | Any,
    can_id: int | str,
    within_s: float,
    *,
    where: Callable[[can.Message], bool] | None = None,
    dbc: str | Path | None = None,
    listen_only: bool = False,
) -> can.Message:
    """The first frame with `can_id` (a number or a DBC message name) completing on the wire
    within `within_s` virtual seconds from now (and passing `where`, if given).

    From a wire (or a Bench) only frames that end after the call count; while it waits the
    check acknowledges frames, as a normal-mode interface watching the wire would, unless
    `listen_only` (then a node alone on the wire sees ACK errors). From a CanbenchBus the bus's
    receive queue is read: frames already queued count, frames of other ids are consumed.
    """
    __tracebackhide__ = True
    if not within_s >= 0:
        raise ValueError(f"within_s must be >= 0, got {within_s}")
    wanted = _resolve_id(can_id, dbc)
    if isinstance(source, CanbenchBus):
        return _expect_on_bus(source, wanted, can_id, within_s, where)
    wire = _wire_of(source)
    kernel = wire.kernel
    start_s = kernel.now_s
    seen: Counter[int] = Counter()
    found: list[can.Message] = []

    def tap(event: WireEvent) -> None:
        if event.kind is not WireEventKind.FRAME or found:
            return
        msg = event.msg
        seen[msg.arbitration_id] += 1
        if msg.arbitration_id == wanted and (where is None or where(msg)):
            found.append(msg)

    wire.add_tap(tap, acknowledge=not listen_only)
    try:
        kernel.run_until(lambda: bool(found), within_s)
    finally:
        wire.remove_tap(tap)
    if found:
        return found[0]
    condition = " matching the condition" if where is not None else ""
    raise AssertionError(
        f"no frame {_id_text(can_id)}{condition} on wire {wire.name} within {within_s:g} s "
        f"(virtual t={start_s:.6f}..{kernel.now_s:.6f} s); {_seen_text(seen)}"
    )


def _expect_on_bus(
    bus: CanbenchBus,
    wanted: int,
    can_id: int | str,
    within_s: float,
    where: Callable[[can.Message], bool] | None,
) -> can.Message:
    __tracebackhide__ = True
    kernel = bus.kernel
    start_ns = kernel.now_ns
    end_ns = start_ns + round(within_s * NS_PER_S)
    seen: Counter[int] = Counter()
    while True:
        remaining_s = max(0.0, (end_ns - kernel.now_ns) / NS_PER_S)
        msg = bus.recv(remaining_s)
        if msg is None:
            break
        seen[msg.arbitration_id] += 1
        if msg.arbitration_id == wanted and (where is None or where(msg)):
            return msg
    condition = " matching the condition" if where is not None else ""
    raise AssertionError(
        f"no frame {_id_text(can_id)}{condition} received by {bus.controller.name} within "
        f"{within_s:g} s (virtual t={start_ns / NS_PER_S:.6f}..{kernel.now_s:.6f} s); "
        f"{_seen_text(seen)}"
    )


def _checker(check: Check) -> tuple[Callable[[Any], bool], str]:
    if callable(check):
        return check, getattr(check, "__name__", "the predicate")
    if isinstance(check, tuple):
        if len(check) != 2:
            raise ValueError(f"bounds are (low, high), got {check!r}")
        low, high = check
        return (lambda v: low <= v <= high), f"{low} <= value <= {high}"
    if isinstance(check, float):
        return (lambda v: math.isclose(v, check, rel_tol=1e-9, abs_tol=1e-12)), f"== {check}"
    return (lambda v: v == check), f"== {check!r}"


def expect_signal(
    source: CanWire | Any,
    message: str | int,
    signal: str,
    check: Check,
    by_s: float | None = None,
    *,
    within_s: float | None = None,
    dbc: str | Path | None = None,
    listen_only: bool = False,
) -> Any:
    """Run until a frame of `message` carries `signal` satisfying `check`; return the value.

    check: a predicate `value -> bool`, bounds `(low, high)` (inclusive), or a value to equal
    (floats compared to 1e-9 relative). The deadline is `by_s`, an absolute virtual time
    (`kernel.now_s` scale), or `within_s` seconds from now: give exactly one. Signals are decoded
    with the project's DBC (or `dbc`), named choices as their names. While it waits the check
    acknowledges frames, as `expect_frame` does, unless `listen_only`.
    """
    __tracebackhide__ = True
    if (by_s is None) == (within_s is None):
        raise ValueError("give exactly one deadline: by_s (absolute) or within_s (from now)")
    wire = _wire_of(source)
    kernel = wire.kernel
    start_s = kernel.now_s
    deadline_s = by_s if by_s is not None else start_s + within_s
    db_message = _message(load_dbc(dbc), message)
    if signal not in {s.name for s in db_message.signals}:
        names = ", ".join(s.name for s in db_message.signals)
        raise AssertionError(f"message {db_message.name} has no signal {signal!r} ({names})")
    ok, described = _checker(check)
    frames = 0
    values: list[tuple[float, Any]] = []
    found: list[Any] = []

    def tap(event: WireEvent) -> None:
        nonlocal frames
        msg = event.msg
        if event.kind is not WireEventKind.FRAME or found:
            return
        if msg.arbitration_id != db_message.frame_id or msg.is_remote_frame:
            return
        if msg.is_extended_id != db_message.is_extended_frame:
            return
        frames += 1
        try:
            decoded = db_message.decode(bytes(msg.data), decode_choices=True)
        except Exception:  # a malformed frame is a finding, not a crash of the check
            values.append((event.end_ns / NS_PER_S, "<undecodable>"))
            return
        value = decoded.get(signal)
        value = getattr(value, "name", value)
        values.append((event.end_ns / NS_PER_S, value))
        if ok(value):
            found.append(value)

    if deadline_s < start_s:
        raise AssertionError(
            f"{db_message.name}.{signal}: deadline t={deadline_s:g} s is already past "
            f"(now t={start_s:.6f} s)"
        )
    wire.add_tap(tap, acknowledge=not listen_only)
    try:
        kernel.run_until(lambda: bool(found), deadline_s - start_s)
    finally:
        wire.remove_tap(tap)
    if found:
        return found[0]
    raise AssertionError(
        f"{db_message.name}.{signal} never satisfied {described} by t={deadline_s:g} s "
        f"(virtual, watched from t={start_s:.6f} s): {_values_text(frames, values)}"
    )


def _values_text(frames: int, values: list[tuple[float, Any]]) -> str:
    if not frames:
        return "no frame of that message on the wire"
    last_t, last = values[-1]
    numbers = [v for _, v in values if isinstance(v, int | float)]
    span = f", range seen [{min(numbers)}, {max(numbers)}]" if numbers else ""
    return f"{frames} frames, last value {last} at t={last_t:.6f} s{span}"

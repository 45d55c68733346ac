"""One fault-injection API: `--fault` specs parsed into actions, applied at virtual times.

Tests, the pytest plugin and `canbench run --fault SPEC` all go through here. A spec names a
fault kind, a target (a wire, node or sensor the scenario declares in `fault_targets()`) and
options; `parse_fault` checks the text alone, `FaultInjector.inject` resolves the target and
schedules the fault on the kernel. Every fault acts where hardware fails: on the wire (frame
faults, a babbling node), on a node's CAN controller (bus-off, a cut cable), on the MCU (reset,
brown-out, reset held, task overrun, oscillator drift), on a sensor or its pin (open circuit,
noise, lost edges, stuck or saturated output). Nothing reaches into firmware state.

Grammar (also `FAULT_SPEC_HELP`, shown by `canbench run --help`):

    SPEC   := KIND ":" TARGET { ":" FIELD }
    FIELD  := KEY "=" VALUE | MODE
    "@T" at the end of any field is shorthand for at=T (frame faults: from=T)
    times are virtual seconds, with an optional unit: 1.5, 1.5s, 20ms, 500us, at most the
    clock's end; identifiers are hex (0x181) or decimal; lists 0x181,0x182; ranges 0x700-0x77F;
    an identifier a node sends is 11-bit (0..0x7FF) unless ext=yes; specs are ASCII

    drop:WIRE      [id=IDS] [sender=NODE] [from=T] [to=T|for=S] [p=P] [count=N] [receivers=A,B]
    corrupt:WIRE   [id=IDS] [sender=NODE] [from=T] [to=T|for=S] [p=P] [count=N] [receivers=A,B]
                   (receivers: a disturbance only they see; without, every node sees it)
    delay:WIRE     by=S [id=IDS] [sender=NODE] [from=T] [to=T|for=S] [p=P] [count=N]
    babble:WIRE    id=ID [ext=yes] [from=T] [to=T|for=S] [dlc=N] [period=S]
    spoof:WIRE     id=ID after=ID data=HEX [ext=yes] [from=T] [to=T|for=S] [count=N]
                   a second producer: one frame on id= after each frame on after=
    bus-off:NODE@T                 TEC past 255; the controller recovers after 128 x 11 bits
    disconnect:NODE@T [for=S]      cable cut; reconnected after S (never without for=)
    reset:NODE@T                   MCU reset: RAM lost, outputs to 0, boots again
    brown-out:NODE@T for=S         supply dip: dead for S, then a power-on boot
    hold-reset:NODE [@T] [for=S]   reset held (without @T the node never starts)
    overrun:NODE by=S [@T] [task=NAME] [for=S]   every activation costs S more
    drift:NODE ppm=P               the oscillator runs P ppm fast (negative: slow), from power-on;
                                   |P| <= 15800 (1.58 %, the most any CAN bit timing tolerates)
    sensor:NAME:MODE [@T] [for=S] [sigma=V] [fraction=F] [value=V] [rail=high|low]
        MODE: open, noisy, disconnect, missing-edges, stuck, saturated, clear
    displace:OBJECT@T [dx=MM] [dy=MM]  a plant's object moved by (dx, dy) mm and let go

Examples: corrupt:can0:p=0.01   drop:can0:id=0x181:from=1.0:to=2.0   babble:can0:id=0x000:from=2
reset:drive_squeeze@3.0   brown-out:drive_right@1.0:for=0.2   sensor:pot:open@2.0

A bad spec raises `FaultSpecError` (a `ScenarioError`: one line, exit code 2 at the CLI).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from canbench.plant.can.babbler import CAN_EFF_MAX_ID, CAN_SFF_MAX_ID, CLASSIC_MAX_DLC, BabblingNode
from canbench.plant.can.controller import CanController
from canbench.plant.can.faults import FaultKind, FrameFault, FrameSelector
from canbench.plant.can.spoofer import SpoofingNode
from canbench.plant.kernel import Kernel, seconds_to_ns
from canbench.tools.scenario import CLOCK_END_S, ScenarioError

FAULT_SPEC_HELP = """\
fault specs (--fault SPEC, repeatable): KIND:TARGET[:FIELD...]; FIELD is key=value or a mode;
'@T' on any field means at=T (virtual seconds; units s, ms, us allowed); ids hex or decimal,
lists a,b and ranges a-b.
  drop|corrupt:WIRE [id=IDS] [sender=NODE] [from=T] [to=T|for=S] [p=P] [count=N]
                    [receivers=A,B] (drop: who loses it; corrupt: who sees the disturbance)
  delay:WIRE by=S [id=IDS] [sender=NODE] [from=T] [to=T|for=S] [p=P] [count=N]
  babble:WIRE id=ID [ext=yes] [from=T] [to=T|for=S] [dlc=N] [period=S]
  spoof:WIRE id=ID after=ID data=HEX [ext=yes] [from=T] [to=T|for=S] [count=N]
                    (a second producer: a frame on id= after each frame on after=)
  bus-off:NODE@T | disconnect:NODE@T[:for=S] | reset:NODE@T | brown-out:NODE@T:for=S
  hold-reset:NODE[@T][:for=S] (no @T: never starts) | overrun:NODE:by=S[@T][:task=NAME][:for=S]
  drift:NODE:ppm=P (from power-on; |P| <= 15800)
  sensor:NAME:MODE[@T][:for=S] with MODE open | noisy[:sigma=V] | disconnect |
         missing-edges[:fraction=F] | stuck[:value=V] | saturated[:rail=high|low] | clear
  displace:OBJECT@T[:dx=MM][:dy=MM] (a plant's object moved and let go)
examples: corrupt:can0:p=0.01  drop:can0:id=0x181:from=1:to=2  delay:can0:id=0x080:by=2ms
          babble:can0:id=0x000:from=2  reset:drive_squeeze@3  sensor:pot:open@2"""

FRAME_KINDS = {"drop": FaultKind.DROP, "corrupt": FaultKind.CORRUPT, "delay": FaultKind.DELAY}
NODE_KINDS = ("bus-off", "disconnect", "reset", "brown-out", "hold-reset", "overrun", "drift")
SENSOR_MODES = ("open", "noisy", "disconnect", "missing-edges", "stuck", "saturated", "clear")
FAULT_KINDS = (*FRAME_KINDS, "babble", "spoof", *NODE_KINDS, "sensor", "displace")
MAX_DISPLACEMENT_MM = 1000.0  # a displacement further than a metre leaves any bench's table

#: Option keys each kind accepts ("at" is always accepted, through "@T" or at=T).
_FRAME_KEYS = {"id", "sender", "from", "to", "for", "p", "count"}
_KEYS: dict[str, set[str]] = {
    "drop": _FRAME_KEYS | {"receivers"},
    "corrupt": _FRAME_KEYS | {"receivers"},
    "delay": _FRAME_KEYS | {"by"},
    "babble": {"id", "ext", "from", "to", "for", "dlc", "period"},
    "spoof": {"id", "after", "data", "ext", "from", "to", "for", "count"},
    "bus-off": {"channel"},
    "disconnect": {"for", "channel"},
    "reset": set(),
    "brown-out": {"for"},
    "hold-reset": {"for"},
    "overrun": {"by", "task", "for"},
    "drift": {"ppm"},
    "sensor": {"for", "sigma", "fraction", "value", "rail"},
    "displace": {"dx", "dy"},
}
_REQUIRED: dict[str, set[str]] = {
    "delay": {"by"},
    "babble": {"id"},
    "spoof": {"id", "after", "data"},
    "brown-out": {"for"},
    "overrun": {"by"},
    "drift": {"ppm"},
}
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
_TIME_RE = re.compile(
    r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?)(s|ms|us)?$", re.IGNORECASE | re.ASCII
)
#: An oscillator off by more than this breaks CAN bit timing at any setting: the largest
#: tolerance any bit timing allows is 1.58 % (Hartwich & Bassemir, "The Configuration of the
#: CAN Bit Timing", Bosch 1999).
MAX_DRIFT_PPM = 15_800.0
_YES_NO = {"yes": True, "1": True, "true": True, "no": False, "0": False, "false": False}
#: What a pin reads with the wire to its sensor cut: a pull-down takes it to 0 V (assumed).
OPEN_PIN_V = 0.0
#: Extra noise of a "noisy" sensor when no sigma= is given (assumed: a worn pot track).
DEFAULT_NOISE_SIGMA_V = 0.05
#: Fraction of encoder edges lost by "missing-edges" when no fraction= is given (assumed).
DEFAULT_MISSING_FRACTION = 0.1


class FaultSpecError(ScenarioError):
    """A fault spec that cannot be parsed or aimed: one clear line, exit code 2."""


class _Invalid(ValueError):
    """An option value out of its range; the message says why."""


# -- parsing ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class FaultSpec:
    """A parsed spec: the kind, its target, a sensor mode, and checked options."""

    text: str
    kind: str
    target: str
    mode: str | None = None
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def at_s(self) -> float | None:
        return self.options.get("at")

    def describe(self) -> str:
        return self.text


def parse_fault(text: str) -> FaultSpec:
    """Parse one spec; raises FaultSpecError with a one-line reason."""
    if not isinstance(text, str) or not text.strip():
        raise FaultSpecError("empty fault spec (see --help for the fault grammar)")
    text = text.strip()
    if not text.isascii():  # int() and float() would read full-width and other digits
        raise _bad(text, "fault specs are ASCII (no full-width or other non-ASCII characters)")
    fields = text.split(":")
    kind = fields[0].strip().lower()
    if kind not in FAULT_KINDS:
        raise _bad(text, f"unknown fault kind {kind!r} (kinds: {', '.join(FAULT_KINDS)})")
    if len(fields) < 2 or not fields[1].split("@")[0].strip():
        raise _bad(text, f"{kind} needs a target: {kind}:NAME")
    raw: dict[str, str] = {}
    words: list[str] = []
    target = ""
    for index, item in enumerate(fields[1:]):
        item = item.strip()
        timed = "@" in item
        if item.count("@") > 1:
            raise _bad(text, "at given twice (one @T per spec)")
        if timed:
            item, at_text = item.rsplit("@", 1)
            _put(raw, "at", at_text.strip(), text)
            item = item.strip()
        if index == 0:
            target = item
            continue
        if not item:
            if timed:
                continue
            raise _bad(text, "empty field (two colons in a row?)")
        if "=" in item:
            key, value = (part.strip() for part in item.split("=", 1))
            _put(raw, key.lower(), value, text)
        else:
            words.append(item.lower())
    mode = _mode_of(kind, words, text)
    allowed = _KEYS[kind] | {"at"}
    for key in raw:
        if key not in allowed:
            keys = ", ".join(sorted(allowed))
            raise _bad(text, f"{kind} has no option {key!r} (options: {keys})")
    missing = _REQUIRED.get(kind, set()) - set(raw)
    if missing:
        raise _bad(text, f"{kind} needs {sorted(missing)[0]}=...")
    options = {key: _convert(key, value, text) for key, value in raw.items()}
    _check_consistency(kind, mode, options, text)
    return FaultSpec(text=text, kind=kind, target=target, mode=mode, options=options)


def parse_faults(texts: Iterable[str]) -> tuple[FaultSpec, ...]:
    return tuple(parse_fault(t) for t in texts)


def _bad(text: str, reason: str) -> FaultSpecError:
    return FaultSpecError(f"bad fault {text!r}: {reason}")


def _put(raw: dict[str, str], key: str, value: str, text: str) -> None:
    if key in raw:
        raise _bad(text, f"{key} given twice")
    if not value:
        raise _bad(text, f"{key} needs a value")
    raw[key] = value


def _mode_of(kind: str, words: list[str], text: str) -> str | None:
    if kind != "sensor":
        if words:
            raise _bad(text, f"{kind} takes key=value options, not {words[0]!r}")
        return None
    if len(words) != 1:
        what = "no mode" if not words else f"two modes ({words[0]}, {words[1]})"
        raise _bad(text, f"sensor faults need one mode, got {what} (modes: {_modes()})")
    if words[0] not in SENSOR_MODES:
        raise _bad(text, f"unknown sensor mode {words[0]!r} (modes: {_modes()})")
    return words[0]


def _modes() -> str:
    return ", ".join(SENSOR_MODES)


def _convert(key: str, value: str, text: str) -> Any:
    try:
        if key in ("at", "from", "to", "for", "by", "period"):
            return _time_s(value)
        if key in ("id", "after"):
            return _ids(value)
        if key == "ext":
            if value.lower() not in _YES_NO:
                raise _Invalid("ext is yes or no")
            return _YES_NO[value.lower()]
        if key == "data":
            return _data(value)
        if key in ("p", "fraction"):
            number = float(value)
            if not 0.0 <= number <= 1.0:
                raise _Invalid(f"{key} must be in [0, 1]")
            return number
        if key in ("count", "dlc"):
            number = int(value, 0)
            if number < (0 if key == "dlc" else 1):
                raise _Invalid("too small")
            if key == "dlc" and number > CLASSIC_MAX_DLC:
                raise _Invalid(f"a classic frame carries at most {CLASSIC_MAX_DLC} bytes")
            return number
        if key in ("ppm", "sigma", "value"):
            number = float(value)
            if not math.isfinite(number):
                raise _Invalid("not a finite number")
            if key == "ppm" and abs(number) > MAX_DRIFT_PPM:
                raise _Invalid(f"an oscillator CAN works with is within +-{MAX_DRIFT_PPM:g} ppm")
            if key == "sigma" and number < 0:
                raise _Invalid("a noise level is not negative")
            return number
        if key in ("dx", "dy"):
            number = float(value)
            if not (math.isfinite(number) and abs(number) <= MAX_DISPLACEMENT_MM):
                raise _Invalid(f"a displacement within +-{MAX_DISPLACEMENT_MM:g} mm")
            return number
        if key == "rail":
            if value.lower() not in ("high", "low"):
                raise _Invalid("rail is high or low")
            return value.lower()
        if key == "receivers":
            return frozenset(name.strip() for name in value.split(",") if name.strip())
        return value  # sender, task, channel: names
    except _Invalid as exc:
        raise _bad(text, f"{key}={value}: {exc}") from None
    except ValueError:
        raise _bad(text, f"{key}={value}: not a valid value") from None


def _time_s(value: str) -> float:
    match = _TIME_RE.match(value.strip())
    if match is None:
        raise ValueError(value)
    seconds = float(match.group(1)) * _TIME_UNITS[(match.group(2) or "s").lower()]
    if seconds < 0 or not math.isfinite(seconds):
        raise _Invalid("times must not be negative")
    if seconds > CLOCK_END_S:
        raise _Invalid(f"past the clock's end ({CLOCK_END_S:.0f} s)")
    return seconds


def _data(value: str) -> bytes:
    """Hex bytes of a frame's data field: 0F00E803 (or with a 0x prefix); at most 8 bytes."""
    digits = value[2:] if value.lower().startswith("0x") else value
    payload = bytes.fromhex(digits)
    if len(payload) > CLASSIC_MAX_DLC:
        raise _Invalid(f"a classic frame carries at most {CLASSIC_MAX_DLC} bytes")
    return payload


def _ids(value: str) -> frozenset[int]:
    ids: set[int] = set()
    for part in value.split(","):
        part = part.strip()
        if "-" in part:
            low_text, high_text = part.split("-", 1)
            low, high = int(low_text, 0), int(high_text, 0)
            if high < low or high - low > 0x7FF:
                raise _Invalid("an id range runs upward and spans at most 2048 ids")
            ids.update(range(low, high + 1))
        else:
            ids.add(int(part, 0))
    if not ids or any(not 0 <= i <= CAN_EFF_MAX_ID for i in ids):
        raise _Invalid("identifiers are 0..0x1FFFFFFF")
    return frozenset(ids)


def _check_consistency(kind: str, mode: str | None, options: dict[str, Any], text: str) -> None:
    if "to" in options and "for" in options and kind in (*FRAME_KINDS, "babble"):
        raise _bad(text, "give to= or for=, not both")
    start = options.get("from", options.get("at", 0.0))
    if "from" in options and "at" in options:
        raise _bad(text, "give from= or @T, not both")
    if options.get("to", math.inf) < start:
        raise _bad(text, "the window ends before it starts")
    if kind == "babble" and len(options["id"]) != 1:
        raise _bad(text, "a babbling node floods one id")
    if kind == "spoof" and (len(options["id"]) != 1 or len(options["after"]) != 1):
        raise _bad(text, "a spoofer sends one id after one other id")
    if kind in ("babble", "spoof") and not options.get("ext", False):
        too_wide = [i for i in options["id"] if i > CAN_SFF_MAX_ID]
        if too_wide:
            raise _bad(
                text, f"id {too_wide[0]:#x} is not an 11-bit identifier (ext=yes for 29 bits)"
            )
    if kind == "delay" and not options["by"] > 0:
        raise _bad(text, "by= must be positive")
    if kind == "brown-out" and not options["for"] > 0:
        raise _bad(text, "for= must be positive")
    if kind == "disconnect" and "for" in options and not options["for"] > 0:
        raise _bad(text, "for= must be positive")
    if kind == "drift" and "at" in options:
        raise _bad(text, "drift is the oscillator's from power-on: no @T")
    if kind == "displace" and not ("dx" in options or "dy" in options):
        raise _bad(text, "displace needs dx= or dy=")
    if kind == "sensor":
        extra = {"sigma": "noisy", "fraction": "missing-edges", "value": "stuck"}
        for key, needs in extra.items():
            if key in options and mode != needs:
                raise _bad(text, f"{key}= goes with mode {needs}, not {mode}")
        if "rail" in options and mode != "saturated":
            raise _bad(text, f"rail= goes with mode saturated, not {mode}")
        if mode == "clear" and "for" in options:
            raise _bad(text, "clear takes no for=")


# -- applying ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class FaultEvent:
    """What the injector did, when (virtual seconds): for summaries and tests."""

    time_s: float
    spec: str
    action: str


class FaultInjector:
    """Aims parsed specs at a scenario's targets and schedules them on its kernel.

    targets: {"wires": {name: CanWire}, "nodes": {name: Mcu|CanbenchBus|CanController},
    "sensors": {name: sensor object or HAL pin}, "objects": {name: a plant with
    `displace_object(dx_m, dy_m)`}} as `Scenario.fault_targets()` returns it.
    """

    def __init__(self, kernel: Kernel, targets: Mapping[str, Mapping[str, Any]]) -> None:
        self.kernel = kernel
        kinds = ("wires", "nodes", "sensors", "objects")
        self.targets = {kind: dict(targets.get(kind, {})) for kind in kinds}
        self.events: list[FaultEvent] = []
        self.frame_faults: list[FrameFault] = []
        self.babblers: list[BabblingNode] = []
        self.spoofers: list[SpoofingNode] = []
        self._pins: dict[int, _PinFault] = {}

    @classmethod
    def for_scenario(cls, scenario: Any) -> FaultInjector:
        return cls(scenario.world.kernel, scenario.fault_targets())

    def inject(self, spec: str | FaultSpec) -> FaultSpec:
        """Check and schedule one fault; raises FaultSpecError for an unknown target."""
        parsed = parse_fault(spec) if isinstance(spec, str) else spec
        if "at" not in parsed.options and "from" not in parsed.options:
            parsed = _starting_now(parsed, self.kernel.now_s, hold_from_power_on=True)
        at_s = parsed.options.get("at", parsed.options.get("from", self.kernel.now_s))
        if seconds_to_ns(at_s) < self.kernel.now_ns:
            raise _bad(parsed.text, f"{at_s} s has already passed (now {self.kernel.now_s} s)")
        if parsed.kind in FRAME_KINDS:
            self._frame_fault(parsed)
        elif parsed.kind == "babble":
            self._babble(parsed)
        elif parsed.kind == "spoof":
            self._spoof(parsed)
        elif parsed.kind == "sensor":
            self._sensor_fault(parsed)
        elif parsed.kind == "displace":
            self._displace(parsed)
        else:
            self._node_fault(parsed)
        return parsed

    def inject_all(self, specs: Iterable[str | FaultSpec]) -> list[FaultSpec]:
        return [self.inject(spec) for spec in specs]

    def summary(self) -> list[dict[str, Any]]:
        return [{"time_s": e.time_s, "spec": e.spec, "action": e.action} for e in self.events]

    # -- lookup -------------------------------------------------------------------------------
    def _target(self, kind: str, spec: FaultSpec) -> Any:
        found = self.targets[kind].get(spec.target)
        if found is None and kind == "nodes":
            found = self._controller_named(spec.target)
        if found is None:
            known = set(self.targets[kind])
            if kind == "nodes":
                known |= {c.name for w in self.targets["wires"].values() for c in w.controllers}
            names = ", ".join(sorted(known)) or "none"
            singular = kind[:-1]
            raise _bad(spec.text, f"no {singular} named {spec.target!r} ({kind}: {names})")
        return found

    def _controller_named(self, name: str) -> CanController | None:
        """A node the scenario did not declare is still reachable by its controller's name."""
        for wire in self.targets["wires"].values():
            for controller in wire.controllers:
                if controller.name == name:
                    return controller
        return None

    def _note(self, spec: FaultSpec, action: str) -> None:
        self.events.append(FaultEvent(round(self.kernel.now_s, 9), spec.text, action))

    def _at(self, spec: FaultSpec, at_s: float, action: Callable[[], str]) -> None:
        def fire() -> None:
            self._note(spec, action())

        self.kernel.call_at(max(self.kernel.now_ns, seconds_to_ns(at_s)), fire)

    # -- wire ---------------------------------------------------------------------------------
    def _window(self, spec: FaultSpec) -> tuple[float, float]:
        options = spec.options
        start_s = options.get("from", options.get("at", 0.0))
        end_s = options.get("to", start_s + options["for"] if "for" in options else math.inf)
        return start_s, end_s

    def _frame_fault(self, spec: FaultSpec) -> None:
        wire = self._target("wires", spec)
        options = spec.options
        sender = options.get("sender")
        on_wire = {c.name for c in wire.controllers} | set(self.targets["nodes"])
        if sender is not None and sender not in on_wire:
            raise _bad(spec.text, f"no node named {sender!r} on {wire.name}")
        unknown = sorted(options.get("receivers", frozenset()) - on_wire)
        if unknown:
            names = ", ".join(sorted(on_wire)) or "none"
            raise _bad(spec.text, f"no receiver named {unknown[0]!r} on {wire.name} ({names})")
        start_s, end_s = self._window(spec)
        fault = FrameFault(
            FRAME_KINDS[spec.kind],
            FrameSelector(
                can_ids=options.get("id"),
                sender=sender,
                start_s=start_s,
                end_s=end_s,
                probability=options.get("p", 1.0),
            ),
            delay_s=options.get("by", 0.0),
            receivers=options.get("receivers"),
            max_count=options.get("count"),
        )
        wire.faults.add(fault)
        self.frame_faults.append(fault)
        self._note(spec, f"{spec.kind} rule on {wire.name} for [{start_s}, {end_s}) s")

    def _babble(self, spec: FaultSpec) -> None:
        wire = self._target("wires", spec)
        start_s, end_s = self._window(spec)
        (can_id,) = spec.options["id"]
        taken = {c.name for c in wire.controllers}
        name = next(n for i in range(1, 1000) if (n := f"babbler{i}") not in taken)
        try:
            babbler = BabblingNode(
                wire,
                can_id,
                start_s=start_s,
                end_s=end_s,
                dlc=spec.options.get("dlc", 8),
                is_extended_id=spec.options.get("ext", False),
                period_s=spec.options.get("period"),
                name=name,
            )
        except ValueError as exc:
            raise _bad(spec.text, str(exc)) from None
        self.babblers.append(babbler)
        self._note(spec, f"{name} floods {can_id:#05x} on {wire.name} in [{start_s}, {end_s}) s")

    def _spoof(self, spec: FaultSpec) -> None:
        wire = self._target("wires", spec)
        start_s, end_s = self._window(spec)
        options = spec.options
        (can_id,) = options["id"]
        (after_id,) = options["after"]
        taken = {c.name for c in wire.controllers}
        name = next(n for i in range(1, 1000) if (n := f"spoofer{i}") not in taken)
        spoofer = SpoofingNode(
            wire,
            can_id,
            after_id,
            options["data"],
            is_extended_id=options.get("ext", False),
            start_s=start_s,
            end_s=end_s,
            max_count=options.get("count"),
            name=name,
        )
        self.spoofers.append(spoofer)
        self._note(spec, f"{name} sends {can_id:#05x} after each {after_id:#05x} on {wire.name}")

    # -- nodes --------------------------------------------------------------------------------
    def _node_fault(self, spec: FaultSpec) -> None:
        node = self._target("nodes", spec)
        options = spec.options
        at_s = options.get("at", 0.0)
        kind = spec.kind
        if kind in ("bus-off", "disconnect"):
            channel = options.get("channel")
            _controller_of(node, channel, spec)  # fails now if the node has no controller
            if kind == "bus-off":
                self._at(spec, at_s, lambda: _bus_off(node, channel, spec))
                return
            self._at(spec, at_s, lambda: _set_connected(node, channel, spec, False))
            if "for" in options:
                back_s = at_s + options["for"]
                self._at(spec, back_s, lambda: _set_connected(node, channel, spec, True))
            return
        mcu = _mcu_of(node, spec)
        if kind == "reset":
            self._at(spec, at_s, _call(mcu.reset, "fault injection", note="reset"))
        elif kind == "brown-out":
            off_s = options["for"]
            self._at(spec, at_s, _call(mcu.brown_out, off_s, note=f"brown-out for {off_s} s"))
        elif kind == "hold-reset":
            if "at" in options:
                self._at(spec, at_s, _call(mcu.hold_in_reset, note="held in reset"))
            else:
                mcu.hold_in_reset()
                self._note(spec, "held in reset from power-on")
            if "for" in options:
                release_s = at_s + options["for"]
                self._at(spec, release_s, _call(mcu.release_reset, note="reset released"))
        elif kind == "overrun":
            by_s, task = options["by"], options.get("task")
            self._at(spec, at_s, lambda: _overrun(mcu, task, by_s, spec))
            if "for" in options:
                self._at(spec, at_s + options["for"], lambda: _overrun(mcu, task, 0.0, spec))
        elif kind == "drift":
            if mcu.boots or mcu.running:
                raise _bad(spec.text, "drift applies from power-on: inject it before the run")
            mcu.clock_drift_ppm = options["ppm"]
            self._note(spec, f"oscillator {options['ppm']:+g} ppm")

    # -- sensors ------------------------------------------------------------------------------
    def _sensor_fault(self, spec: FaultSpec) -> None:
        sensor = self._target("sensors", spec)
        adapter = _sensor_adapter(sensor, spec, self)
        mode = spec.mode
        at_s = spec.options.get("at", 0.0)
        self._at(spec, at_s, lambda: adapter(mode, spec.options))
        if "for" in spec.options:
            self._at(spec, at_s + spec.options["for"], lambda: adapter("clear", {}))

    def _displace(self, spec: FaultSpec) -> None:
        plant = self._target("objects", spec)
        dx_mm, dy_mm = spec.options.get("dx", 0.0), spec.options.get("dy", 0.0)

        def move() -> str:
            plant.displace_object(dx_mm / 1000.0, dy_mm / 1000.0)
            return f"{spec.target} moved by ({dx_mm:g}, {dy_mm:g}) mm"

        self._at(spec, spec.options.get("at", 0.0), move)

    def pin_fault(self, pin: Any, name: str) -> _PinFault:
        key = id(pin)
        if key not in self._pins:
            self._pins[key] = _PinFault(pin, self.kernel.rng(f"fault-pin:{name}"))
        return self._pins[key]


def apply_faults(scenario: Any, specs: Iterable[str | FaultSpec]) -> FaultInjector:
    """Inject every spec into an assembled scenario (the runner's and the plugin's entry)."""
    injector = FaultInjector.for_scenario(scenario)
    injector.inject_all(specs)
    return injector


def _starting_now(spec: FaultSpec, now_s: float, *, hold_from_power_on: bool) -> FaultSpec:
    """A spec without a time acts at once: at=now (hold-reset alone keeps "from power-on")."""
    if spec.kind in ("hold-reset", "drift") and hold_from_power_on:
        return spec
    return replace(spec, options={**spec.options, "at": now_s})


def _call(fn: Callable[..., Any], *args: Any, note: str) -> Callable[[], str]:
    """An action for `_at`: call fn(*args) when the fault fires, and say what happened."""

    def action() -> str:
        fn(*args)
        return note

    return action


def _controller_of(node: Any, channel: str | None, spec: FaultSpec) -> CanController | None:
    """The node's CAN controller now (None while an MCU is unpowered)."""
    if isinstance(node, CanController):
        return node
    hal = getattr(node, "hal", None)
    if hal is not None and hasattr(hal, "can"):
        if channel is not None and channel not in hal.can:
            raise _bad(spec.text, f"node {spec.target!r} has no CAN channel {channel!r}")
        peripheral = hal.can[channel] if channel is not None else next(iter(hal.can.values()))
        return peripheral.controller
    controller = getattr(node, "controller", None)
    if isinstance(controller, CanController):
        return controller
    raise _bad(spec.text, f"node {spec.target!r} has no CAN controller to fault")


def _bus_off(node: Any, channel: str | None, spec: FaultSpec) -> str:
    controller = _controller_of(node, channel, spec)
    if controller is None:
        return "skipped: node not powered"
    controller.force_bus_off()
    return "bus-off"


def _set_connected(node: Any, channel: str | None, spec: FaultSpec, connected: bool) -> str:
    controller = _controller_of(node, channel, spec)
    if controller is None:
        return "skipped: node not powered"
    if connected:
        controller.reconnect()
        return "reconnected"
    controller.disconnect()
    return "disconnected"


def _mcu_of(node: Any, spec: FaultSpec) -> Any:
    needed = ("reset", "brown_out", "hold_in_reset", "release_reset", "tasks")
    if not all(hasattr(node, attribute) for attribute in needed):
        raise _bad(spec.text, f"node {spec.target!r} is not an MCU: {spec.kind} needs one")
    return node


def _overrun(mcu: Any, task: str | None, by_s: float, spec: FaultSpec) -> str:
    chosen = [t for t in mcu.tasks if task is None or t.name == task or t.name.endswith(f":{task}")]
    for firmware_task in chosen:
        firmware_task.inject_overrun(by_s)
    if not chosen:
        return "skipped: no such task running" if task else "skipped: no task running"
    return f"{len(chosen)} task(s) +{by_s} s per activation"


# -- sensor adapters --------------------------------------------------------------------------
SensorAdapter = Callable[[str, Mapping[str, Any]], str]


def _sensor_adapter(sensor: Any, spec: FaultSpec, injector: FaultInjector) -> SensorAdapter:
    """How a mode reaches this kind of sensor; FaultSpecError if it cannot take that mode."""
    from canbench.firmware.runtime.hal.adc import AdcChannel
    from canbench.firmware.runtime.hal.qdec import QuadratureDecoder
    from canbench.plant.ckbot.potentiometer import Potentiometer as CkbotPot
    from canbench.plant.ckbot.potentiometer import PotFault as CkbotPotFault
    from canbench.plant.sensors.current_sensor import CurrentSensor, CurrentSensorFault
    from canbench.plant.sensors.encoder import EncoderFault, QuadratureEncoder
    from canbench.plant.sensors.potentiometer import Potentiometer, PotFault

    mode = spec.mode
    accepted: tuple[str, ...]
    adapter: SensorAdapter
    if hasattr(sensor, "apply_fault") and hasattr(sensor, "clear_fault"):
        return _custom_adapter(sensor)
    if isinstance(sensor, Potentiometer):
        accepted = ("open", "noisy")

        def adapter(m: str, o: Mapping[str, Any]) -> str:
            if m == "clear":
                sensor.clear_fault()
            elif m == "open":
                sensor.inject_fault(PotFault.OPEN_CIRCUIT)
            else:
                sensor.inject_fault(
                    PotFault.EXTRA_NOISE, sigma_v=o.get("sigma", DEFAULT_NOISE_SIGMA_V)
                )
            return f"pot {m}"

    elif isinstance(sensor, CkbotPot):
        accepted = ("open", "noisy")
        if "sigma" in spec.options:
            raise _bad(spec.text, "this pot's noisy level is its fault_noise_std_v parameter")

        def adapter(m: str, o: Mapping[str, Any]) -> str:
            faults = {"clear": CkbotPotFault.NONE, "open": CkbotPotFault.OPEN_CIRCUIT}
            sensor.set_fault(faults.get(m, CkbotPotFault.NOISY))
            return f"pot {m}"

    elif isinstance(sensor, QuadratureEncoder):
        accepted = ("disconnect", "missing-edges")

        def adapter(m: str, o: Mapping[str, Any]) -> str:
            if m == "clear":
                sensor.clear_fault()
            elif m == "disconnect":
                sensor.inject_fault(EncoderFault.DISCONNECTED)
            else:
                fraction = o.get("fraction", DEFAULT_MISSING_FRACTION)
                sensor.inject_fault(EncoderFault.MISSING_EDGES, fraction=fraction)
            return f"encoder {m}"

    elif isinstance(sensor, CurrentSensor):
        accepted = ("stuck", "saturated")

        def adapter(m: str, o: Mapping[str, Any]) -> str:
            if m == "clear":
                sensor.clear_fault()
            elif m == "stuck":
                sensor.inject_fault(CurrentSensorFault.STUCK, value_v=o.get("value", math.nan))
            else:
                high = o.get("rail", "high") == "high"
                sensor.inject_fault(CurrentSensorFault.SATURATED, high=high)
            return f"current sensor {m}"

    elif isinstance(sensor, AdcChannel | QuadratureDecoder):
        pin = injector.pin_fault(sensor, spec.target)
        accepted = pin.modes
        adapter = pin.apply
    else:
        raise _bad(spec.text, f"sensor {spec.target!r} ({type(sensor).__name__}) takes no faults")
    if mode != "clear" and mode not in accepted:
        raise _bad(
            spec.text, f"sensor {spec.target!r} takes modes {', '.join(accepted)}, not {mode}"
        )
    return adapter


def _custom_adapter(sensor: Any) -> SensorAdapter:
    """A bench's own sensor with `apply_fault(mode, **options)` and `clear_fault()`."""

    def adapter(mode: str, options: Mapping[str, Any]) -> str:
        if mode == "clear":
            sensor.clear_fault()
        else:
            extra = {k: v for k, v in options.items() if k not in ("at", "for")}
            sensor.apply_fault(mode, **extra)
        return f"{type(sensor).__name__} {mode}"

    return adapter


class _PinFault:
    """A fault on the wiring between a sensor and a HAL pin (ADC input, decoder inputs).

    For sensors without their own fault hooks: the pin's source is wrapped, as a cut or shorted
    sensor lead would change what the pin sees. ADC pins: open (reads OPEN_PIN_V), noisy (adds
    seeded Gaussian noise), stuck (holds a value, default the present one), saturated (a rail:
    the ADC reference or 0 V). Decoder pins: disconnect (edges stop), missing-edges (a seeded
    binomial share of the edges is lost for good).
    """

    def __init__(self, pin: Any, rng: np.random.Generator) -> None:
        from canbench.firmware.runtime.hal.adc import AdcChannel

        self.pin = pin
        self.rng = rng
        self.is_adc = isinstance(pin, AdcChannel)
        self.original = pin.source if self.is_adc else pin.edge_source
        self.modes = (
            ("open", "noisy", "stuck", "saturated")
            if self.is_adc
            else ("disconnect", "missing-edges")
        )
        self.lost_edges = 0

    def apply(self, mode: str, options: Mapping[str, Any]) -> str:
        source = self.original
        wrapped: Callable[[], Any] = source
        if mode == "open":
            wrapped = lambda: OPEN_PIN_V  # noqa: E731
        elif mode == "noisy":
            sigma_v = options.get("sigma", DEFAULT_NOISE_SIGMA_V)
            wrapped = lambda: source() + sigma_v * float(self.rng.standard_normal())  # noqa: E731
        elif mode == "stuck":
            held = options.get("value", source())
            wrapped = lambda: held  # noqa: E731
        elif mode == "saturated":
            rail = self.pin.vref_v if options.get("rail", "high") == "high" else 0.0
            wrapped = lambda: rail  # noqa: E731
        elif mode == "disconnect":
            frozen = source() - self.lost_edges
            wrapped = lambda: frozen  # noqa: E731
        elif mode == "missing-edges":
            wrapped = self._losing(options.get("fraction", DEFAULT_MISSING_FRACTION))
        elif mode == "clear" and not self.is_adc:
            # edges missed while faulted stay missed: the count resumes from the pins' state
            current = self.pin.edge_source()
            self.lost_edges = source() - current
            offset = self.lost_edges
            wrapped = lambda: source() - offset  # noqa: E731
        if self.is_adc:
            self.pin.source = wrapped
        else:
            self.pin.edge_source = wrapped
        return f"pin {mode}"

    def _losing(self, fraction: float) -> Callable[[], int]:
        source = self.original
        state = {"last": source(), "lost": self.lost_edges}

        def edges() -> int:
            now = source()
            delta = now - state["last"]
            state["last"] = now
            if delta:
                lost = int(self.rng.binomial(abs(delta), fraction))
                state["lost"] += lost if delta > 0 else -lost
            self.lost_edges = state["lost"]
            return now - state["lost"]

        return edges

"""The one fault injector: aims parsed specs at a scenario's targets, on its kernel's clock.

The CLI (`canbench run --fault`), the runner, the pytest plugin and the tests all inject
through `FaultInjector`. Targets come from `Scenario.fault_targets()`:

    {"wires": {name: CanWire}, "nodes": {name: Faultable}, "sensors": {name: Faultable},
     "objects": {name: Displaceable}}

Wire kinds become the wire's frame-fault rules or a foreign node on it (babbler, spoofer); node
and sensor kinds reach the hardware only through its `Faultable` methods (the MCU, its CAN
controller, a sensor, the lead to a pin); a controller on a declared wire is reachable as a node
by its own name. Nothing reaches into firmware state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

from canbench.plant.can.babbler import BabblingNode
from canbench.plant.can.faults import FaultKind, FrameFault, FrameSelector
from canbench.plant.can.spoofer import SpoofingNode
from canbench.plant.can.wire import CanWire
from canbench.plant.faultable import Faultable
from canbench.plant.kernel import Kernel, seconds_to_ns
from canbench.tools.faults.grammar import KINDS, NODE, OBJECT, SENSOR, WIRE
from canbench.tools.faults.parser import FaultSpec, bad_spec, parse_fault

FRAME_KINDS = {"drop": FaultKind.DROP, "corrupt": FaultKind.CORRUPT, "delay": FaultKind.DELAY}
#: Kinds that, without @T, act from power-on rather than now.
FROM_POWER_ON = ("hold-reset", "drift")


@runtime_checkable
class Displaceable(Protocol):
    """A plant whose object a `displace` fault moves (a knock, a hand)."""

    def displace_object(self, dx_m: float, dy_m: float) -> None: ...


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """What the injector did, when (virtual seconds): for summaries and tests."""

    time_s: float
    spec: str
    action: str


class FaultInjector:
    """Checks each spec against its target at once, then schedules it on the kernel."""

    def __init__(self, kernel: Kernel, targets: Mapping[str, Mapping[str, Any]]) -> None:
        self.kernel = kernel
        self.targets = {
            group: dict(targets.get(group, {})) for group in (WIRE, NODE, SENSOR, OBJECT)
        }
        self.events: list[FaultEvent] = []
        self.frame_faults: list[FrameFault] = []
        self.babblers: list[BabblingNode] = []
        self.spoofers: list[SpoofingNode] = []

    @classmethod
    def for_scenario(cls, scenario: Any) -> FaultInjector:
        return cls(scenario.world.kernel, scenario.fault_targets())

    def inject(self, spec: str | FaultSpec) -> FaultSpec:
        """Check and schedule one fault; raises FaultSpecError for a target that cannot take it."""
        parsed = parse_fault(spec) if isinstance(spec, str) else spec
        if "at" not in parsed.options and "from" not in parsed.options:
            parsed = _starting_now(parsed, self.kernel.now_s)
        at_s = parsed.options.get("at", parsed.options.get("from", self.kernel.now_s))
        if seconds_to_ns(at_s) < self.kernel.now_ns:
            raise bad_spec(parsed.text, f"{at_s} s has already passed (now {self.kernel.now_s} s)")
        group = KINDS[parsed.kind].target
        if group == WIRE:
            self._wire_fault(parsed)
        elif group == OBJECT:
            self._displace(parsed)
        else:
            self._hardware_fault(parsed, group)
        return parsed

    def inject_all(self, specs: Iterable[str | FaultSpec]) -> list[FaultSpec]:
        return [self.inject(spec) for spec in specs]

    def summary(self) -> list[dict[str, Any]]:
        return [{"time_s": e.time_s, "spec": e.spec, "action": e.action} for e in self.events]

    # -- lookup -------------------------------------------------------------------------------
    def _target(self, group: str, spec: FaultSpec) -> Any:
        found = self.targets[group].get(spec.target)
        if found is None and group == NODE:
            found = self._controller_named(spec.target)
        if found is None:
            known = set(self.targets[group])
            if group == NODE:
                known |= {c.name for w in self.targets[WIRE].values() for c in w.controllers}
            names = ", ".join(sorted(known)) or "none"
            raise bad_spec(spec.text, f"no {group[:-1]} named {spec.target!r} ({group}: {names})")
        return found

    def _controller_named(self, name: str) -> Faultable | None:
        """A node the scenario did not declare is still reachable by its controller's name."""
        for wire in self.targets[WIRE].values():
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

    # -- nodes and sensors: the Faultable interface -------------------------------------------
    def _hardware_fault(self, spec: FaultSpec, group: str) -> None:
        part = self._target(group, spec)
        kind = spec.mode if group == SENSOR and spec.mode else spec.kind
        options = _hardware_options(spec)
        if not isinstance(part, Faultable):
            what = type(part).__name__
            raise bad_spec(spec.text, f"{group[:-1]} {spec.target!r} ({what}) takes no faults")
        if kind != "clear":
            try:
                part.check_fault(kind, **options)
            except ValueError as exc:
                raise bad_spec(spec.text, f"{group[:-1]} {spec.target!r} {exc}") from None
        if kind == "clear":
            self._at(spec, spec.options["at"], lambda: part.remove_fault(kind, **options))
            return
        if "at" not in spec.options:  # from power-on: at once, before the node boots
            note = part.inject_fault(kind, **options)
            # a held reset says so (it could be mid-run); a drift is never anything else
            self._note(spec, f"{note} from power-on" if KINDS[spec.kind].key("at") else note)
        else:
            self._at(spec, spec.options["at"], lambda: part.inject_fault(kind, **options))
        if KINDS[spec.kind].ends_after_for and "for" in spec.options:
            end_s = spec.options.get("at", 0.0) + spec.options["for"]
            self._at(spec, end_s, lambda: part.remove_fault(kind, **options))

    def _displace(self, spec: FaultSpec) -> None:
        plant = self._target(OBJECT, spec)
        if not isinstance(plant, Displaceable):
            what = type(plant).__name__
            raise bad_spec(spec.text, f"object {spec.target!r} ({what}) cannot be displaced")
        dx_mm, dy_mm = spec.options.get("dx", 0.0), spec.options.get("dy", 0.0)

        def move() -> str:
            plant.displace_object(dx_mm / 1000.0, dy_mm / 1000.0)
            return f"{spec.target} moved by ({dx_mm:g}, {dy_mm:g}) mm"

        self._at(spec, spec.options["at"], move)

    # -- the wire -----------------------------------------------------------------------------
    def _wire_fault(self, spec: FaultSpec) -> None:
        wire: CanWire = self._target(WIRE, spec)
        if spec.kind in FRAME_KINDS:
            self._frame_fault(wire, spec)
        elif spec.kind == "babble":
            self._babble(wire, spec)
        else:
            self._spoof(wire, spec)

    def _window(self, spec: FaultSpec) -> tuple[float, float]:
        options = spec.options
        start_s = options.get("from", options.get("at", 0.0))
        end_s = options.get("to", start_s + options["for"] if "for" in options else math.inf)
        return start_s, end_s

    def _frame_fault(self, wire: CanWire, spec: FaultSpec) -> None:
        options = spec.options
        sender = options.get("sender")
        on_wire = {c.name for c in wire.controllers} | set(self.targets[NODE])
        if sender is not None and sender not in on_wire:
            raise bad_spec(spec.text, f"no node named {sender!r} on {wire.name}")
        unknown = sorted(options.get("receivers", frozenset()) - on_wire)
        if unknown:
            names = ", ".join(sorted(on_wire)) or "none"
            raise bad_spec(spec.text, f"no receiver named {unknown[0]!r} on {wire.name} ({names})")
        start_s, end_s = self._window(spec)
        selector = FrameSelector(
            can_ids=options.get("id"),
            sender=sender,
            start_s=start_s,
            end_s=end_s,
            probability=options.get("p", 1.0),
        )
        fault = FrameFault(
            FRAME_KINDS[spec.kind],
            selector,
            delay_s=options.get("by", 0.0),
            receivers=options.get("receivers"),
            max_count=options.get("count"),
        )
        wire.faults.add(fault)
        self.frame_faults.append(fault)
        self._note(spec, f"{spec.kind} rule on {wire.name} for [{start_s}, {end_s}) s")

    def _babble(self, wire: CanWire, spec: FaultSpec) -> None:
        start_s, end_s = self._window(spec)
        (can_id,) = spec.options["id"]
        name = _free_name(wire, "babbler")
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
            raise bad_spec(spec.text, str(exc)) from None
        self.babblers.append(babbler)
        self._note(spec, f"{name} floods {can_id:#05x} on {wire.name} in [{start_s}, {end_s}) s")

    def _spoof(self, wire: CanWire, spec: FaultSpec) -> None:
        start_s, end_s = self._window(spec)
        options = spec.options
        (can_id,) = options["id"]
        (after_id,) = options["after"]
        name = _free_name(wire, "spoofer")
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


def apply_faults(scenario: Any, specs: Iterable[str | FaultSpec]) -> FaultInjector:
    """Inject every spec into an assembled scenario (the runner's and the plugin's entry)."""
    injector = FaultInjector.for_scenario(scenario)
    injector.inject_all(specs)
    return injector


def _starting_now(spec: FaultSpec, now_s: float) -> FaultSpec:
    """A spec without a time acts at once: at=now (hold-reset and drift: from power-on)."""
    if spec.kind in FROM_POWER_ON:
        return spec
    return replace(spec, options={**spec.options, "at": now_s})


def _hardware_options(spec: FaultSpec) -> dict[str, Any]:
    """The spec's options under the keywords the hardware takes (the grammar's `option`)."""
    kind = KINDS[spec.kind]
    return {
        key.option: spec.options[key.name]
        for key in kind.keys
        if key.option and key.name in spec.options
    }


def _free_name(wire: CanWire, stem: str) -> str:
    """The first of stem1, stem2, ... that no controller on the wire is called."""
    taken = {c.name for c in wire.controllers}
    return next(n for i in range(1, 1000) if (n := f"{stem}{i}") not in taken)

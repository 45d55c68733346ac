"""A bench for one test: a registered scenario assembled on a fresh world, and its faults.

`Bench` is what the `canbench_bench` fixture's factory returns; it is also usable without
pytest (`with Bench.assemble("demo", seed=1) as bench: ...`). `FaultKit` is what the
`canbench_faults` fixture returns: the primary wire's frame faults, the bench's named fault
targets, and the project's fault specs, all through the one injector (`canbench.tools.faults`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from canbench.busdrivers.interface import CanbenchBus
from canbench.busdrivers.registry import use_world
from canbench.plant.can.faults import FrameFault, WireFaults
from canbench.plant.can.wire import CanWire
from canbench.plant.kernel import Kernel
from canbench.plant.world import World
from canbench.tools.faults import FaultInjector
from canbench.tools.recorder import WireRecorder
from canbench.tools.scenario import Scenario
from canbench.tools.scenarios import load_scenario


class Bench:
    """One assembled scenario: its world, primary wire, named nodes and sensors, its clock."""

    def __init__(self, scenario: Scenario, log_path: Path | None = None) -> None:
        self.scenario = scenario
        self.world: World = scenario.world
        self.kernel: Kernel = self.world.kernel
        self.wire: CanWire = scenario.primary_wire
        self.recorder = WireRecorder(self.wire, log_path) if log_path is not None else None
        self._buses: list[CanbenchBus] = []
        self._stack = ExitStack()
        self._stack.enter_context(use_world(self.world))
        self._closed = False

    @classmethod
    def assemble(
        cls, name: str, *, seed: int = 0, log_path: Path | None = None, **params: Any
    ) -> Bench:
        """Build scenario `name` (see `canbench list`) with `params` on a fresh `World(seed)`."""
        scenario_class = load_scenario(name)
        world = World(seed=seed)
        with use_world(world):
            scenario = scenario_class(world, params)
        return cls(scenario, log_path)

    # -- what the scenario declares -----------------------------------------------------------
    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def params(self) -> dict[str, Any]:
        """The scenario's resolved parameters (defaults overlaid with what the test gave)."""
        return dict(self.scenario.params)

    @property
    def wires(self) -> dict[str, CanWire]:
        return dict(self.world.wires)

    def targets(self) -> dict[str, dict[str, Any]]:
        """`Scenario.fault_targets()`: {"wires": {...}, "nodes": {...}, "sensors": {...}}."""
        return self.scenario.fault_targets()

    @property
    def nodes(self) -> dict[str, Any]:
        return dict(self.targets().get("nodes", {}))

    @property
    def sensors(self) -> dict[str, Any]:
        return dict(self.targets().get("sensors", {}))

    def node(self, name: str) -> Any:
        return _named(self.nodes, name, "node", self.name)

    def sensor(self, name: str) -> Any:
        return _named(self.sensors, name, "sensor", self.name)

    @property
    def log_path(self) -> Path | None:
        return self.recorder.path if self.recorder is not None else None

    # -- time ---------------------------------------------------------------------------------
    @property
    def now_s(self) -> float:
        return self.kernel.now_s

    def run_for(self, seconds: float) -> None:
        """Advance virtual time by `seconds`."""
        self.kernel.run_for(seconds)

    def run_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Advance until `predicate()` holds (True) or `timeout_s` virtual seconds pass (False)."""
        return self.kernel.run_until(predicate, timeout_s)

    def run_until_finished(self, timeout_s: float) -> bool:
        """Advance until the scenario says it reached its end (`Scenario.finished()`)."""
        return self.kernel.run_until(self.scenario.finished, timeout_s)

    def result(self) -> dict[str, Any]:
        return self.scenario.result()

    # -- joining the bench as a tool would ----------------------------------------------------
    def bus(self, node_name: str = "test", **kwargs: Any) -> CanbenchBus:
        """A python-can bus on the primary wire (a host tool's view); shut down with the bench."""
        bus = CanbenchBus(
            channel=self.wire.name,
            bitrate=self.wire.bitrate_bps,
            world=self.world,
            node_name=node_name,
            **kwargs,
        )
        self._buses.append(bus)
        return bus

    # -- end ----------------------------------------------------------------------------------
    def close(self) -> None:
        """Close the log, the test's buses and the scenario; safe twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.world.stop_realtime()
            for bus in self._buses:
                bus.shutdown()
            if self.recorder is not None:
                self.recorder.close()
            self.scenario.close()
        finally:
            self._stack.close()

    def __enter__(self) -> Bench:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<Bench {self.name} seed={self.kernel.seed} t={self.now_s:.6f} s>"


def _named(items: Mapping[str, Any], name: str, kind: str, bench: str) -> Any:
    try:
        return items[name]
    except KeyError:
        known = ", ".join(sorted(items)) or "none"
        raise KeyError(f"bench {bench!r} has no {kind} {name!r} (known: {known})") from None


class FaultKit:
    """Faults for one bench: wire frame faults, named targets, fault specs.

    Frame faults act on the primary wire (or `wire=`); times are absolute virtual seconds.
    `inject("reset:drive_squeeze@2.0")` takes the spec grammar of `canbench run --fault`;
    `drop`, `corrupt` and `delay` write such a spec and inject it the same way.
    """

    def __init__(self, bench_fn: Callable[[], Bench]) -> None:
        self._bench_fn = bench_fn
        self._injector: FaultInjector | None = None

    @property
    def bench(self) -> Bench:
        return self._bench_fn()

    @property
    def wire(self) -> WireFaults:
        """The primary wire's `WireFaults` (`add(FrameFault(...))`, `remove`, `clear`, `count`)."""
        return self.bench.wire.faults

    def fault_targets(self) -> dict[str, dict[str, Any]]:
        return self.bench.targets()

    def node(self, name: str) -> Any:
        return self.bench.node(name)

    def sensor(self, name: str) -> Any:
        return self.bench.sensor(name)

    def _frame_fault(
        self,
        kind: str,
        can_ids: Iterable[int] | int | None,
        sender: str | None,
        start_s: float,
        end_s: float,
        probability: float,
        receivers: Iterable[str] | None,
        count: int | None,
        delay_s: float,
        wire: CanWire | str | None,
    ) -> FrameFault:
        """Write the spec `canbench run --fault` would take and inject it."""
        ids = [can_ids] if isinstance(can_ids, int) else list(can_ids or ())
        fields = {
            "by": repr(delay_s) if delay_s else None,
            "id": ",".join(f"{i:#x}" for i in ids) or None,
            "sender": sender,
            "from": repr(start_s) if start_s > self.bench.kernel.now_s else None,
            "to": repr(end_s) if math.isfinite(end_s) else None,
            "p": repr(probability) if probability != 1.0 else None,
            "count": str(count) if count is not None else None,
            "receivers": ",".join(receivers) if receivers is not None else None,
        }
        options = [f"{key}={value}" for key, value in fields.items() if value is not None]
        self.injector.inject(":".join([kind, self._wire_of(wire).name, *options]))
        return self.injector.frame_faults[-1]

    def _wire_of(self, wire: CanWire | str | None) -> CanWire:
        if wire is None:
            return self.bench.wire
        if isinstance(wire, CanWire):
            return wire
        return _named(self.bench.wires, wire, "wire", self.bench.name)

    def drop(
        self,
        can_ids: Iterable[int] | int | None = None,
        *,
        sender: str | None = None,
        start_s: float = 0.0,
        end_s: float = math.inf,
        probability: float = 1.0,
        receivers: Iterable[str] | None = None,
        count: int | None = None,
        wire: CanWire | str | None = None,
    ) -> FrameFault:
        """Receivers (all, or `receivers`) lose the chosen frames; the sender sees success."""
        return self._frame_fault(
            "drop", can_ids, sender, start_s, end_s, probability, receivers, count, 0.0,
            wire,
        )  # fmt: skip

    def corrupt(
        self,
        can_ids: Iterable[int] | int | None = None,
        *,
        sender: str | None = None,
        start_s: float = 0.0,
        end_s: float = math.inf,
        probability: float = 1.0,
        count: int | None = None,
        wire: CanWire | str | None = None,
    ) -> FrameFault:
        """A bit error in the chosen frames: error frame, counters move, automatic resend."""
        return self._frame_fault(
            "corrupt", can_ids, sender, start_s, end_s, probability, None, count, 0.0,
            wire,
        )  # fmt: skip

    def delay(
        self,
        delay_s: float,
        can_ids: Iterable[int] | int | None = None,
        *,
        sender: str | None = None,
        start_s: float = 0.0,
        end_s: float = math.inf,
        probability: float = 1.0,
        count: int | None = None,
        wire: CanWire | str | None = None,
    ) -> FrameFault:
        """The chosen frames wait `delay_s` in their sender before they may arbitrate."""
        return self._frame_fault(
            "delay", can_ids, sender, start_s, end_s, probability, None, count, delay_s,
            wire,
        )  # fmt: skip

    def clear(self) -> None:
        """Remove every frame fault from every wire of the bench."""
        for wire in self.bench.wires.values():
            wire.faults.clear()

    @property
    def injector(self) -> FaultInjector:
        """The bench's `canbench.tools.faults.FaultInjector` (made on first use)."""
        if self._injector is None:
            self._injector = FaultInjector.for_scenario(self.bench.scenario)
        return self._injector

    def inject(self, spec: str) -> Any:
        """Apply one `--fault` spec (e.g. "corrupt:can0:p=0.01", "reset:NODE@2.0")."""
        return self.injector.inject(spec)

    def events(self) -> list[dict[str, Any]]:
        """What the spec injector did so far (time, spec, action)."""
        return self.injector.summary() if self._injector is not None else []

"""Fixtures, marker, options and hooks of the canbench pytest plugin.

Fixtures
    canbench_world   a fresh World (seed from --canbench-seed, default 0), the active one for
                     `can.Bus(interface="canbench")` during the test
    canbench_log     `canbench_log(wire, name=None) -> Path`: record a wire into the test's tmp
                     folder; kept (and named in the report) when the test fails
    canbench_bench   factory `canbench_bench(name=None, *, seed=None, record=True, **params)`
                     -> Bench; the name and parameters default to the test's marker
    canbench_faults  FaultKit of the test's bench (the last one built, else the marker's)
    canbench_checks  `canbench_checks(bench=None, *, wire=None, dbc=None, tolerance=0.1,
                     ignore=(), periods_s=None) -> WireChecks`: the bench's wire checked
                     against its DBC (cycle times, stopped messages, unknown ids, ranges)
                     while the test runs; the test fails with the first violation

Marker
    @pytest.mark.canbench_bench("gripper", seed=3, **params): which bench a test runs on;
    a test marked for a bench that is not registered is an error; `--canbench-bench NAME`
    runs only the tests marked for NAME.

Every test is checked for CanbenchBus objects it opened and did not shut down
(`--canbench-bus-leaks=warn|fail|ignore`, default warn).
"""

from __future__ import annotations

import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from canbench.busdrivers.interface import open_buses
from canbench.busdrivers.registry import use_world
from canbench.plant.can.wire import CanWire
from canbench.plant.world import World
from canbench.pytest_plugin.bench import Bench, FaultKit
from canbench.tools.dbc_checks import WireChecks
from canbench.tools.decode import DbcError, bench_dbc_path, load_dbc
from canbench.tools.recorder import WireRecorder
from canbench.tools.scenarios import SCENARIOS, scenario_names

MARKER = "canbench_bench"
LEAK_MODES = ("warn", "fail", "ignore")
LOG_SECTION = "canbench wire logs"
_REPORTS = pytest.StashKey[dict[str, pytest.TestReport]]()
_LOGS = pytest.StashKey[list[Path]]()
_CHECKS = pytest.StashKey[list[WireChecks]]()


class CanbenchBusLeakWarning(UserWarning):
    """A test left a CanbenchBus open (python-can style: buses must be shut down)."""


# -- configuration -----------------------------------------------------------------------------
def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("canbench", "canbench benches")
    group.addoption(
        "--canbench-seed", type=int, default=0, help="seed of canbench_world and benches (0)"
    )
    group.addoption(
        "--canbench-bench", action="append", default=[], metavar="NAME",
        help="run only tests marked @pytest.mark.canbench_bench(NAME) (repeatable)",
    )  # fmt: skip
    group.addoption(
        "--canbench-keep-logs", action="store_true",
        help="keep wire logs of passing tests too (failing tests always keep theirs)",
    )  # fmt: skip
    group.addoption(
        "--canbench-log-dir", type=Path, default=None, metavar="DIR",
        help="also copy the wire logs of failing tests into DIR",
    )  # fmt: skip
    group.addoption(
        "--canbench-bus-leaks", choices=LEAK_MODES, default="warn",
        help="a CanbenchBus not shut down by the end of its test: warn (default), fail, ignore",
    )  # fmt: skip


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        f"{MARKER}(name, seed=0, **params): the canbench scenario (bench) this test runs on",
    )


def pytest_report_header(config: pytest.Config) -> str:
    return (
        f"canbench: seed {config.getoption('canbench_seed')}, benches {', '.join(scenario_names())}"
        f", bus leaks: {config.getoption('canbench_bus_leaks')}"
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    wanted = set(config.getoption("canbench_bench"))
    unknown = wanted - set(SCENARIOS)
    if unknown:
        raise pytest.UsageError(
            f"--canbench-bench: unknown bench {sorted(unknown)[0]!r} "
            f"(known: {', '.join(scenario_names())})"
        )
    kept, deselected = [], []
    for item in items:
        marker = item.get_closest_marker(MARKER)
        name = _marker_name(marker) if marker is not None else None
        if wanted and name not in wanted:
            deselected.append(item)
            continue
        kept.append(item)
    if deselected:
        config.hook.pytest_deselected(items=deselected)
        items[:] = kept


def _marker_name(marker: pytest.Mark) -> str:
    if not marker.args or not isinstance(marker.args[0], str):
        raise pytest.UsageError(f"@pytest.mark.{MARKER} needs the bench name: {MARKER}('demo')")
    return marker.args[0]


def pytest_runtest_setup(item: pytest.Item) -> None:
    """A test marked for a bench that is not registered is an error, never a skip: a bench
    whose package failed to install would otherwise pass unnoticed."""
    marker = item.get_closest_marker(MARKER)
    name = _marker_name(marker) if marker is not None else None
    if name is not None and name not in SCENARIOS:
        known = ", ".join(scenario_names())
        pytest.fail(f"bench {name!r} is not registered (known: {known})", pytrace=False)


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Any:
    """Remember each phase's report; name the test's wire logs in a failing report."""
    report = yield
    item.stash.setdefault(_REPORTS, {})[report.when] = report
    logs = item.stash.get(_LOGS, [])
    if report.failed and logs:
        report.sections.append((LOG_SECTION, "\n".join(str(path) for path in logs)))
    return report


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Any:
    """After the test's body: its DBC checks, so a violation fails the test itself."""
    result = yield
    violations = [v for checks in item.stash.get(_CHECKS, []) for v in checks.finish()]
    if violations:
        first = min(violations, key=lambda v: v.time_s)
        more = f" (and {len(violations) - 1} more)" if len(violations) > 1 else ""
        pytest.fail(f"canbench_checks: {first.describe()}{more}", pytrace=False)
    return result


def _failed(item: pytest.Item) -> bool:
    return any(report.failed for report in item.stash.get(_REPORTS, {}).values())


# -- fixtures ----------------------------------------------------------------------------------
@pytest.fixture
def canbench_world(request: pytest.FixtureRequest) -> Iterator[World]:
    """A fresh World, active for `can.Bus(interface="canbench")` during the test."""
    world = World(seed=request.config.getoption("canbench_seed"))
    with use_world(world):
        yield world
    world.stop_realtime()


class WireLogs:
    """The `canbench_log` fixture: records wires into the test's tmp folder."""

    def __init__(self, item: pytest.Item, folder: Path) -> None:
        self.item = item
        self.folder = folder
        self.recorders: list[WireRecorder] = []
        item.stash[_LOGS] = []

    @property
    def paths(self) -> list[Path]:
        return list(self.item.stash[_LOGS])

    def reserve(self, name: str, suffix: str = ".log") -> Path:
        """A fresh log path in the test's folder, registered to be kept if the test fails."""
        path = self.folder / f"{name}{suffix}"
        index = 1
        while path in self.item.stash[_LOGS] or path.exists():
            index += 1
            path = self.folder / f"{name}-{index}{suffix}"
        self.item.stash[_LOGS].append(path)
        return path

    def __call__(self, wire: CanWire, name: str | None = None, suffix: str = ".log") -> Path:
        """Record `wire` (candump .log by default; .asc/.blf by suffix) until the test ends."""
        path = self.reserve(name or wire.name, suffix)
        self.recorders.append(WireRecorder(wire, path))
        return path

    def finish(self, failed: bool, keep: bool, copy_to: Path | None) -> None:
        for recorder in self.recorders:
            recorder.close()
        for path in self.paths:
            if not path.exists():
                continue
            if failed and copy_to is not None:
                copy_to.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, copy_to / f"{_safe(self.item.nodeid)}--{path.name}")
            if not failed and not keep:
                path.unlink()


def _safe(nodeid: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in nodeid)


@pytest.fixture
def canbench_log(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[WireLogs]:
    """`canbench_log(wire, name=None) -> Path`: a wire's log, kept when the test fails."""
    logs = WireLogs(request.node, tmp_path)
    yield logs
    config = request.config
    logs.finish(
        failed=_failed(request.node),
        keep=config.getoption("canbench_keep_logs"),
        copy_to=config.getoption("canbench_log_dir"),
    )


class BenchFactory:
    """The `canbench_bench` fixture: `canbench_bench(name=None, *, seed=None, record=True,
    **params) -> Bench`, each call a scenario on its own fresh world, closed after the test."""

    def __init__(self, request: pytest.FixtureRequest, logs: WireLogs) -> None:
        self._request = request
        self._logs = logs
        self.benches: list[Bench] = []
        marker = request.node.get_closest_marker(MARKER)
        self.marker_name = _marker_name(marker) if marker is not None else None
        self.marker_params = dict(marker.kwargs) if marker is not None else {}

    def __call__(
        self, name: str | None = None, *, seed: int | None = None, record: bool = True, **params
    ) -> Bench:
        if name is None:
            if self.marker_name is None:
                raise pytest.UsageError(
                    f"canbench_bench() needs a bench name or @pytest.mark.{MARKER}('name')"
                )
            name = self.marker_name
        defaults = dict(self.marker_params) if name == self.marker_name else {}
        defaults.update(params)
        if seed is None:
            seed = defaults.pop("seed", self._request.config.getoption("canbench_seed"))
        else:
            defaults.pop("seed", None)
        log_path = self._logs.reserve(name) if record else None
        bench = Bench.assemble(name, seed=seed, log_path=log_path, **defaults)
        self.benches.append(bench)
        return bench

    @property
    def current(self) -> Bench:
        """The last bench built in this test, else the marker's bench, built now."""
        return self.benches[-1] if self.benches else self()

    def close(self) -> None:
        for bench in reversed(self.benches):
            bench.close()


@pytest.fixture
def canbench_bench(
    request: pytest.FixtureRequest, canbench_log: WireLogs
) -> Iterator[BenchFactory]:
    """`canbench_bench(name=None, *, seed=None, record=True, **params) -> Bench`: a shipped
    bench (`canbench list`) on a fresh world, its wire recorded; name and parameters default to
    the test's `@pytest.mark.canbench_bench(...)`; closed after the test."""
    factory = BenchFactory(request, canbench_log)
    yield factory
    factory.close()


@pytest.fixture
def canbench_faults(canbench_bench: BenchFactory) -> FaultKit:
    """Faults of the test's bench: `.drop/.corrupt/.delay(...)`, `.wire`, `.fault_targets()`,
    `.node(name)`, `.sensor(name)`, `.inject(spec)`."""
    return FaultKit(lambda: canbench_bench.current)


class ChecksFactory:
    """The `canbench_checks` fixture: `canbench_checks(bench=None, *, wire=None, dbc=None,
    **options) -> WireChecks`. The bench defaults to the test's (`canbench_bench.current`), the
    wire to its primary one, the DBC to the bench's shipped DBC (`canbench dbc BENCH`); options
    are `DbcChecks`'s: `tolerance` (relative, 0.1), `ignore` (message names or ids) and
    `periods_s` (message name -> period, for a bench run with other rates than its DBC's)."""

    def __init__(self, item: pytest.Item, benches: BenchFactory) -> None:
        self._item = item
        self._benches = benches
        item.stash[_CHECKS] = []

    def __call__(
        self,
        bench: Bench | None = None,
        *,
        wire: CanWire | None = None,
        dbc: str | Path | None = None,
        **options: Any,
    ) -> WireChecks:
        bench = bench if bench is not None else self._benches.current
        wire = wire if wire is not None else bench.wire
        try:
            db = load_dbc(dbc if dbc is not None else bench_dbc_path(bench.name))
        except DbcError as exc:
            raise pytest.UsageError(f"canbench_checks: {exc} (give dbc=...)") from None
        checks = WireChecks(wire, db, **options)
        self._item.stash[_CHECKS].append(checks)
        return checks


@pytest.fixture
def canbench_checks(request: pytest.FixtureRequest, canbench_bench: BenchFactory) -> ChecksFactory:
    """`canbench_checks(bench=None, *, wire=None, dbc=None, tolerance=0.1, ignore=(),
    periods_s=None) -> WireChecks`: checks the wire against its DBC while the test runs (cycle
    times from GenMsgCycleTime, stopped messages, unknown ids, signals out of range); the test
    fails with the first violation, its time and the frames around it."""
    return ChecksFactory(request.node, canbench_bench)


@pytest.fixture(autouse=True)
def _canbench_bus_leak_check(request: pytest.FixtureRequest) -> Iterator[None]:
    """Every test: CanbenchBus objects it opened and did not shut down are reported
    (`--canbench-bus-leaks=warn|fail|ignore`) and shut down."""
    mode = request.config.getoption("canbench_bus_leaks")
    before = {id(bus) for bus in open_buses()}
    yield
    if mode == "ignore":
        return
    leaked = [bus for bus in open_buses() if id(bus) not in before]
    if not leaked:
        return
    names = ", ".join(sorted(f"{bus.controller.name} on {bus.channel}" for bus in leaked))
    for bus in leaked:
        bus.shutdown()  # so one leak does not spill into the next test
    message = f"{len(leaked)} CanbenchBus left open by {request.node.nodeid}: {names}"
    if mode == "fail":
        pytest.fail(message, pytrace=False)
    warnings.warn(CanbenchBusLeakWarning(message), stacklevel=1)

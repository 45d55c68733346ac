"""The scenarios `canbench run` knows: every `canbench.scenarios` entry point, imported only when
asked for. canbench registers its own benches the same way (`pyproject.toml`), so a bench in a
package of its own appears in `canbench list`, `canbench run` and the pytest plugin's marker
once installed (see docs/BENCH_PLUGINS.md)."""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from canbench.tools.scenario import Scenario, ScenarioError

ENTRY_POINT_GROUP = "canbench.scenarios"


def _registered() -> dict[str, str]:
    """name -> "module:Class" of every installed bench; the first distribution to claim a
    name keeps it (canbench's own benches come first, so a plugin cannot shadow them)."""
    found: dict[str, str] = {}
    points = sorted(entry_points(group=ENTRY_POINT_GROUP), key=_canbench_first)
    for point in points:
        found.setdefault(point.name, point.value)
    return found


def _canbench_first(point: object) -> tuple[bool, str]:
    dist = getattr(point, "dist", None)
    name = getattr(dist, "name", "") or ""
    return (name != "canbench", name)


#: name -> "module:Class" (read once per process, like python-can's interface list)
SCENARIOS: dict[str, str] = _registered()


def scenario_names() -> list[str]:
    return sorted(SCENARIOS)


def load_scenario(name: str) -> type[Scenario]:
    """A registered scenario by name, or `package.module:Class` naming your own bench (so a
    sweep's workers, which import what they run, can run a bench from outside canbench)."""
    target = SCENARIOS.get(name) or (name if ":" in name else None)
    if target is None:
        raise ScenarioError(f"unknown scenario {name!r} (known: {', '.join(scenario_names())})")
    module_name, _, class_name = target.partition(":")
    try:
        found = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as exc:
        if name in SCENARIOS and module_name.startswith("canbench."):
            raise  # canbench's own bench failing to import is a bug, not a user's mistake
        raise ScenarioError(f"cannot load scenario {name!r} ({target}): {exc}") from None
    if not (isinstance(found, type) and issubclass(found, Scenario)):
        raise ScenarioError(f"{name!r} ({target}) is not a canbench Scenario class")
    return found

"""The scenarios `canbench run` knows, imported only when asked for."""

from __future__ import annotations

import importlib

from canbench.tools.scenario import Scenario, ScenarioError

#: name -> "module:Class"; a bench registers here once it exists.
SCENARIOS: dict[str, str] = {
    "demo": "canbench.tools.scenarios.demo:DemoScenario",
    "edge-roll": "canbench.tools.benches.edge_roll:EdgeRollScenario",
    "whole-arm": "canbench.tools.benches.whole_arm:WholeArmScenario",
    "gripper": "canbench.tools.benches.gripper:GripperScenario",
}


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
        if name in SCENARIOS:
            raise
        raise ScenarioError(f"cannot load scenario {name!r}: {exc}") from None
    if not (isinstance(found, type) and issubclass(found, Scenario)):
        raise ScenarioError(f"{name!r} is not a Scenario class")
    return found

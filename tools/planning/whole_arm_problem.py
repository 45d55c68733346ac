"""The whole-arm planning problem for a bench layout and an object (`canbench plan whole-arm`).

Layouts and the effectors come from the plant's config (plant/config/whole_arm.toml), the
position loop's stiffness and torque limit from the module firmware's (firmware/ckbot/
config.toml), the planner's own settings from whole_arm_planner.toml beside this module.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from canbench.firmware.ckbot.config import load_firmware_params
from canbench.plant.ckbot.whole_arm import WholeArmParams, load_whole_arm_params
from canbench.plant.config_file import ConfigError, ConfigFile
from canbench.tools.planning.convex_polygon import (
    Polygon,
    named_object,
    random_convex_polygon,
    transformed,
)
from canbench.tools.planning.curved_restraint import CircularEffector, synthesize_contact_pairs
from canbench.tools.planning.planar_chain import Chain
from canbench.tools.planning.whole_arm_plan import (
    PlannerSettings,
    PlanningFailure,
    Problem,
    plan_grasp,
    plan_to_json,
)


def load_settings() -> tuple[PlannerSettings, int]:
    """The planner's settings and the random object's draw budget."""
    config = ConfigFile.read("canbench.tools.planning", "whole_arm_planner.toml")
    servo = load_firmware_params().servo
    settings = config.build(
        PlannerSettings,
        "planner",
        kp_nm_per_rad=servo.kp_nm_per_rad,
        torque_limit_nm=servo.torque_limit_nm,
    )
    draws = config.table("random_object").get("draws")
    if not isinstance(draws, int) or draws < 1:
        raise config.error("random_object", f"draws must be a whole number >= 1, got {draws!r}")
    return settings, draws


def effector_of(params: WholeArmParams) -> CircularEffector:
    return CircularEffector(params.effector.arc_radius_m, params.effector.arc_half_angle_rad)


def object_polygon(
    kind: str, params: WholeArmParams, rng: np.random.Generator, draws: int
) -> Polygon:
    """The object centred on its origin; `random` draws until the arcs can restrain it.

    A random convex polygon has a contact pair the bench's fixed arcs restrain and cage about
    one draw in three (an arc cuts a vertex's edges when they leave it at less than half its
    aperture): the object set is the restrainable ones, as the paper's effectors are chosen
    for the object (s.3.1, "the minimum required aperture ... determined by the object").
    """
    radius = params.object.circumradius_m
    if kind != "random":
        return named_object(kind, radius, rng)
    arc = effector_of(params)
    for _ in range(draws):
        polygon = random_convex_polygon(rng, radius)
        if any(p.usable for p in synthesize_contact_pairs(polygon, arc)):
            return polygon
    raise PlanningFailure(f"no restrainable random object in {draws} draws")


def build_problem(
    layout: str, local_polygon: Polygon, pose: tuple[float, float, float]
) -> tuple[Problem, PlannerSettings]:
    """The object's outline about its centre, placed at pose (x_m, y_m, angle_rad)."""
    params = layout_params(layout)
    settings, _ = load_settings()
    arms = tuple(
        Chain(
            (a.base_x_m, a.base_y_m),
            a.base_angle_rad,
            a.modules,
            params.link.length_m,
            params.servo.joint.joint_limit_rad,
        )
        for a in params.arms
    )
    problem = Problem(
        arms=arms,
        initial_q=tuple(a.initial_joint_angles_rad for a in params.arms),
        obstacle=transformed(local_polygon, *pose),
        effector=effector_of(params),
        wall_m=params.effector.thickness_m,
        link_width_m=params.link.width_m,
    )
    return problem, settings


def layout_params(layout: str) -> WholeArmParams:
    try:
        return load_whole_arm_params(layout)
    except ConfigError as exc:
        raise PlanningFailure(f"layout {layout!r}: {exc}") from None


def default_pose(layout: str) -> tuple[float, float, float]:
    """The layout's object placement from the plant's config (x_m, y_m, angle_rad)."""
    place = layout_params(layout).placement
    return place.x_m, place.y_m, place.angle_rad


def plan_document(
    layout: str, kind: str, pose: tuple[float, float, float], rng: np.random.Generator
) -> tuple[dict[str, Any], Problem, Any]:
    """Plan for a layout and object: the plan's JSON (what `--plan FILE` reads), the problem
    and the plan; PlanningFailure when there is none."""
    local = object_polygon(kind, layout_params(layout), rng, load_settings()[1])
    problem, settings = build_problem(layout, local, pose)
    plan = plan_grasp(problem, settings)
    document = {
        "feasible": True,
        "layout": layout,
        "object": kind,
        "object_local_m": [list(v) for v in local],
        "object_pose": list(pose),
        **plan_to_json(plan, problem),
    }
    return document, problem, plan

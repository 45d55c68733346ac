"""Whole-arm grasping plant (seed 001, section 4): planar CKBot chains around a polygon, pymunk.

Top view of a table: the plane holds no gravity; the object's table friction is a pair of
pymunk constraints to the ground with max forces mu*m*g and mu*m*g*r_f (the usual top-down
friction: solved implicitly, the object sticks when not pushed).

Each arm is a serial chain from a fixed base. Joint k joins body k-1 (the base for k = 0) to
link k; joint angle q = angle(link k) - angle(body k-1), positive counter-clockwise, zero when
the link continues straight on. Each joint is one CKBot servo module (`ServoModule`, the same
HAL contract as the standalone module: `set_drive(duty, enabled)`, `pot_voltage_v()`,
`current_sense_v()`), with its mechanics integrated by pymunk instead of by the module:

    tau_motor = a - c * qdot  (the module's torque-speed line, or the constant current limit)
    a:       equal and opposite body torques on link k and body k-1 (explicit, constant)
    c*qdot:  a DampedRotarySpring of stiffness 0 and damping c (pymunk integrates the damping
             exactly, exp(-c dt / I), so the stiff back-EMF brake cannot go unstable)
    gear friction: a SimpleMotor with rate 0 and max torque friction_torque_nm
    hard stops:    a RotaryLimitJoint at +-joint_limit_rad

The motor's reflected rotor inertia N^2 J_rotor is added to link k's own moment (exact for a
fixed parent; an approximation further down a moving chain). The last link of every arm
carries the curved end-effector, an arc of segment shapes concave toward the link's far side.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymunk

from canbench.plant.ckbot.servo_module import ServoModule, ServoModuleParams, load_servo_params
from canbench.plant.config_file import PLANT_PARAMETERS, ConfigError, ConfigFile, require_positive


@dataclass(frozen=True)
class LinkParams:
    length_m: float
    width_m: float
    mass_kg: float
    friction: float

    def __post_init__(self) -> None:
        require_positive("link", length_m=self.length_m, width_m=self.width_m, mass_kg=self.mass_kg)


@dataclass(frozen=True)
class EffectorParams:
    arc_radius_m: float
    arc_half_angle_rad: float
    segments: int
    thickness_m: float

    def __post_init__(self) -> None:
        require_positive("effector", arc_radius_m=self.arc_radius_m, segments=self.segments)
        if not 0.0 < self.arc_half_angle_rad < math.pi / 2:
            raise ConfigError("effector arc_half_angle_rad must lie in (0, pi/2)")


@dataclass(frozen=True)
class PolygonParams:
    sides: int
    circumradius_m: float
    mass_kg: float
    friction: float
    ground_friction_coefficient: float
    escape_radius_m: float

    def __post_init__(self) -> None:
        if self.sides < 3:
            raise ConfigError(f"object needs at least 3 sides, got {self.sides}")
        require_positive(
            "object",
            circumradius_m=self.circumradius_m,
            mass_kg=self.mass_kg,
            escape_radius_m=self.escape_radius_m,
        )


@dataclass(frozen=True)
class WorldParams:
    gravity_m_s2: float
    solver_iterations: int


@dataclass(frozen=True)
class ArmParams:
    name: str
    base_x_m: float
    base_y_m: float
    base_angle_rad: float
    modules: int
    initial_joint_angles_rad: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.modules < 1 or len(self.initial_joint_angles_rad) != self.modules:
            raise ConfigError(
                f"arm {self.name}: needs modules >= 1 and one initial angle per module"
            )


@dataclass(frozen=True)
class ObjectPlacement:
    x_m: float
    y_m: float
    angle_rad: float


@dataclass(frozen=True)
class WholeArmParams:
    link: LinkParams
    effector: EffectorParams
    object: PolygonParams
    world: WorldParams
    arms: tuple[ArmParams, ...]
    placement: ObjectPlacement
    servo: ServoModuleParams

    @property
    def module_count(self) -> int:
        return sum(arm.modules for arm in self.arms)


def load_whole_arm_params(layout: str = "two_arms", path: Path | None = None) -> WholeArmParams:
    """Parameters for `layout` ("two_arms" or "thirteen") from the shipped whole_arm.toml."""
    config = ConfigFile.read(PLANT_PARAMETERS, "whole_arm.toml", path)
    where = f"layouts.{layout}"
    arms_raw = config.table(where).get("arm", [])
    if not arms_raw:
        raise config.error(where, "defines no arm")
    arms = tuple(_arm(config, raw, where) for raw in arms_raw)
    return WholeArmParams(
        link=config.build(LinkParams, "link"),
        effector=config.build(EffectorParams, "effector"),
        object=config.build(PolygonParams, "object"),
        world=config.build(WorldParams, "world"),
        arms=arms,
        placement=config.build(ObjectPlacement, f"{where}.object"),
        servo=load_servo_params(),
    )


def _arm(config: ConfigFile, raw: dict[str, Any], where: str) -> ArmParams:
    table = dict(raw)
    table["initial_joint_angles_rad"] = tuple(table.get("initial_joint_angles_rad", ()))
    return config.build(ArmParams, f"{where}.arm", table)


# -- state read back ------------------------------------------------------------------------
class JointReading:
    def __init__(
        self, arm: str, index: int, angle_rad: float, speed_rad_s: float, motor_torque_nm: float
    ) -> None:
        self.arm = arm
        self.index = index  # 0 at the base
        self.angle_rad = angle_rad
        self.speed_rad_s = speed_rad_s
        # the module's actual output torque (what current sense reports)
        self.motor_torque_nm = motor_torque_nm


class WholeArmState:
    """Plant truth after a step (for benches, logs and tests; firmware sees only the modules)."""

    def __init__(
        self,
        time_s: float,
        joints: tuple[JointReading, ...],
        effector_positions_m: tuple[tuple[float, float], ...],
        effector_distance_m: float,
        object_pose: tuple[float, float, float],
        object_speed_m_s: float,
        object_angular_speed_rad_s: float,
        effector_contacts: tuple[bool, ...],
        link_contacts: tuple[tuple[bool, ...], ...],
        escaped: bool,
    ) -> None:
        self.time_s = time_s
        self.joints = joints
        self.effector_positions_m = effector_positions_m  # arc centre point, per arm
        # between the first and the last arm's effector
        self.effector_distance_m = effector_distance_m
        self.object_pose = object_pose  # x_m, y_m, angle_rad
        self.object_speed_m_s = object_speed_m_s
        self.object_angular_speed_rad_s = object_angular_speed_rad_s
        self.effector_contacts = effector_contacts  # per arm: its effector touches the object
        self.link_contacts = link_contacts  # per arm, per link: that link touches it
        self.escaped = escaped


class _Joint:
    def __init__(
        self,
        module: ServoModule,
        parent: pymunk.Body,
        child: pymunk.Body,
        damper: pymunk.DampedRotarySpring,
        parent_dynamic: bool,
        drive_nm: float = 0.0,
        damping_nm_s_rad: float = 0.0,
        drive_gain: float = 1.0,
    ) -> None:
        self.module = module
        self.parent = parent
        self.child = child
        self.damper = damper
        self.parent_dynamic = parent_dynamic
        self.drive_nm = drive_nm
        self.damping_nm_s_rad = damping_nm_s_rad
        self.drive_gain = drive_gain


class WholeArmPlant:
    """Build with params and a Generator; `modules` are the HAL-facing servo modules."""

    def __init__(
        self,
        params: WholeArmParams,
        rng: np.random.Generator,
        object_vertices_m: tuple[tuple[float, float], ...] | None = None,
    ) -> None:
        """object_vertices_m: the object's convex outline about its centre (default: the
        regular polygon of params.object); placed at params.placement either way."""
        self.params = params
        self._object_vertices_m = object_vertices_m
        self.time_s = 0.0
        self.space = pymunk.Space()
        self.space.iterations = params.world.solver_iterations
        self._joints: list[_Joint] = []
        self._arm_links: list[list[pymunk.Body]] = []
        self._shape_owner: dict[pymunk.Shape, tuple[int, int, bool]] = {}
        module_rngs = rng.spawn(params.module_count)
        for arm_index, arm in enumerate(params.arms):
            self._build_arm(arm_index, arm, module_rngs)
        self.object_body = self._build_object()
        self._start_xy = (params.placement.x_m, params.placement.y_m)
        self.modules: tuple[ServoModule, ...] = tuple(joint.module for joint in self._joints)
        self._state: WholeArmState | None = None
        self._dt_s = 0.0

    @property
    def state(self) -> WholeArmState:
        """Outputs after the last step (built on first access: reading costs more than a step)."""
        if self._state is None:
            self._state = self._read_state()
        return self._state

    # -- building -----------------------------------------------------------------------------
    def _build_arm(self, arm_index: int, arm: ArmParams, rngs: list[np.random.Generator]) -> None:
        link = self.params.link
        gear = self.params.servo.gearmotor
        limit = self.params.servo.joint.joint_limit_rad
        base = pymunk.Body(body_type=pymunk.Body.STATIC)
        base.position = (arm.base_x_m, arm.base_y_m)
        base.angle = arm.base_angle_rad
        self.space.add(base)
        shape_filter = pymunk.ShapeFilter(group=arm_index + 1)  # no self-collision in an arm
        parent, heading, joint_xy = base, arm.base_angle_rad, pymunk.Vec2d(*base.position)
        links: list[pymunk.Body] = []
        for k in range(arm.modules):
            q0 = arm.initial_joint_angles_rad[k]
            if abs(q0) > limit:
                raise ConfigError(f"arm {arm.name} joint {k}: initial angle beyond the limit")
            heading += q0
            moment = link.mass_kg * (link.length_m**2 + link.width_m**2) / 12.0
            body = pymunk.Body(link.mass_kg, moment + gear.reflected_inertia_kg_m2)
            body.position = joint_xy
            body.angle = heading
            body.center_of_gravity = (link.length_m / 2.0, 0.0)
            box = pymunk.Poly(
                body,
                [
                    (0.0, -link.width_m / 2),
                    (link.length_m, -link.width_m / 2),
                    (link.length_m, link.width_m / 2),
                    (0.0, link.width_m / 2),
                ],
            )
            box.friction = link.friction
            box.filter = shape_filter
            self.space.add(body, box)
            self._shape_owner[box] = (arm_index, k, False)
            if k == arm.modules - 1:
                for segment in self._effector_segments(body):
                    segment.filter = shape_filter
                    self.space.add(segment)
                    self._shape_owner[segment] = (arm_index, k, True)
            self._add_joint(parent, body, joint_xy, ServoModule(self.params.servo, rngs.pop(0), q0))
            links.append(body)
            joint_xy = body.local_to_world((link.length_m, 0.0))
            parent = body
        self._arm_links.append(links)

    def _effector_segments(self, body: pymunk.Body) -> list[pymunk.Segment]:
        """Arc of radius R centred R beyond the link's tip: deepest point at the tip."""
        e = self.params.effector
        tip_x = self.params.link.length_m
        centre = (tip_x + e.arc_radius_m, 0.0)
        angles = np.linspace(-e.arc_half_angle_rad, e.arc_half_angle_rad, e.segments + 1)
        points = [
            (centre[0] - e.arc_radius_m * math.cos(a), e.arc_radius_m * math.sin(a)) for a in angles
        ]
        segments = []
        for start, end in zip(points[:-1], points[1:], strict=True):
            segment = pymunk.Segment(body, start, end, e.thickness_m)
            segment.friction = self.params.link.friction
            segments.append(segment)
        return segments

    def _add_joint(
        self, parent: pymunk.Body, child: pymunk.Body, xy: pymunk.Vec2d, module: ServoModule
    ) -> None:
        servo = self.params.servo
        limit = servo.joint.joint_limit_rad
        pivot = pymunk.PivotJoint(parent, child, xy)
        stops = pymunk.RotaryLimitJoint(parent, child, -limit, limit)
        friction = pymunk.SimpleMotor(parent, child, 0.0)
        friction.max_force = servo.gearmotor.friction_torque_nm
        damper = pymunk.DampedRotarySpring(parent, child, 0.0, 0.0, 0.0)
        for constraint in (pivot, stops, friction, damper):
            constraint.collide_bodies = False
        self.space.add(pivot, stops, friction, damper)
        dynamic = parent.body_type == pymunk.Body.DYNAMIC
        self._joints.append(_Joint(module, parent, child, damper, dynamic))

    def _build_object(self) -> pymunk.Body:
        o, place = self.params.object, self.params.placement
        vertices = (
            list(self._object_vertices_m)
            if self._object_vertices_m is not None
            else [
                (o.circumradius_m * math.cos(a), o.circumradius_m * math.sin(a))
                for a in np.linspace(0.0, 2.0 * math.pi, o.sides, endpoint=False)
            ]
        )
        body = pymunk.Body(o.mass_kg, pymunk.moment_for_poly(o.mass_kg, vertices))
        body.position = (place.x_m, place.y_m)
        body.angle = place.angle_rad
        shape = pymunk.Poly(body, vertices)
        shape.friction = o.friction
        self.space.add(body, shape)
        # table friction: mu m g against sliding, mu m g (2/3) r against spinning (a disc)
        normal_n = o.mass_kg * self.params.world.gravity_m_s2
        ground = self.space.static_body
        slide = pymunk.PivotJoint(ground, body, (0.0, 0.0), (0.0, 0.0))
        spin = pymunk.GearJoint(ground, body, 0.0, 1.0)
        slide.max_bias = spin.max_bias = 0.0  # velocity-only: friction, not a spring
        slide.max_force = o.ground_friction_coefficient * normal_n
        spin.max_force = slide.max_force * (2.0 / 3.0) * o.circumradius_m
        self.space.add(slide, spin)
        self._object_shape = shape
        return body

    def displace_object(self, dx_m: float, dy_m: float) -> None:
        """A disturbance: someone moves the object by (dx, dy) and lets go (at rest)."""
        body = self.object_body
        body.position = (body.position.x + dx_m, body.position.y + dy_m)
        body.velocity = (0.0, 0.0)
        body.angular_velocity = 0.0
        self.space.reindex_shapes_for_body(body)
        self._start_xy = (self._start_xy[0] + dx_m, self._start_xy[1] + dy_m)
        self._state = None

    # -- stepping -----------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Apply every module's drive, advance pymunk by dt_s, read the joints back."""
        require_positive("WholeArmPlant.step", dt_s=dt_s)
        for joint in self._joints:
            line = joint.module.torque_line()
            if line.damping_nm_s_rad != joint.damping_nm_s_rad or dt_s != self._dt_s:
                joint.damper.damping = joint.damping_nm_s_rad = line.damping_nm_s_rad
                joint.drive_gain = self._drive_gain(joint, line.damping_nm_s_rad, dt_s)
            joint.drive_nm = line.offset_nm * joint.drive_gain
            joint.child.torque += joint.drive_nm
            if joint.parent_dynamic:
                joint.parent.torque -= joint.drive_nm
        self._dt_s = dt_s
        self.space.step(dt_s)
        self.time_s += dt_s
        for joint in self._joints:
            child, parent = joint.child, joint.parent
            angle = child.angle - parent.angle
            speed = child.angular_velocity - parent.angular_velocity
            # the damper's torque on the child is +impulse / dt (negative for positive qdot)
            damping_nm = joint.damper.impulse / dt_s
            joint.module.follow_joint(angle, speed, joint.drive_nm + damping_nm)
        self._state = None

    @staticmethod
    def _drive_gain(joint: _Joint, damping_nm_s_rad: float, dt_s: float) -> float:
        """(e^k - 1) / k, k = c dt (1/I_parent + 1/I_child), pymunk's own damper exponent.

        pymunk adds the body torque a before the damper decays the joint speed by e^-k, so
        w_next = (w + a dt / I) e^-k. The exact solution of I w' = a - c w over dt is
        w_next = a/c + (w - a/c) e^-k; the two agree when a is scaled by (e^k - 1) / k.
        Exact for a joint on a fixed parent, close along a chain.
        """
        inverse = 1.0 / joint.child.moment
        if joint.parent_dynamic:
            inverse += 1.0 / joint.parent.moment
        k = damping_nm_s_rad * dt_s * inverse
        return math.expm1(k) / k if k > 1e-12 else 1.0

    # -- reading ------------------------------------------------------------------------------
    def _read_state(self) -> WholeArmState:
        joints = []
        k = 0
        for arm in self.params.arms:
            for index in range(arm.modules):
                s = self._joints[k].module.state
                joints.append(
                    JointReading(arm.name, index, s.angle_rad, s.speed_rad_s, s.motor_torque_nm)
                )
                k += 1
        effectors = tuple(self.effector_position_m(i) for i in range(len(self.params.arms)))
        effector_contacts, link_contacts = self._contacts()
        body = self.object_body
        dx = body.position.x - self._start_xy[0]
        dy = body.position.y - self._start_xy[1]
        return WholeArmState(
            time_s=self.time_s,
            joints=tuple(joints),
            effector_positions_m=effectors,
            effector_distance_m=math.dist(effectors[0], effectors[-1]),
            object_pose=(body.position.x, body.position.y, body.angle),
            object_speed_m_s=body.velocity.length,
            object_angular_speed_rad_s=body.angular_velocity,
            effector_contacts=effector_contacts,
            link_contacts=link_contacts,
            escaped=math.hypot(dx, dy) > self.params.object.escape_radius_m,
        )

    def effector_position_m(self, arm_index: int) -> tuple[float, float]:
        """The arc's deepest point (the last link's tip) in world coordinates."""
        tip = self._arm_links[arm_index][-1].local_to_world((self.params.link.length_m, 0.0))
        return (tip.x, tip.y)

    def _contacts(self) -> tuple[tuple[bool, ...], tuple[tuple[bool, ...], ...]]:
        effector = [False] * len(self.params.arms)
        links = [[False] * arm.modules for arm in self.params.arms]

        def visit(arbiter: pymunk.Arbiter) -> None:
            if not arbiter.contact_point_set.points:
                return
            for shape in arbiter.shapes:
                owner = self._shape_owner.get(shape)
                if owner is None:
                    continue
                arm_index, link_index, is_effector = owner
                if is_effector:
                    effector[arm_index] = True
                else:
                    links[arm_index][link_index] = True

        self.object_body.each_arbiter(visit)
        return tuple(effector), tuple(tuple(row) for row in links)

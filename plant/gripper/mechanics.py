"""The scrollic gripper's mechanism in pymunk, coupled to its three DC torque motors.

Plane and gravity. The simulated plane cuts across the roller axes: x across the jaw, y away
from the palm (palm surface at y = 0, the opening toward +y). The plane is horizontal: the
object lies on a table, gravity is normal to the plane and only loads the object on the table,
whose friction (planar Coulomb, mu_table m g, and the matching spin friction) is a pair of
bounded velocity constraints to the static body.

Bodies and joints.
- Two fingers, dynamic, no rotation, each on a prismatic groove along x whose ends are the
  mechanical stops (full opening, closed clearance). The rack and pinion drive them in
  opposition: a virtual lever pivoted on the centre line (vertical, no shapes) with its two ends
  sliding in vertical grooves of the fingers keeps x_left = -x_right exactly. Each finger's mass
  carries half the reflected squeeze-motor inertia, J / (2 r^2).
- Four rollers (discs), dynamic, pinned at their centres on their finger. A gear joint of ratio
  -1 ties the upper roller to the lower one (unity spur gear: equal speed, opposite direction).
  The lower roller carries the roller-motor rotor inertia.
- The palm: a static wall along y = 0 between the fingers. The object: one dynamic body.

Motor coupling ("torque in, speed out"). Two rates: the motors' currents advance at every plant
step (dt, the drives' current-loop rate); pymunk steps once `solver_period_s` has passed, over
the N plant steps since its last step, h = N dt (the mechanism's modes are far slower than the
current's L/R; with dt >= solver_period_s, N = 1).
At each plant step, for each motor:
1. its speed w is the one of the last pymunk step (squeeze: mean closing speed / r);
   with its amplifier's bridge off the terminals float (DcMotor.couple_open);
2. its step-averaged electromagnetic torque with w held, tau = a - c_e w
   (DcMotor.averaged_torque), is summed, and the current advances exactly over dt with w held
   (DcMotor.couple does both in one call).
At each pymunk step:
3. each motor's mean torque over the N plant steps, mean(a) - mean(c_e) w, plus viscous friction
   b gives the affine drive J_eff dw/dt = a - c w, which is integrated exactly over h:
       dw = (a / c - w) (1 - exp(-c h / J_eff)),   applied as the constant torque J_eff dw / h
   (as a force tau / (2 r) on each finger for the squeeze motor, a torque on the lower roller
   for a roller motor). Back-EMF damping is therefore unconditionally stable;
4. Coulomb friction (stiction) of each motor is a bounded zero-velocity constraint inside the
   pymunk solver (SimpleMotor for a roller pair, pivot joints with max_bias 0 for the fingers),
   so it holds exactly at standstill and never chatters;
5. pymunk steps: contact and constraint impulses from the object backdrive the bodies, and so
   the motors; each motor's speed and angle are then set from its bodies.

Sign conventions (motor angles; these are what the sensors see):
- squeeze: positive angle / speed / voltage closes the gripper (the rollers move toward x = 0).
- roller (each finger): positive = inward, the upper roller's surface at its contact side moves
  toward the palm (-y). Left finger inward: upper roller clockwise, lower counter-clockwise;
  right finger inward: upper counter-clockwise, lower clockwise (seen with +x right, +y up).
  Because the two rollers of a finger counter-rotate, the lower roller's contact surface moves
  away from the palm when the upper one moves toward it: an object reached only by the upper
  roller tips (mostly outside) is drawn in; one touching both rollers of a finger is held
  between opposing drives (the pair stalls: the "no rotation" state of a firm grasp).
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

import math
from typing import Final

import pymunk

from canbench.plant.gripper.body_batch import BodyBatch
from canbench.plant.gripper.config import GripperConfig
from canbench.plant.gripper.objects import ObjectSpec
from canbench.plant.motors import DcMotor

GRIPPER_GROUP: Final = 1  # shapes of one group never collide with each other in pymunk
#: math.expm1 as a C constant: compiled, `math.expm1` is a module attribute lookup per call
_expm1: Final = math.expm1


class ContactFlags:
    """Ground truth: which gripper surface touches the object after the last step."""

    def __init__(
        self,
        left_upper: bool = False,
        left_lower: bool = False,
        right_upper: bool = False,
        right_lower: bool = False,
        palm: bool = False,
    ) -> None:
        self.left_upper = left_upper
        self.left_lower = left_lower
        self.right_upper = right_upper
        self.right_lower = right_lower
        self.palm = palm


class _RollerPair:
    def __init__(
        self, lower: pymunk.Body, upper: pymunk.Body, inward_sign: float, inertia_kg_m2: float
    ) -> None:
        self.lower = lower
        self.upper = upper
        self.inward_sign = inward_sign  # lower-roller pymunk angle = inward_sign * motor angle
        self.inertia_kg_m2 = inertia_kg_m2


def _drive_torque_nm(a: float, c: float, speed: float, inertia: float, h: float) -> float:
    """Constant torque that reproduces J dw/dt = a - c w integrated exactly over h."""
    x = c * h / inertia
    if x < 1e-12:
        return a - c * speed
    return inertia * (a / c - speed) * -_expm1(-x) / h


class GripperMechanics:
    """pymunk world of the gripper plus its three motors; `step(dt_s, volts...)` advances both."""

    def __init__(self, config: GripperConfig, obj: ObjectSpec | None) -> None:
        self.config = config
        g, solver = config.geometry, config.solver
        self.squeeze_motor = DcMotor(config.squeeze_motor)
        self.left_motor = DcMotor(config.roller_motor)
        self.right_motor = DcMotor(config.roller_motor)
        self.space = space = pymunk.Space()
        space.iterations = solver.iterations
        space.collision_slop = solver.collision_slop_m
        space.gravity = (0.0, 0.0)
        # a sum of plant steps that should make one period may round just below it
        self._solver_due_s = solver.solver_period_s * (1.0 - 1e-9)
        # sums of (a, c_e) of squeeze, left, right over the motor steps since the last pymunk step
        self._drive_sums = [0.0] * 6
        self._motor_steps = 0
        self._unsolved_s = 0.0
        self.solver_steps = 0  # pymunk steps so far
        self._pinion_m = g.pinion_radius_m
        self._x_open_m = g.finger_x_m(g.full_opening_m)
        self._shape_names: dict[pymunk.Shape, str] = {}

        finger_y = 0.5 * (g.lower_roller_height_m + g.upper_roller_height_m)
        reflected_kg = config.squeeze_motor.rotor_inertia_kg_m2 / (2.0 * g.pinion_radius_m**2)
        self._finger_mass_kg = g.finger_mass_kg + reflected_kg
        self.left_finger = self._add_finger(-1.0, finger_y)
        self.right_finger = self._add_finger(+1.0, finger_y)
        self._add_lever(finger_y)
        lever_kg = solver.lever_inertia_kg_m2 / solver.lever_length_m**2
        self._squeeze_inertia = 2.0 * (self._finger_mass_kg + lever_kg) * g.pinion_radius_m**2
        self.left_rollers = self._add_rollers(self.left_finger, -1.0, "left")
        self.right_rollers = self._add_rollers(self.right_finger, +1.0, "right")
        self._add_palm()
        self.object_body = self._add_object(obj) if obj is not None else None
        self._two_r = 2.0 * self._pinion_m
        # each motor's amplifier bridge: on (drives the terminal volts) or off (the terminals
        # float, DcMotor.couple_open); on until a drive's enable line says otherwise
        self._clamp_v = config.amplifier.freewheel_clamp_v
        self.squeeze_bridge_on = True
        self.left_bridge_on = True
        self.right_bridge_on = True
        self._squeeze_b = config.squeeze_motor.viscous_friction_nm_s_rad
        self._roller_b = config.roller_motor.viscous_friction_nm_s_rad
        # by index: 0, 1 the fingers, 2, 3 the lower rollers (the bodies the motors drive),
        # 4 the object if there is one (its pose read with the others, for the ground truth)
        bodies = [
            self.left_finger,
            self.right_finger,
            self.left_rollers.lower,
            self.right_rollers.lower,
        ]
        if self.object_body is not None:
            bodies.append(self.object_body)
        self._batch = BodyBatch(self.space, bodies)
        # (motor, batch body, sign, inertia, index of its sums)
        self._roller_drives = (
            (self.left_motor, 2, self.left_rollers.inward_sign, self.left_rollers.inertia_kg_m2, 2),
            (
                self.right_motor,
                3,
                self.right_rollers.inward_sign,
                self.right_rollers.inertia_kg_m2,
                4,
            ),
        )

    # -- construction ----------------------------------------------------------------------------
    def _add_finger(self, side: float, finger_y: float) -> pymunk.Body:
        g, m = self.config.geometry, self.config.squeeze_motor
        body = pymunk.Body(self._finger_mass_kg, math.inf)
        body.position = (side * self._x_open_m, finger_y)
        x_closed = g.finger_x_m(g.closed_clearance_m)
        groove = pymunk.GrooveJoint(
            self.space.static_body,
            body,
            (side * x_closed, finger_y),
            (side * self._x_open_m, finger_y),
            (0.0, 0.0),
        )
        # Coulomb friction of the squeeze motor, shared by the two racks: F_c = tau_c / (2 r)
        friction = pymunk.PivotJoint(self.space.static_body, body, (0.0, 0.0), (0.0, 0.0))
        friction.max_bias = 0.0
        friction.max_force = m.coulomb_friction_nm / (2.0 * g.pinion_radius_m)
        self.space.add(body, groove, friction)
        return body

    def _add_lever(self, finger_y: float) -> None:
        # Lever pivoted at (0, finger_y), ends at +-L along its axis: rotated by phi its top end
        # sits at x = -L sin(phi), its bottom end at x = +L sin(phi): the fingers mirror.
        solver = self.config.solver
        length = solver.lever_length_m
        lever = pymunk.Body(0.05, solver.lever_inertia_kg_m2)
        lever.position = (0.0, finger_y)
        phi0 = math.asin(self._x_open_m / length)
        lever.angle = phi0
        pivot = pymunk.PivotJoint(self.space.static_body, lever, (0.0, finger_y), (0.0, 0.0))
        lo = length * math.cos(math.asin(min(1.0, 1.2 * self._x_open_m / length))) - 0.01
        top = pymunk.GrooveJoint(
            self.left_finger, lever, (0.0, lo), (0.0, length + 0.01), (0.0, length)
        )
        bottom = pymunk.GrooveJoint(
            self.right_finger, lever, (0.0, -length - 0.01), (0.0, -lo), (0.0, -length)
        )
        self.space.add(lever, pivot, top, bottom)

    def _add_rollers(self, finger: pymunk.Body, side: float, name: str) -> _RollerPair:
        g, c, m = self.config.geometry, self.config.contact, self.config.roller_motor
        radius = g.roller_radius_m
        roller_inertia = 0.5 * g.roller_mass_kg * radius**2
        bodies = []
        for height, rotor in (
            (g.lower_roller_height_m, m.rotor_inertia_kg_m2),
            (g.upper_roller_height_m, 0.0),
        ):
            body = pymunk.Body(g.roller_mass_kg, roller_inertia + rotor)
            body.position = (finger.position.x, height)
            shape = pymunk.Circle(body, radius)
            shape.friction = c.roller_friction
            shape.filter = pymunk.ShapeFilter(group=GRIPPER_GROUP)
            pin = pymunk.PivotJoint(finger, body, body.position)
            self.space.add(body, shape, pin)
            bodies.append(body)
        lower, upper = bodies
        self._shape_names[next(iter(lower.shapes))] = f"{name}_lower"
        self._shape_names[next(iter(upper.shapes))] = f"{name}_upper"
        gear = pymunk.GearJoint(lower, upper, 0.0, -1.0)
        friction = pymunk.SimpleMotor(finger, lower, 0.0)
        friction.max_force = m.coulomb_friction_nm
        self.space.add(gear, friction)
        # left finger inward: lower roller counter-clockwise (+); right: clockwise (-)
        return _RollerPair(lower, upper, -side, 2.0 * roller_inertia + m.rotor_inertia_kg_m2)

    def _add_palm(self) -> None:
        g, c = self.config.geometry, self.config.contact
        half = self._x_open_m + g.roller_radius_m
        thickness = 0.002
        palm = pymunk.Segment(
            self.space.static_body, (-half, -thickness), (half, -thickness), thickness
        )
        palm.friction = c.palm_friction
        palm.filter = pymunk.ShapeFilter(group=GRIPPER_GROUP)
        self.space.add(palm)
        self._shape_names[palm] = "palm"

    def _add_object(self, obj: ObjectSpec) -> pymunk.Body:
        c = self.config.contact
        radius_m = obj.radius_m
        if radius_m is not None:  # a sphere
            moment = pymunk.moment_for_circle(obj.mass_kg, 0.0, radius_m)
            body = pymunk.Body(obj.mass_kg, moment)
            shape: pymunk.Shape = pymunk.Circle(body, radius_m)
        else:
            vertices = obj.polygon_m()
            body = pymunk.Body(obj.mass_kg, pymunk.moment_for_poly(obj.mass_kg, vertices))
            shape = pymunk.Poly(body, vertices)
        body.position = (obj.x_m, obj.y_m)
        body.angle = obj.angle_rad
        shape.friction = obj.friction
        # table friction: planar Coulomb mu m g on the centre, spin friction (2/3) mu m g R
        normal_n = obj.mass_kg * c.gravity_m_s2
        slide = pymunk.PivotJoint(self.space.static_body, body, (0.0, 0.0), (0.0, 0.0))
        slide.max_bias = 0.0
        slide.max_force = c.table_friction_coefficient * normal_n
        spin = pymunk.SimpleMotor(self.space.static_body, body, 0.0)
        spin.max_force = c.table_friction_coefficient * normal_n * obj.bounding_radius_m() * 2 / 3
        self.space.add(body, shape, slide, spin)
        return body

    # -- stepping --------------------------------------------------------------------------------
    def step(self, dt_s: float, squeeze_v: float, left_v: float, right_v: float) -> None:
        """Advance the motors' currents by dt_s, and pymunk over the time since its last step
        once that reaches the solver period."""
        squeeze, left, right = self.squeeze_motor, self.left_motor, self.right_motor
        # 1.-2.: the speeds of the last pymunk step held
        clamp_v = self._clamp_v
        w = squeeze.state.speed_rad_s
        if self.squeeze_bridge_on:
            a, c_e = squeeze.couple(squeeze_v, w, dt_s)
        else:
            a, c_e = squeeze.couple_open(clamp_v, w, dt_s)
        sums = self._drive_sums
        sums[0] += a
        sums[1] += c_e
        w = left.state.speed_rad_s
        if self.left_bridge_on:
            a, c_e = left.couple(left_v, w, dt_s)
        else:
            a, c_e = left.couple_open(clamp_v, w, dt_s)
        sums[2] += a
        sums[3] += c_e
        w = right.state.speed_rad_s
        if self.right_bridge_on:
            a, c_e = right.couple(right_v, w, dt_s)
        else:
            a, c_e = right.couple_open(clamp_v, w, dt_s)
        sums[4] += a
        sums[5] += c_e
        self._motor_steps += 1
        self._unsolved_s += dt_s
        if self._unsolved_s >= self._solver_due_s:
            self._solver_step()

    def _solver_step(self) -> None:
        """Steps 3.-5. over the motor steps since the last pymunk step: each motor drives with
        the mean of their step-averaged torques, tau = mean(a) - mean(c_e) w."""
        batch, two_r, sums = self._batch, self._two_r, self._drive_sums
        n, h = self._motor_steps, self._unsolved_s
        w = self.squeeze_motor.state.speed_rad_s
        c = sums[1] / n + self._squeeze_b
        force = _drive_torque_nm(sums[0] / n, c, w, self._squeeze_inertia, h) / two_r
        batch.set_force_x(0, force)
        batch.set_force_x(1, -force)
        for motor, body, sign, inertia, a_sum in self._roller_drives:
            c = sums[a_sum + 1] / n + self._roller_b
            w = motor.state.speed_rad_s
            batch.set_torque(body, sign * _drive_torque_nm(sums[a_sum] / n, c, w, inertia, h))
        batch.write_forces()
        # 5. pymunk, then the mechanism back into the motors
        batch.step(h)
        self.solver_steps += 1
        batch.read()
        x_open = self._x_open_m
        self.squeeze_motor.set_mechanical_state(
            (batch.velocity_x(0) - batch.velocity_x(1)) / two_r,
            (x_open - batch.position_x(1) + x_open + batch.position_x(0)) / two_r,
        )
        for motor, body, sign, _, _ in self._roller_drives:
            motor.set_mechanical_state(
                sign * batch.angular_velocity(body), sign * batch.angle(body)
            )
        self._drive_sums = [0.0] * 6
        self._motor_steps = 0
        self._unsolved_s = 0.0

    # -- ground truth ----------------------------------------------------------------------------
    def opening_width_m(self) -> float:
        """Gap between the roller surfaces."""
        batch = self._batch
        return batch.position_x(1) - batch.position_x(0) - self.config.geometry.roller_diameter_m

    def object_pose(self) -> tuple[float, float, float] | None:
        """(x_m, y_m, angle_rad) of the object, None without one."""
        if self.object_body is None:
            return None
        batch = self._batch
        return batch.position_x(4), batch.position_y(4), batch.angle(4)

    def contact_flags(self) -> ContactFlags:
        touching: set[str] = set()
        if self.object_body is not None:

            def collect(arbiter: pymunk.Arbiter) -> None:
                if arbiter.contact_point_set.points:
                    for shape in arbiter.shapes:
                        name = self._shape_names.get(shape)
                        if name is not None:
                            touching.add(name)

            self.object_body.each_arbiter(collect)
        return ContactFlags(**{name: True for name in touching})

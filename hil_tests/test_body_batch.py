"""BodyBatch: batched reads and writes agree with pymunk's own body properties."""

import pymunk
import pytest

from canbench.plant.gripper.body_batch import BodyBatch


def _space() -> tuple[pymunk.Space, list[pymunk.Body]]:
    space = pymunk.Space()
    bodies = []
    for n in range(3):
        body = pymunk.Body(1.0 + n, 0.5 + n)
        body.position = (0.1 * n, -0.2 * n)
        body.angle = 0.3 * n
        body.velocity = (1.0 + n, 2.0)
        body.angular_velocity = -0.7 * n
        space.add(body, pymunk.Circle(body, 0.05))
        bodies.append(body)
    wall = pymunk.Segment(space.static_body, (-1, -1), (1, -1), 0.01)
    space.add(wall)
    return space, bodies


def test_reads_match_the_body_properties_in_any_order():
    space, bodies = _space()
    batch = BodyBatch(space, [bodies[2], bodies[0]])
    for index, body in ((0, bodies[2]), (1, bodies[0])):
        assert batch.position_x(index) == body.position.x
        assert batch.angle(index) == body.angle
        assert batch.velocity_x(index) == body.velocity.x
        assert batch.angular_velocity(index) == body.angular_velocity


def test_written_forces_act_like_setting_them_on_the_bodies():
    space, bodies = _space()
    reference, reference_bodies = _space()
    batch = BodyBatch(space, bodies[:2])
    batch.set_force_x(0, 3.0)
    batch.set_torque(1, -0.25)
    batch.write_forces()
    reference_bodies[0].force = (3.0, 0.0)
    reference_bodies[1].torque = -0.25
    for s in (space, reference):
        s.step(0.01)
    batch.read()
    for index in (0, 1):
        assert batch.velocity_x(index) == reference_bodies[index].velocity.x
        assert batch.angular_velocity(index) == reference_bodies[index].angular_velocity
    assert bodies[2].velocity == reference_bodies[2].velocity  # untouched bodies stay so


def test_a_body_outside_the_space_is_refused():
    space, _ = _space()
    with pytest.raises(ValueError, match="in the space"):
        BodyBatch(space, [pymunk.Body(1.0, 1.0)])


def test_adding_a_body_after_construction_is_refused_not_overrun():
    space, bodies = _space()
    batch = BodyBatch(space, bodies)
    extra = pymunk.Body(1.0, 1.0)
    space.add(extra, pymunk.Circle(extra, 0.05))
    with pytest.raises(RuntimeError, match="added to or removed"):
        batch.read()


def test_the_batchs_step_is_pymunks_step():
    """The bare chipmunk step (pymunk internals) gives exactly what `Space.step` gives."""
    space, bodies = _space()
    reference, reference_bodies = _space()
    batch = BodyBatch(space, bodies)
    for _ in range(50):
        batch.step(0.002)
        reference.step(0.002)
    for body, twin in zip(bodies, reference_bodies, strict=True):
        assert body.position == twin.position and body.angle == twin.angle
        assert body.velocity == twin.velocity

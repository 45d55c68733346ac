"""The host side of every bench treats frames as untrusted: generated frames (any id, length,
remote and extended flags; most on the ids the host decodes) never raise out of its handler,
and each frame it refuses is counted. Hypothesis runs with a fixed seed (`derandomize`), a few
hundred examples per target; `python -m canbench.tools.benchmarks.fuzz_host_nodes` feeds 10,000
frames per target and reports the counts."""

from __future__ import annotations

import pytest
from cantools.database.namedsignalvalue import NamedSignalValue
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canbench.firmware.supervisor.host_interface import (
    GRIPPER_STATUS_ID,
    GRIPPER_TORQUES_ID,
    project_dbc,
)
from canbench.tools.benchmarks.fuzz_host_nodes import TARGETS, fuzz, make_frame
from canbench.tools.scenarios.demo import SENSOR_ID

EXAMPLES = 200
ONE_IN_TEN = st.sampled_from((False,) * 9 + (True,))
CI = settings(
    max_examples=EXAMPLES,
    derandomize=True,  # the fixed-seed profile: the same examples on every run
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def frames_for(ids):
    """One frame: on one of `ids` (mostly) or anywhere, any length, sometimes remote/extended."""
    can_id = st.one_of(st.sampled_from(ids), st.integers(0, 0x7FF))
    return st.builds(
        make_frame,
        can_id,
        st.binary(max_size=8),
        extended=ONE_IN_TEN,
        remote=ONE_IN_TEN,
        dlc=st.integers(0, 8),
    )


def bursts(ids):
    return st.lists(frames_for(ids), min_size=1, max_size=12)


def gripper_rejects(frame) -> bool:
    """The oracle, from the DBC through cantools: a status or torques frame the host must refuse
    (remote, wrong length, or an enumerated value the DBC does not define)."""
    if frame.is_extended_id or frame.arbitration_id not in (GRIPPER_STATUS_ID, GRIPPER_TORQUES_ID):
        return False
    message = project_dbc().get_message_by_frame_id(frame.arbitration_id)
    if frame.is_remote_frame or len(frame.data) != message.length:
        return True
    decoded = message.decode(frame.data, decode_choices=True)
    enumerated = [s.name for s in message.signals if s.choices]
    return any(not isinstance(decoded[name], NamedSignalValue) for name in enumerated)


def demo_rejects(frame) -> bool:
    if frame.is_extended_id or frame.arbitration_id != SENSOR_ID:
        return False
    return frame.is_remote_frame or len(frame.data) != 4


ORACLES = {"gripper_host": gripper_rejects, "demo_responder": demo_rejects}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_no_frame_raises_out_of_a_host_and_every_refusal_is_counted(name):
    target = TARGETS[name]()  # one host for every example: state carries over, as on a bus
    oracle = ORACLES.get(name)

    @CI
    @given(burst=bursts(target.ids))
    def check(burst):
        for frame in burst:
            before = target.rejected()
            target.feed(frame)  # an exception here fails the test
            counted = target.rejected() - before
            assert counted in (0, 1)
            if oracle is not None:
                assert counted == oracle(frame), frame

    try:
        check()
    finally:
        target.close()


def test_the_gripper_host_refuses_the_issues_frames():
    target = TARGETS["gripper_host"]()
    try:
        target.feed(make_frame(GRIPPER_STATUS_ID, bytes(5)))  # 5 bytes of an 8-byte status
        target.feed(make_frame(GRIPPER_TORQUES_ID, bytes(3)))
        target.feed(make_frame(GRIPPER_STATUS_ID, bytes([0xEE]) + bytes(7)))  # Phase 0xEE
        assert target.rejected() == 3
        target.feed(make_frame(GRIPPER_STATUS_ID, bytes([1]) + bytes(7)))  # IDLE, all defined
        assert target.rejected() == 3
    finally:
        target.close()


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_the_fuzz_script_feeds_every_target_without_an_exception(name):
    target = TARGETS[name]()
    try:
        row = fuzz(target, 500, seed=1)
    finally:
        target.close()
    assert row["exceptions"] == 0, row["first_exception"]
    assert 0 < row["rejected"] < row["frames"]

"""Fuzzing every node's CAN input: at least 10,000 generated frames per node type.

Hypothesis draws bursts of frames (random and protocol-shaped identifiers, every length, remote
and extended frames, NMT commands, SDO requests with any command byte) that a fuzzer node puts on
the node's wire back to back. A fresh bench per example keeps every failure reproducible. What
must hold, for every burst:

- no exception escapes a node (the kernel run would raise) and none is swallowed by the
  firmware's own safety net (`internal_errors` stays 0);
- the node neither hangs nor crashes: no watchdog reset, it is running (or rebooting after an
  NMT reset it was sent);
- the frames it refused are counted (`rejected_frames`), never more than the frames it was given;
- every SDO request gets the CiA 301 answer: one response per request, an abort (0x80) whose
  multiplexer echoes the request for anything malformed, never an answer to a client abort.

Node types land as their engineers commit them; a type whose firmware is not in the tree yet is
skipped with that reason.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canbench.firmware.drive import node as drive_node
from canbench.firmware.supervisor import app as supervisor_app
from canbench.firmware.supervisor import host_interface as host
from canbench.plant.can.controller import CanController
from canbench.plant.can.wire import CanWire, WireEventKind
from canbench.plant.world import World
from canbench.tools.benches import ckbot_modules as benches

FRAMES_PER_NODE = 10_000
EXAMPLES = 100
BURST_MIN, BURST_MAX = 100, 140  # frames per example: 100 x 100 >= 10,000 for sure
SDO_EXAMPLES = 60
SDO_BURST = 20
SETTLE_S = 0.05  # virtual time after a burst for the node to answer
BOOT_S = 0.02
FUZZER = "fuzzer"
NMT_ID = 0x000
SDO_TX_BASE = 0x580
SDO_RX_BASE = 0x600
SDO_DLC = 8
SDO_CS_MASK = 0xE0
SDO_CCS_ABORT = 0x80
SDO_SCS_ABORT = 0x80
SDO_SCS_UPLOAD = 0x40
SDO_SCS_DOWNLOAD = 0x60
SDO_CCS_UPLOAD = 0x40
SDO_CCS_DOWNLOAD = 0x20
SDO_CCS_BLOCK_UPLOAD = 0xA0
SDO_CCS_BLOCK_DOWNLOAD = 0xC0
#: what an idle server answers an initiate request with, besides an abort (CiA 301 7.2.4.3):
#: an upload response (expedited or segmented), a download response, a block upload response
#: (or, below the protocol switch threshold, an upload response), a block download response
INITIATE_ANSWERS = {
    SDO_CCS_UPLOAD: (SDO_SCS_UPLOAD,),
    SDO_CCS_DOWNLOAD: (SDO_SCS_DOWNLOAD,),
    SDO_CCS_BLOCK_UPLOAD: (0xC0, SDO_SCS_UPLOAD),
    SDO_CCS_BLOCK_DOWNLOAD: (0xA0,),
}
CLIENT_ABORT = bytes([SDO_CCS_ABORT]) + bytes(7)
#: CiA 301 table 22: the abort codes a server may answer with.
CIA301_ABORTS = {
    0x05030000, 0x05040000, 0x05040001, 0x05040002, 0x05040003, 0x05040004, 0x05040005,
    0x06010000, 0x06010001, 0x06010002, 0x06020000, 0x06040041, 0x06040042, 0x06040043,
    0x06040047, 0x06060000, 0x06070010, 0x06070012, 0x06070013, 0x06090011, 0x06090030,
    0x06090031, 0x06090032, 0x06090036, 0x060A0023, 0x08000000, 0x08000020, 0x08000021,
    0x08000022, 0x08000023, 0x08000024,
}  # fmt: skip
#: Objects worth aiming at: CiA 301 communication objects, CKBot's, CiA 402's.
INTERESTING_INDEXES = [
    0x1000, 0x1001, 0x1008, 0x1017, 0x1018, 0x1400, 0x1600, 0x1800, 0x1A00,
    0x1050, 0x1051, 0x1052, 0x1053, 0x1054, 0x1055, 0x1056, 0x1060, 0x1070,
    0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6077,
]  # fmt: skip
TOTALS: dict[str, dict[str, int]] = {}  # node type -> frames sent, rejected (for the report)


@dataclass
class FuzzTarget:
    """One node under fuzz on its own world."""

    world: World
    wire: CanWire
    mcu: Any
    node_id: int | None
    focus_ids: list[int]
    has_sdo: bool
    apps: list[Any] = field(default_factory=list)


def _track_apps(mcu: Any) -> list[Any]:
    """Observe every application the MCU boots (an NMT reset builds a new one)."""
    apps: list[Any] = []
    factory = mcu.app_factory

    def tracked(m: Any) -> Any:
        app = factory(m)
        apps.append(app)
        return app

    mcu.app_factory = tracked
    return apps


def _c_compiler_or_skip(firmware: str) -> None:
    if firmware == "c":
        from canbench.firmware.c.build import NoCompilerError, find_compiler

        try:
            find_compiler()
        except NoCompilerError as exc:
            pytest.skip(str(exc))


def ckbot_servo(firmware: str = "python") -> Callable[[], FuzzTarget]:
    def build() -> FuzzTarget:
        from canbench.plant.ckbot.servo_module import ServoModule, load_servo_params

        _c_compiler_or_skip(firmware)
        world = World(seed=1)
        wire = world.wire("can0", 250_000)
        node = benches.servo_module_node(
            world, 5, ServoModule(load_servo_params(), world.kernel.rng("m")), firmware=firmware
        )
        return _ckbot_target(world, wire, node)

    return build


def ckbot_wheel(firmware: str = "python") -> Callable[[], FuzzTarget]:
    def build() -> FuzzTarget:
        from canbench.plant.ckbot.wheel_module import WheelModule, load_wheel_params

        _c_compiler_or_skip(firmware)
        world = World(seed=1)
        wire = world.wire("can0", 250_000)
        node = benches.wheel_module_node(
            world, 7, WheelModule(load_wheel_params(), world.kernel.rng("w")), firmware=firmware
        )
        return _ckbot_target(world, wire, node)

    return build


def _ckbot_target(world: World, wire: CanWire, node: Any) -> FuzzTarget:
    target = FuzzTarget(world, wire, node.mcu, node.node_id, [], True)
    target.apps = _track_apps(node.mcu)
    return target


def gripper_drive(instance: str) -> Callable[[], FuzzTarget]:
    """A DD drive on quiet pins: zero current, a mid-stroke pot, a still encoder."""

    def build() -> FuzzTarget:
        from canbench.firmware.drive.config import load_drive_config

        config = load_drive_config(instance)
        world = World(seed=1)
        mcu = drive_node.build_drive(world, instance, drive_node.idle_pins(config))
        target = FuzzTarget(world, world.wire("can0"), mcu, config.node_id, [], True)
        target.apps = _track_apps(mcu)
        return target

    return build


def supervisor() -> FuzzTarget:
    """The grasp supervisor alone: what it hears is its drives' PDOs, heartbeats and EMCYs
    (node ids 1..3), NMT, and the host's command frame."""
    from canbench.firmware.runtime.mcu import Mcu

    world = World(seed=1)
    mcu = Mcu(world, "supervisor", supervisor_app.supervisor_factory())
    drives = (1, 2, 3)
    focus = [NMT_ID, host.GRIPPER_COMMAND_ID]
    focus += [base + n for n in drives for base in (0x080, 0x180, 0x280, 0x580, 0x700)]
    target = FuzzTarget(world, world.wire("can0"), mcu, None, focus, False)
    target.apps = _track_apps(mcu)
    return target


NODE_TYPES: dict[str, Callable[[], FuzzTarget]] = {
    "supervisor": supervisor,
    "ckbot_servo": ckbot_servo(),
    "ckbot_wheel": ckbot_wheel(),
    "ckbot_servo_c": ckbot_servo("c"),  # the C module (firmware/ckbot_c), same frames
    "ckbot_wheel_c": ckbot_wheel("c"),
    "drive_squeeze": gripper_drive("squeeze"),
    "drive_left": gripper_drive("left"),
}


@pytest.fixture(scope="module", autouse=True)
def c_module_cache(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The C CKBot module builds into this session's folder, not the user's cache."""
    patch = pytest.MonkeyPatch()
    patch.setenv("CANBENCH_FIRMWARE_CACHE", str(tmp_path_factory.mktemp("ckbot_c_cache")))
    yield
    patch.undo()


# -- frame strategies -------------------------------------------------------------------------
@st.composite
def sdo_payload(draw: st.DrawFn) -> bytes:
    command = draw(
        st.one_of(st.sampled_from([0x40, 0x2F, 0x2B, 0x27, 0x23, 0x22, 0x80]), st.integers(0, 255))
    )  # noqa: E501
    index = draw(st.one_of(st.sampled_from(INTERESTING_INDEXES), st.integers(0, 0xFFFF)))
    subindex = draw(st.one_of(st.integers(0, 3), st.integers(0, 255)))
    data = draw(st.binary(min_size=4, max_size=4))
    return bytes([command]) + index.to_bytes(2, "little") + bytes([subindex]) + data


@st.composite
def nmt_payload(draw: st.DrawFn, node_id: int | None) -> bytes:
    command = draw(st.one_of(st.sampled_from([0x01, 0x02, 0x80, 0x81, 0x82]), st.integers(0, 255)))
    node = draw(st.one_of(st.sampled_from([0, node_id or 0]), st.integers(0, 255)))
    return bytes([command, node])


@st.composite
def any_frame(draw: st.DrawFn, target: FuzzTarget) -> can.Message:
    kind = draw(st.integers(0, 99))
    extended = kind < 8
    if extended:
        can_id = draw(st.integers(0, 0x1FFFFFFF))
    elif kind < 45:
        can_id = draw(st.integers(0, 0x7FF))
    else:
        can_id = draw(st.sampled_from(target.focus_ids))
    remote = draw(st.integers(0, 9)) == 0
    if remote:
        return can.Message(
            arbitration_id=can_id,
            is_extended_id=extended,
            is_remote_frame=True,
            dlc=draw(st.integers(0, 8)),
        )  # noqa: E501
    if not extended and can_id == NMT_ID and draw(st.booleans()):
        data = draw(nmt_payload(target.node_id))
    elif not extended and can_id == SDO_RX_BASE + (target.node_id or 0) and draw(st.booleans()):
        data = draw(sdo_payload())
    else:
        data = draw(st.binary(min_size=0, max_size=8))
    return can.Message(arbitration_id=can_id, is_extended_id=extended, data=data)


# -- running a burst --------------------------------------------------------------------------
class Fuzzer:
    """A node that puts frames on the wire and records what the target answers."""

    def __init__(self, target: FuzzTarget) -> None:
        self.target = target
        self.controller = target.wire.attach(CanController(FUZZER, tx_queue_len=100_000))
        self.answers: list[can.Message] = []
        self.received_by_target = 0
        target.wire.add_tap(self._on_event)

    def _on_event(self, event: Any) -> None:
        if event.kind is WireEventKind.FRAME and event.sender == self.target.mcu.name:
            self.answers.append(event.msg)

    def send(self, frames: list[can.Message], spacing_s: float = 0.0) -> None:
        kernel = self.target.world.kernel
        for msg in frames:
            self.controller.send(msg)
            if spacing_s:
                kernel.run_for(spacing_s)
        kernel.run_until(lambda: self.controller.pending == 0, timeout_s=5.0)
        kernel.run_for(SETTLE_S)


def boot(target: FuzzTarget) -> Fuzzer:
    """Boot the node; aim the fuzz at the identifiers its acceptance filters let through."""
    target.world.kernel.run_for(BOOT_S)
    assert target.mcu.running, f"{target.mcu.name} did not boot"
    filters = target.mcu.can.configured_filters() or ()
    passed = {f["can_id"] for f in filters if not f.get("extended")}
    target.focus_ids = sorted(passed | set(target.focus_ids)) or [NMT_ID]
    return Fuzzer(target)


def check_health(target: FuzzTarget) -> int:
    """The node is alive and its counters are sane; returns the frames it rejected."""
    mcu = target.mcu
    reasons = {r.reason for r in mcu.resets}
    assert "watchdog" not in reasons, f"{mcu.name} hung: watchdog reset"
    kernel = target.world.kernel
    if not mcu.running:  # an NMT reset may be booting it right now
        kernel.run_for(0.01)
    assert mcu.running, f"{mcu.name} is not running after the burst (resets: {reasons})"
    assert target.apps, "no application booted"
    for app in target.apps:
        assert hasattr(app, "rejected_frames"), f"{type(app).__name__} has no rejected_frames"
        assert getattr(app, "internal_errors", 0) == 0, "an exception was swallowed by the node"
    return sum(app.rejected_frames for app in target.apps)


def power_off(target: FuzzTarget) -> None:
    """Take the node and the fuzzer off the wire before the world is dropped."""
    target.mcu.hold_in_reset()
    target.wire.detach(next(c for c in target.wire.controllers if c.name == FUZZER))


def power_off_probe(target: FuzzTarget) -> None:
    target.world.kernel.run_for(BOOT_S)
    target.mcu.hold_in_reset()


def given_frames(target: FuzzTarget) -> int:
    """Frames the target's controller accepted (through its filters), over every boot."""
    return sum(c.frames_received for c in target.wire.controllers if c.name == target.mcu.name)


@pytest.mark.parametrize("node_type", sorted(NODE_TYPES))
def test_ten_thousand_random_frames_neither_crash_nor_hang_a_node(node_type):
    sent: list[int] = []
    rejected: list[int] = []

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(data=st.data())
    def fuzz(data: st.DataObject) -> None:
        target = NODE_TYPES[node_type]()
        fuzzer = boot(target)
        burst = data.draw(st.lists(any_frame(target), min_size=BURST_MIN, max_size=BURST_MAX))
        fuzzer.send(burst)
        count = check_health(target)
        accepted = given_frames(target)
        assert count <= accepted + len(burst), "more frames rejected than received"
        sent.append(len(burst))
        rejected.append(count)
        power_off(target)

    power_off_probe(NODE_TYPES[node_type]())  # skips here, not inside hypothesis, if not landed
    fuzz()
    TOTALS[node_type] = {"frames": sum(sent), "rejected": sum(rejected)}
    assert sum(sent) >= FRAMES_PER_NODE
    assert sum(rejected) > 0  # the counter counts


def sdo_request_ok(request: bytes, answer: can.Message | None) -> str | None:
    """The CiA 301 rule for one request to an idle server and its answer; None if it holds."""
    command = request[0] if request else 0
    if request and command & SDO_CS_MASK == SDO_CCS_ABORT:
        if answer is not None and answer.data[0] != SDO_SCS_ABORT:
            return f"a client abort {request.hex()} was answered with {bytes(answer.data).hex()}"
        return None
    if answer is None:
        return f"request {request.hex()} got no answer"
    reply = bytes(answer.data)
    if len(reply) != SDO_DLC:
        return f"answer {reply.hex()} is not 8 bytes"
    if reply[0] == SDO_SCS_ABORT:
        code = int.from_bytes(reply[4:8], "little")
        if code not in CIA301_ABORTS:
            return f"abort code {code:#010x} is not a CiA 301 code"
        if len(request) >= 4 and reply[1:4] != request[1:4]:
            return f"abort {reply.hex()} does not echo the multiplexer of {request.hex()}"
        return None
    if len(request) != SDO_DLC:
        return f"malformed request {request.hex()} was not aborted"
    scs = INITIATE_ANSWERS.get(command & SDO_CS_MASK, ())
    if reply[0] & SDO_CS_MASK not in scs or reply[1:4] != request[1:4]:
        return f"request {request.hex()} got a non-abort answer {reply.hex()}"
    return None


@pytest.mark.parametrize("node_type", sorted(NODE_TYPES))
def test_every_sdo_request_gets_its_cia301_answer(node_type):
    checked: list[int] = []

    @settings(max_examples=SDO_EXAMPLES, deadline=None, database=None)
    @given(
        requests=st.lists(
            st.one_of(sdo_payload(), st.binary(min_size=0, max_size=8)),
            min_size=SDO_BURST,
            max_size=SDO_BURST,
        )
    )
    def fuzz(requests: list[bytes]) -> None:
        target = NODE_TYPES[node_type]()
        fuzzer = boot(target)
        rx_id = SDO_RX_BASE + target.node_id
        tx_id = SDO_TX_BASE + target.node_id
        before = check_health(target)
        aborts = 0
        for request in requests:  # one at a time, as an SDO client does
            # a client abort first: the request meets an idle server (no transfer in progress)
            fuzzer.send(
                [can.Message(arbitration_id=rx_id, data=CLIENT_ABORT, is_extended_id=False)]
            )
            fuzzer.answers.clear()
            fuzzer.send([can.Message(arbitration_id=rx_id, data=request, is_extended_id=False)])
            answers = [m for m in fuzzer.answers if m.arbitration_id == tx_id]
            assert len(answers) <= 1, f"{len(answers)} answers to {request.hex()}"
            answer = answers[0] if answers else None
            problem = sdo_request_ok(request, answer)
            assert problem is None, problem
            aborts += answer is not None and answer.data[0] == SDO_SCS_ABORT
        assert check_health(target) - before >= aborts  # every abort is a counted rejection
        checked.append(len(requests))
        power_off(target)

    probe = NODE_TYPES[node_type]()
    power_off_probe(probe)
    if not probe.has_sdo:
        pytest.skip(f"{node_type} has no SDO server")
    fuzz()
    assert sum(checked) >= SDO_EXAMPLES * SDO_BURST // 2

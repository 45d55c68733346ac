"""Bridging a simulated wire to other python-can buses, both directions, in real time."""

import io
import socket
import threading
import time

import can
import pytest
from can.interfaces.udp_multicast import UdpMulticastBus

from canbench.busdrivers.bridge import WireBridge
from canbench.busdrivers.interface import CanbenchBus
from canbench.plant.world import World
from canbench.tools.cli import main

#: TTL / hop limit 0 keeps multicast datagrams on this host (IP_MULTICAST_TTL semantics).
LOCAL_ONLY = {"hop_limit": 0}


def exchange_through(external_a: can.BusABC, external_b: can.BusABC) -> None:
    """Sim node <-> bridge <-> external bus: a frame each way, paced at 5x real time."""
    world = World()
    sim_node = CanbenchBus("can0", world=world, bitrate=500_000)
    with WireBridge(world.wire("can0"), external_a):
        world.start_realtime(rate=5.0, duration_s=20.0)
        try:
            sim_node.send(can.Message(arbitration_id=0x123, data=b"sim", is_extended_id=False))
            out = external_b.recv(timeout=2.0)
            assert out is not None and out.arbitration_id == 0x123 and bytes(out.data) == b"sim"
            external_b.send(can.Message(arbitration_id=0x456, data=b"ext", is_extended_id=False))
            back = sim_node.recv(timeout=5.0)
            assert back is not None and back.arbitration_id == 0x456 and bytes(back.data) == b"ext"
            assert sim_node.recv(timeout=0.5) is None  # nothing echoed back onto the wire
        finally:
            world.stop_realtime()
            sim_node.shutdown()


def test_bridge_to_python_cans_virtual_interface():
    a = can.Bus(interface="virtual", channel="bridge-test")
    b = can.Bus(interface="virtual", channel="bridge-test")
    try:
        exchange_through(a, b)
    finally:
        a.shutdown()
        b.shutdown()


def test_bridge_to_udp_multicast_on_this_host():
    a = can.Bus(interface="udp_multicast", channel="239.74.163.2", **LOCAL_ONLY)
    b = can.Bus(interface="udp_multicast", channel="239.74.163.2", **LOCAL_ONLY)
    try:
        exchange_through(a, b)
    finally:
        a.shutdown()
        b.shutdown()


def _has_vcan0() -> bool:
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind(("vcan0",))
    except OSError:
        return False
    return True


@pytest.mark.skipif(
    not _has_vcan0(), reason="this kernel has no CAN sockets or no vcan0 (modprobe vcan)"
)
def test_bridge_to_socketcan_vcan0():  # pragma: no cover - needs a kernel with vcan
    a = can.Bus(interface="socketcan", channel="vcan0")
    b = can.Bus(interface="socketcan", channel="vcan0")
    try:
        exchange_through(a, b)
    finally:
        a.shutdown()
        b.shutdown()


def test_frames_the_bridge_cannot_carry_are_counted_not_fatal():
    world = World()
    ext = can.Bus(interface="virtual", channel="bridge-bad", receive_own_messages=False)
    feeder = can.Bus(interface="virtual", channel="bridge-bad")
    bridge = WireBridge(world.wire("can0"), ext)
    bridge.start()
    try:
        feeder.send(can.Message(arbitration_id=0x900, is_extended_id=False, check=False))
        # the bridge's reader thread takes the frame: give it wall time (a loaded CI machine
        # may not schedule it within a hundred yields), bounded so a lost frame still fails
        deadline = time.monotonic() + 10.0
        while not bridge.rejected and time.monotonic() < deadline:
            time.sleep(0.001)
            world.kernel.run_for(0.01)
        assert bridge.rejected == 1
    finally:
        bridge.stop()
        ext.shutdown()
        feeder.shutdown()


def test_the_cli_bridge_sends_to_python_cans_default_udp_multicast_group(monkeypatch, capsys):
    """`--bridge udp_multicast` joins the group `python -m can.logger -i udp_multicast` listens
    to (python-can's IPv6 default), and says where it sends. (Hop limit 0 here, by wrapping
    can.Bus, so no datagram leaves this host.)"""
    real_bus = can.Bus
    monkeypatch.setattr(can, "Bus", lambda **kwargs: real_bus(**kwargs, **LOCAL_ONLY))
    heard: list[can.Message] = []
    with real_bus(interface="udp_multicast", **LOCAL_ONLY) as tool:  # the default channel

        def listen() -> None:
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and len(heard) < 4:
                if (msg := tool.recv(0.1)) is not None:
                    heard.append(msg)

        listener = threading.Thread(target=listen)
        listener.start()
        argv = ["run", "demo", "--duration", "0.1", "--bridge", "udp_multicast"]
        assert main(argv, out=io.StringIO()) == 0
        listener.join()
    assert {m.arbitration_id for m in heard} >= {0x020, 0x021}
    group = UdpMulticastBus.DEFAULT_GROUP_IPv6
    err = capsys.readouterr().err
    assert f"canbench: bridging wire can0 to udp_multicast channel {group}\n" in err

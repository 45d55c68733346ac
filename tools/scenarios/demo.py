"""The smallest bench: two nodes on the simulated wire, a sensor and a node that answers it.

The sensor broadcasts a counter and a sine sample at `rate_hz`; the responder echoes each
sample back on its own identifier. It exercises the kernel, the wire and the python-can
interface with nothing else attached.
"""

from __future__ import annotations

import math
from typing import Any

from canbench.busdrivers.interface import CanbenchBus
from canbench.plant.can.message import CanFrame
from canbench.plant.can.wire import CanWire
from canbench.tools.host_send import queued
from canbench.tools.scenario import Parameter, Scenario

SENSOR_ID = 0x020  # clear of every CANopen service and CKBot identifier
ECHO_ID = 0x021
SENSOR_DLC = 4  # counter (u16) and sample (i16)


class DemoScenario(Scenario):
    name = "demo"
    description = "two nodes on one wire: a periodic sensor frame and its echo"
    parameters = (
        Parameter("rate_hz", 100.0, "sensor frame rate", minimum=0.1, maximum=5000.0),
        Parameter("bitrate_bps", 500_000, "wire bitrate", minimum=10_000, maximum=1_000_000),
        Parameter(
            "jitter_s", 50e-6, "seeded jitter of the sensor task (from the seed)",
            minimum=0.0, maximum=0.01,
        ),
    )  # fmt: skip
    default_duration_s = 2.0

    def __init__(self, world, params) -> None:
        super().__init__(world, params)
        wire_kwargs = {"world": world, "channel": "can0", "bitrate": self.params["bitrate_bps"]}
        self.sensor = CanbenchBus(node_name="sensor", **wire_kwargs)
        self.responder = CanbenchBus(node_name="responder", **wire_kwargs)
        self.counter = 0
        self.echoes = 0
        #: sensor-id frames the responder refused: the wrong length, or a remote frame
        self.malformed = 0
        #: frames a node could not queue (python-can's CanOperationError: TX queue full)
        self.tx_failures = {"sensor": 0, "responder": 0}
        world.kernel.every(
            1.0 / self.params["rate_hz"],
            self._sense,
            name="demo-sensor",
            jitter_s=self.params["jitter_s"],
        )
        self.responder.controller.add_rx_handler(self._echo)

    @property
    def primary_wire(self) -> CanWire:
        return self.sensor.wire

    def _sense(self) -> None:
        sample = round(1000 * math.sin(2 * math.pi * self.world.kernel.now_s))
        payload = self.counter.to_bytes(2, "little") + sample.to_bytes(2, "little", signed=True)
        self._send(self.sensor, SENSOR_ID, payload)
        self.counter = (self.counter + 1) & 0xFFFF

    def _echo(self, msg: CanFrame) -> None:
        if msg.arbitration_id != SENSOR_ID or msg.is_extended_id:
            return
        if msg.is_remote_frame or len(msg.data) != SENSOR_DLC:
            self.malformed += 1
            return
        if self._send(self.responder, ECHO_ID, msg.data):
            self.echoes += 1

    def _send(self, bus: CanbenchBus, can_id: int, data: bytes | bytearray) -> bool:
        """Queue a frame; a full TX queue is counted, as a node counts a refused send."""
        if queued(bus, can_id, data):
            return True
        self.tx_failures[bus.controller.name] += 1
        return False

    def result(self) -> dict[str, Any]:
        return {
            "sensor_frames": self.counter,
            "echoes": self.echoes,
            "malformed": self.malformed,
            "tx_queue_full": dict(self.tx_failures),
        }

    def close(self) -> None:
        self.sensor.shutdown()
        self.responder.shutdown()

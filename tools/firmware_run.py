"""One C firmware alone on a wire: what `canbench firmware run` runs.

The node (an `Mcu` named `name`, no peripherals but its CAN controller) sits on wire "can0" with
one listener that acknowledges its frames and counts them; the firmware's log lines go to `out`
as they are written. For a firmware's own smoke test, and the run a sanitizer, coverage or hang
check needs; a bench with a plant takes `CFirmware` the same way.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TextIO

from canbench.firmware.c.loader import CFirmware, ConfigValue
from canbench.firmware.runtime.mcu import Mcu
from canbench.plant.can.controller import CanController
from canbench.plant.world import World

LISTENER = "listener"


def run_alone(
    build_dir: Path,
    config: Mapping[str, ConfigValue],
    *,
    duration_s: float,
    seed: int,
    bitrate_bps: int,
    name: str,
    out: TextIO,
) -> dict[str, object]:
    world = World(seed)
    wire = world.wire("can0", bitrate_bps)
    listener = wire.attach(CanController(LISTENER))
    frames: list[int] = []
    listener.add_rx_handler(lambda frame: frames.append(frame.arbitration_id))
    firmware = CFirmware(build_dir, config=config)
    firmware.on_log = lambda time_s, line: out.write(f"{time_s:12.6f} {name}: {line}\n")
    mcu = Mcu(world, name, firmware, can_channels=("can0",))
    world.kernel.run_for(duration_s)
    mcu.hold_in_reset()
    return {
        "boots": firmware.boots,
        "resets": [record.reason for record in mcu.resets[:-1]],
        "faults": [reason for _time_s, reason in firmware.faults],
        "frames": len(frames),
        "budget_overruns": mcu.budget_overruns,
    }

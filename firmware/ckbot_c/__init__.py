"""The CKBot module firmware in C: the worked example of `canbench firmware build`.

The same module as `firmware/ckbot` (the Python reference), written against canbench_hal.h with
its own small services. `ckbot_c_module(node_id)` is the app factory an `Mcu` takes, built once
into the firmware cache (`CANBENCH_FIRMWARE_CACHE`, else ~/.cache/canbench/firmware) and loaded
from there, or from the build `CANBENCH_CKBOT_C_BUILD` names (an `--asan` or `--coverage` build
of these sources, in a child process); its configuration is the reference's config.toml and
EDS defaults, as "section.key" values.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import tempfile
from importlib import resources
from pathlib import Path

from canbench.firmware.c.build import MANIFEST, build_firmware
from canbench.firmware.c.loader import CFirmware, ConfigValue
from canbench.firmware.canopen.object_dictionary import ObjectDictionary
from canbench.firmware.ckbot.config import CkbotFirmwareParams, load_firmware_params
from canbench.firmware.ckbot.module_app import PRODUCER_HEARTBEAT_TIME, eds_path
from canbench.firmware.ckbot.protocol import check_node_id

CACHE_ENV = "CANBENCH_FIRMWARE_CACHE"
BUILD_ENV = "CANBENCH_CKBOT_C_BUILD"
SOURCE_NAMES = ("ckbot_module.c", "ckbot_control.c", "ckbot_services.c", "ckbot_sdo.c")


def sources() -> list[Path]:
    """The module's C sources (installed as package data)."""
    folder = resources.files("canbench.firmware.ckbot_c")
    return [Path(str(folder.joinpath(name))) for name in SOURCE_NAMES]


def cache_root() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "canbench" / "firmware")


def build_dir() -> Path:
    """The module's build in the cache, built on first use (a digest of the sources names it)."""
    if os.environ.get(BUILD_ENV):
        return Path(os.environ[BUILD_ENV])
    digest = hashlib.sha256()
    for path in sources():
        digest.update(path.read_bytes())
    digest.update(sources()[0].with_name("ckbot.h").read_bytes())
    folder = cache_root() / f"ckbot_c-{digest.hexdigest()[:12]}"
    if not (folder / MANIFEST).is_file():
        _build_atomically(folder)
    return folder


def _build_atomically(folder: Path) -> None:
    """Build beside the cache entry, then rename: a sweep's workers may build it at once."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
    try:
        build_firmware(sources(), staging)
        try:
            staging.rename(folder)
        except OSError:  # another process finished first: its build is the same
            if not (folder / MANIFEST).is_file():
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def firmware_config(node_id: int, params: CkbotFirmwareParams) -> dict[str, ConfigValue]:
    """The reference's parameters as the C module reads them (cb_config "section.key")."""
    config: dict[str, ConfigValue] = {"node_id": check_node_id(node_id)}
    for section in ("module", "servo", "wheel"):
        for key, value in dataclasses.asdict(getattr(params, section)).items():
            config[f"{section}.{key}"] = value
    od = ObjectDictionary(eds_path(), node_id)
    config["eds.producer_heartbeat_ms"] = int(od.get(PRODUCER_HEARTBEAT_TIME))
    return config


def ckbot_c_module(node_id: int, params: CkbotFirmwareParams | None = None) -> CFirmware:
    """The app factory for an `Mcu`, as `firmware.ckbot.module_app.ckbot_module` is."""
    return CFirmware(build_dir(), config=firmware_config(node_id, params or load_firmware_params()))

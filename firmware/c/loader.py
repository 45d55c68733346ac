"""`CFirmware`: a built C firmware as the application factory an `Mcu` takes.

    mcu = Mcu(world, "module3", CFirmware("build/ckbot", config={"node_id": 3}), hal=hal)

Every boot loads a private copy of the built module: a C firmware keeps its state in static
RAM, and one loaded shared object has one RAM. A copy per boot gives each MCU its own, and gives
a reset what it gives on hardware, .data and .bss as the image defines them (the copy's file is
removed once loaded; the mapping stays). The copies of one build share nothing but their code.

Sanitizer (`--asan`) builds cannot be loaded into an uninstrumented interpreter: they run in a
child process (`canbench.firmware.c.child`), and loading one here says so.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any, Final

from canbench.firmware.c.build import MANIFEST
from canbench.firmware.c.runtime import CRuntime
from canbench.firmware.runtime.mcu import Mcu

MAX_LOG_LINES: Final = 10_000
#: set in the child process of a sanitizer, coverage or guarded run (canbench.firmware.c.child)
CHILD_ENV: Final = "CANBENCH_FIRMWARE_CHILD"
#: the wall seconds a call into the firmware may run beyond its task's budget (child mode)
HANG_ENV: Final = "CANBENCH_HANG_AFTER_S"
#: where a child keeps its loaded copies until it ends (the sanitizer's symbolizer reads them;
#: the parent removes the folder)
COPIES_ENV: Final = "CANBENCH_FIRMWARE_COPIES"
ConfigValue = int | float | str | bool


class FirmwareLoadError(ValueError):
    """A build folder that cannot be loaded: one line, exit 2."""


def read_manifest(build_dir: Path) -> dict[str, Any]:
    path = Path(build_dir) / MANIFEST
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise FirmwareLoadError(
            f"{build_dir}: not a C firmware build (no readable {MANIFEST}: {error})"
        ) from None
    if not isinstance(manifest, dict) or not {"module", "library"} <= set(manifest):
        raise FirmwareLoadError(f"{path}: not a canbench firmware manifest")
    return manifest


def _load_copy(library: Path, module_name: str) -> ModuleType:
    """A fresh copy of the extension module: its own static RAM."""
    if not library.is_file():
        raise FirmwareLoadError(f"{library}: the built firmware is missing (build it again)")
    keep_in = os.environ.get(COPIES_ENV) if os.environ.get(CHILD_ENV) == "1" else None
    handle, copy = tempfile.mkstemp(
        prefix=module_name, suffix=library.name[len(module_name) :], dir=keep_in
    )
    os.close(handle)
    try:
        shutil.copyfile(library, copy)
        loader = importlib.machinery.ExtensionFileLoader(module_name, copy)
        spec = importlib.util.spec_from_file_location(module_name, copy, loader=loader)
        assert spec is not None
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    finally:
        if keep_in is None:
            os.unlink(copy)
    return module


class CFirmware:
    """The factory: `CFirmware(dir, config=...)(mcu)` boots the firmware on `mcu`."""

    def __init__(self, build_dir: Path | str, config: Mapping[str, ConfigValue] | None = None):
        self.build_dir = Path(build_dir)
        self.manifest = read_manifest(self.build_dir)
        if self.manifest.get("asan") and os.environ.get(CHILD_ENV) != "1":
            raise FirmwareLoadError(
                f"{build_dir}: a sanitizer build runs in a child process (canbench firmware run)"
            )
        self.config: dict[str, ConfigValue] = dict(config or {})
        for key, value in self.config.items():
            if not isinstance(value, int | float | str):
                raise FirmwareLoadError(f"firmware config {key!r}: {value!r} is no number or text")
        self.library = self.build_dir / str(self.manifest["library"])
        self.module_name = str(self.manifest["module"])
        self.boots = 0
        self.faults: list[tuple[float, str]] = []
        self.log_lines: list[tuple[float, str]] = []
        self.log_dropped = 0
        self.on_log: Callable[[float, str], None] | None = None
        self._random: Any = None
        self._mcu: Mcu | None = None
        hang = os.environ.get(HANG_ENV) if os.environ.get(CHILD_ENV) == "1" else None
        self.hang_after_s: float | None = float(hang) if hang else None

    def __call__(self, mcu: Mcu) -> CRuntime:
        if self._mcu is None:
            self._mcu = mcu
            self._random = mcu.kernel.rng(f"{mcu.name}:firmware-random")
        elif self._mcu is not mcu:
            raise FirmwareLoadError("one CFirmware per MCU: make another for the next node")
        self.boots += 1
        return CRuntime(mcu, _load_copy(self.library, self.module_name), self)

    # -- what the runtime asks of it ------------------------------------------------------------
    def guarded(
        self, runtime: CRuntime, name: str, budget_s: float, call: Callable[[], Any]
    ) -> None:
        """Call into C; in child mode a call past budget + `hang_after_s` ends the process."""
        if self.hang_after_s is None:
            call()
            return
        runtime.lib.cb__guard_arm(name.encode(), budget_s + self.hang_after_s)
        try:
            call()
        finally:
            runtime.lib.cb__guard_disarm()

    def enter_c(self, runtime: CRuntime, function: Callable[[], None]) -> None:
        self.guarded(runtime, f"{runtime.mcu.name}:cb_main", 0.0, function)

    def run_task(self, runtime: CRuntime, name: str, budget_s: float, step: Any) -> None:
        if runtime.alive:
            self.guarded(runtime, name, budget_s, step)
            runtime.raise_failure()

    def run_handler(self, runtime: CRuntime, handler: Any, frame: Any) -> None:
        if runtime.alive:
            name = f"{runtime.mcu.name}:can rx interrupt"
            self.guarded(runtime, name, 0.0, lambda: handler(frame))
            runtime.raise_failure()

    def random_u32(self) -> int:
        return int(self._random.integers(0, 1 << 32))

    def log(self, time_s: float, line: str) -> None:
        if self.on_log is not None:
            self.on_log(time_s, line)
        if len(self.log_lines) >= MAX_LOG_LINES:
            self.log_dropped += 1
            return
        self.log_lines.append((time_s, line))

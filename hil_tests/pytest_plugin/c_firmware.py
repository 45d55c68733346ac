"""The `canbench_c_firmware` fixture: C firmware built once per test session.

    def test_my_node(canbench_world, canbench_c_firmware):
        build = canbench_c_firmware(["src/app.c", "src/hal_canbench.c"], include_dirs=["src"])
        Mcu(canbench_world, "node", CFirmware(build, config={"node_id": 5}))

The factory compiles with `canbench firmware build`'s code into a session folder and returns the
build folder; the same sources and options are built once per session however many tests ask.
Without a C compiler the test is skipped with that reason; a compile error fails the test with
the compiler's first error.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path

import pytest

from canbench.firmware.c.build import BuildOptions, NoCompilerError, build_firmware, find_compiler


class CFirmwareBuilds:
    """`builds(sources, *, include_dirs=(), defines=(), asan=False, coverage=False) -> Path`."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._built: dict[tuple[tuple[str, ...], BuildOptions], Path] = {}

    def __call__(
        self,
        sources: Iterable[str | Path],
        *,
        include_dirs: Iterable[str | Path] = (),
        defines: Iterable[str] = (),
        asan: bool = False,
        coverage: bool = False,
    ) -> Path:
        try:
            find_compiler()
        except NoCompilerError as exc:
            pytest.skip(str(exc))
        paths = tuple(str(Path(s).resolve()) for s in sources)
        options = BuildOptions(
            include_dirs=tuple(str(Path(d).resolve()) for d in include_dirs),
            defines=tuple(defines),
            asan=asan,
            coverage=coverage,
        )
        key = (paths, options)
        if key not in self._built:
            name = hashlib.sha256(repr(key).encode()).hexdigest()[:12]
            self._built[key] = build_firmware([Path(p) for p in paths], self.folder / name, options)
            self._built[key] = self._built[key].parent
        return self._built[key]


@pytest.fixture(scope="session")
def canbench_c_firmware(tmp_path_factory: pytest.TempPathFactory) -> CFirmwareBuilds:
    """`canbench_c_firmware(sources, *, include_dirs=(), defines=(), asan=False,
    coverage=False) -> Path`: C firmware built once per session (skipped without a compiler)."""
    return CFirmwareBuilds(tmp_path_factory.mktemp("c_firmware"))

"""Maps the repository's architecture folders onto one installed `canbench` namespace, and
compiles the simulation's hot path with mypyc where a C compiler is available.

The folders stay at the top level of the repository (firmware/, plant/, busdrivers/, tools/,
hil_tests/pytest_plugin/); installed, each becomes a subpackage of `canbench` so that generic
names such as `tools` cannot clash with other distributions. Metadata lives in pyproject.toml.

Compiling, by default: the modules that carry the marker line of tools/compiled_core.py run on
every tick of every bench (kernel, wire, MCU runtime, firmware, motors, sensors, plants). mypyc
turns the same type-annotated sources into C extensions, installed beside the .py files, which
stay the reference; a bench runs about 3x faster and bit-identically
(hil_tests/test_compiled_core.py compares against the sources). CANBENCH_PURE=1 installs pure
Python. The build also falls back to pure Python, with a warning, when mypyc or a working C
compiler is missing, and for editable installs (a stale extension would shadow edited sources).

How the build is laid out, by measurement (CONTRIBUTING.md, "The compiled core"): one C file per
module in one shared library, the C files compiled side by side on every core. The one big C
file mypyc writes by default kept a single core busy for eight minutes; one file per module
costs the C compiler about 110 CPU seconds at -O3 in all.
"""

import importlib.util
import os
import shutil
import sys
import sysconfig
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

LAYERS = {
    "canbench.firmware": "firmware",
    "canbench.plant": "plant",
    "canbench.busdrivers": "busdrivers",
    "canbench.tools": "tools",
    "canbench.pytest_plugin": "hil_tests/pytest_plugin",
}
# C firmware: the HAL header and the C sources (the glue, the CKBot module) ship as data
DATA_PATTERNS = ["*.toml", "*.dbc", "*.eds", "*.json", "*.c", "*.h", "include/*.h"]
STAGE = Path("build/mypyc_src")


def compiled_sources() -> list[str]:
    """The marked modules (tools/compiled_core.py, loaded by path: canbench is not installed)."""
    spec = importlib.util.spec_from_file_location("compiled_core", "tools/compiled_core.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.marked_sources(Path("."), list(LAYERS.values()))


def find_layer_packages() -> tuple[list[str], dict[str, str]]:
    packages: list[str] = []
    package_dir: dict[str, str] = {}
    for name, folder in LAYERS.items():
        root = Path(folder)
        for init in sorted(root.rglob("__init__.py")):
            relative = init.parent.relative_to(root)
            dotted = ".".join((name, *relative.parts)) if relative.parts else name
            packages.append(dotted)
            package_dir[dotted] = init.parent.as_posix()
    return packages, package_dir


def staged_path(source: str) -> Path:
    """Where a source sits in the staged `canbench/...` tree mypyc reads module names from."""
    for name, folder in LAYERS.items():
        if source.startswith(folder + "/"):
            return STAGE.joinpath(*name.split("."), source[len(folder) + 1 :])
    raise ValueError(f"{source} is in no layer")


def stage_sources() -> None:
    """Copy the layers to build/mypyc_src/canbench/, the module names the code imports."""
    shutil.rmtree(STAGE, ignore_errors=True)
    for name, folder in LAYERS.items():
        target = STAGE.joinpath(*name.split("."))
        shutil.copytree(folder, target, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    (STAGE / "canbench" / "__init__.py").touch()


def c_compiler_works() -> bool:
    """True if a C compiler can build against this Python's headers."""
    from setuptools._distutils.ccompiler import new_compiler
    from setuptools._distutils.errors import CCompilerError, DistutilsError
    from setuptools._distutils.sysconfig import customize_compiler

    compiler = new_compiler()
    customize_compiler(compiler)
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp, "probe.c")
        probe.write_text("#include <Python.h>\nint probe(void) { return 0; }\n")
        try:
            compiler.compile(
                [str(probe)], output_dir=tmp, include_dirs=[sysconfig.get_paths()["include"]]
            )
        except (CCompilerError, DistutilsError, OSError):
            return False
    return True


def compiled_extensions() -> list:
    """mypyc extensions for the marked modules, or [] (pure Python) with the reason as a warning."""
    if os.environ.get("CANBENCH_PURE") == "1":
        return []
    if "editable_wheel" in sys.argv or "develop" in sys.argv:
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        warnings.warn("canbench: mypyc is not installed; installing pure Python", stacklevel=1)
        return []
    if not c_compiler_works():
        warnings.warn("canbench: no working C compiler; installing pure Python", stacklevel=1)
        return []
    stage_sources()
    paths = [staged_path(source).as_posix() for source in compiled_sources()]
    try:
        # one C file per module (multi_file), so that the C compiler can work on all cores and
        # is spared one huge translation unit; all in one group, so calls between modules stay
        # native calls (separate groups would box them)
        return mypycify(
            paths + ["--ignore-missing-imports", "--follow-imports=silent"], multi_file=True
        )
    except (Exception, SystemExit) as exc:  # mypyc exits on a type error it cannot compile
        warnings.warn(f"canbench: mypyc failed ({exc}); installing pure Python", stacklevel=1)
        return []


class BuildExtOrPure(build_ext):
    """Build the extensions on every core, or none of them: a failed C build leaves a
    pure-Python install."""

    def finalize_options(self) -> None:
        super().finalize_options()
        if not self.parallel:
            self.parallel = os.cpu_count() or 1  # the per-module stubs, several at a time

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:  # compiler errors come as several distutils and OS types
            for ext in self.extensions:
                Path(self.get_ext_fullpath(ext.name)).unlink(missing_ok=True)
            warnings.warn(f"canbench: C build failed ({exc}); installing pure Python", stacklevel=1)

    def build_extensions(self) -> None:
        """The C files of one extension (the shared library holds one per module) compile
        side by side too: distutils compiles them one after the other."""
        compile_serially = self.compiler.compile
        jobs = int(self.parallel or 1)

        def compile_side_by_side(sources: list[str], *args, **kwargs) -> list[str]:
            with ThreadPoolExecutor(jobs) as pool:
                objects = pool.map(
                    lambda source: compile_serially([source], *args, **kwargs), sources
                )
                return [path for one in objects for path in one]

        self.compiler.compile = compile_side_by_side
        super().build_extensions()


def remove_stale_builds() -> None:
    """setuptools reuses build/lib*: an old extension left there would shadow today's sources."""
    for stale in Path("build").glob("lib*"):
        shutil.rmtree(stale, ignore_errors=True)


remove_stale_builds()
packages, package_dir = find_layer_packages()
setup(
    packages=packages,
    package_dir=package_dir,
    package_data={package: DATA_PATTERNS for package in packages},
    ext_modules=compiled_extensions(),
    cmdclass={"build_ext": BuildExtOrPure},
)

"""Build C firmware into a loadable module: cffi's API mode, the system C compiler.

`build_firmware(sources, out_dir)` writes into `out_dir`:

    _cbfw_<digest><EXT_SUFFIX>   the extension: the firmware's objects and cffi's glue
    obj/                         one object per source (and gcov's .gcno/.gcda with coverage)
    firmware.json                the manifest `CFirmware` reads (module, sources, options)

cffi writes the glue's C (`emit_c_code`) from the header's own declarations: the blocks between
the `cffi:` markers of `canbench_hal.h` are its cdef, the services as `extern "Python+C"`
functions, which the simulator answers. The compiler is driven here rather than through
distutils so that a compile error is the compiler's own first line, and each object can get
the sanitizer or coverage flags. The module's name carries a digest of the sources and options:
two builds never share a name, so a process can load several.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shlex
import shutil
import subprocess
import sysconfig
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

MANIFEST = "firmware.json"
NO_COMPILER = "no C compiler found (gcc or cc on PATH, or $CC): cannot build C firmware"
MODULE_PREFIX = "_cbfw_"
C_STANDARD = "-std=c11"
WARNINGS = ("-Wall", "-Wextra")
OPTIMISE = "-O2"
SANITIZE = ("-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-fno-sanitize-recover=all")
COVERAGE = ("--coverage", "-O0")
_MARKER = re.compile(r"/\* cffi:(\w+)-begin.*?\*/(.*?)/\* cffi:\1-end \*/", re.DOTALL)
_ERROR = re.compile(r"(^|\s)(fatal )?error:|undefined reference")
_DEFINE = re.compile(r"^[A-Za-z_]\w*(=.*)?$")


class FirmwareBuildError(ValueError):
    """A firmware that cannot be built: one line (the compiler's first error), exit 2."""


class NoCompilerError(FirmwareBuildError):
    """No C compiler on PATH: building C firmware is not possible on this machine."""


@dataclass(frozen=True)
class BuildOptions:
    include_dirs: tuple[str, ...] = ()
    defines: tuple[str, ...] = ()
    asan: bool = False
    coverage: bool = False
    extra_flags: tuple[str, ...] = field(default=())


def hal_include_dir() -> Path:
    """The folder holding canbench_hal.h (installed as package data)."""
    return Path(str(resources.files("canbench.firmware.c").joinpath("include")))


def _glue_source() -> Path:
    return Path(str(resources.files("canbench.firmware.c").joinpath("hal_glue.c")))


def find_compiler() -> list[str]:
    """The C compiler's command: $CC, then the one Python was built with, then gcc, cc."""
    candidates = [os.environ.get("CC", ""), str(sysconfig.get_config_var("CC") or ""), "gcc", "cc"]
    for candidate in candidates:
        words = shlex.split(candidate)
        if words and shutil.which(words[0]):
            return words
    raise NoCompilerError(NO_COMPILER)


def hal_cdef() -> str:
    """cffi's declarations, taken from the header: its types, then its services."""
    text = (hal_include_dir() / "canbench_hal.h").read_text(encoding="utf-8")
    blocks = {name: body for name, body in _MARKER.findall(text)}
    return (
        blocks["types"]
        + '\nextern "Python+C" {\n'
        + blocks["services"]
        + "\n}\nvoid cb_main(void);\n"
        + "void cb__guard_arm(const char *name, double seconds);\nvoid cb__guard_disarm(void);\n"
    )


def _digest(sources: list[Path], options: BuildOptions) -> str:
    digest = hashlib.sha256()
    for path in sources:
        digest.update(str(path).encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update(repr(options).encode())
    digest.update((hal_include_dir() / "canbench_hal.h").read_bytes())
    return digest.hexdigest()[:16]


def _check_inputs(sources: list[Path], options: BuildOptions) -> None:
    if not sources:
        raise FirmwareBuildError("no C sources given")
    for path in sources:
        if path.suffix != ".c":
            raise FirmwareBuildError(f"{path}: not a C source (.c)")
        if not path.is_file():
            raise FirmwareBuildError(f"{path}: no such file")
    for define in options.defines:
        if not _DEFINE.match(define):
            raise FirmwareBuildError(f"-D {define!r}: expected NAME or NAME=VALUE")
    if options.asan and options.coverage:
        raise FirmwareBuildError("--asan and --coverage are separate builds: choose one")


def _flags(options: BuildOptions) -> list[str]:
    # no fused multiply-add: the same arithmetic on every machine (and as Python computes it)
    flags = [C_STANDARD, "-fPIC", *WARNINGS, "-fvisibility=hidden", "-ffp-contract=off"]
    flags += list(COVERAGE) if options.coverage else [OPTIMISE, "-g"]
    if options.asan:
        flags += list(SANITIZE)
    flags += [f"-I{directory}" for directory in options.include_dirs]
    flags += [f"-I{hal_include_dir()}"]
    flags += [f"-D{define}" for define in options.defines]
    return flags + list(options.extra_flags)


def first_error(output: str) -> str:
    """The compiler's first error line (or its first line, if none says `error`)."""
    lines = [line for line in output.splitlines() if line.strip()]
    for line in lines:
        if _ERROR.search(line):
            return line.strip()
    return lines[0].strip() if lines else "the compiler failed without a message"


def _run(command: list[str], what: str) -> None:
    """Run the compiler; its first error as the one line of a `FirmwareBuildError`."""
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        error = first_error(result.stderr + result.stdout)
        raise FirmwareBuildError(error if what in error else f"{what}: {error}")


def _emit_glue(module: str, work: Path) -> Path:
    import cffi  # imported here: simulating Python firmware needs no cffi

    builder = cffi.FFI()
    builder.cdef(hal_cdef())
    builder.set_source(module, '#include "canbench_hal.h"\n')
    path = work / f"{module}.c"
    with contextlib.redirect_stdout(io.StringIO()):  # cffi says "generating ..."
        builder.emit_c_code(str(path))
    return path


def build_firmware(sources: list[Path], out_dir: Path, options: BuildOptions | None = None) -> Path:
    """Compile `sources` with the HAL into `out_dir`; returns the manifest's path."""
    options = options or BuildOptions()
    sources = [Path(source).resolve() for source in sources]
    _check_inputs(sources, options)
    compiler = find_compiler()
    out_dir = Path(out_dir).resolve()
    objects_dir = out_dir / "obj"
    objects_dir.mkdir(parents=True, exist_ok=True)
    module = MODULE_PREFIX + _digest(sources, options)
    glue = _emit_glue(module, objects_dir)
    flags = _flags(options)
    python_include = ["-I" + sysconfig.get_paths()["include"]]
    objects: list[str] = []
    units = [*sources, _glue_source(), glue]
    for number, source in enumerate(units):
        obj = objects_dir / f"{number:02d}_{source.stem}.o"
        extra = python_include if source == glue else []
        _run([*compiler, *flags, *extra, "-c", str(source), "-o", str(obj)], str(source.name))
        objects.append(str(obj))
    library = out_dir / (module + str(sysconfig.get_config_var("EXT_SUFFIX")))
    link = [*compiler, "-shared", "-Wl,-Bsymbolic", *objects, "-o", str(library)]
    if options.asan:
        link[1:1] = list(SANITIZE)
    if options.coverage:
        link.insert(1, "--coverage")
    _run([*link, "-lm"], "link")
    manifest = out_dir / MANIFEST
    manifest.write_text(
        json.dumps(
            {
                "module": module,
                "library": library.name,
                "sources": [str(source) for source in sources],
                "objects": [str(Path(o).relative_to(out_dir)) for o in objects],
                "asan": options.asan,
                "coverage": options.coverage,
                "compiler": compiler,
            },
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    return manifest

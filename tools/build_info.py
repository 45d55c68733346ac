"""Which build of the simulation core runs: the mypyc extensions setup.py compiles, or the
Python sources. Real-time factors differ by about 2x between the two, so reports say which."""

import importlib.machinery

import canbench.plant.kernel


def core_is_compiled() -> bool:
    """True when the compiled extensions are in use (the kernel stands for all of them)."""
    return canbench.plant.kernel.__file__.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))


def core_build() -> str:
    return "compiled (mypyc)" if core_is_compiled() else "pure Python"

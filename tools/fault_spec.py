"""Deprecated: the fault API moved to `canbench.tools.faults` (grammar, parser, injector)."""

import warnings

from canbench.tools import faults as _faults
from canbench.tools.faults import *  # noqa: F403 (the same names, from their new home)

warnings.warn(
    "canbench.tools.fault_spec is deprecated: import canbench.tools.faults",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = _faults.__all__

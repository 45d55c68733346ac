"""The C CKBot module's build for a test module: built once per module into this session's
folder (not the user's cache); skips without a C compiler. A test module takes it with
`from hil_tests.ckbot_c_build import c_module_build  # noqa: F401` (an autouse fixture)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module", autouse=True)
def c_module_build(canbench_c_firmware, tmp_path_factory):
    """The C module's build in this session's folder (not the user's cache)."""
    from canbench.firmware import ckbot_c

    canbench_c_firmware(ckbot_c.sources())  # skips without a C compiler
    patch = pytest.MonkeyPatch()
    patch.setenv(ckbot_c.CACHE_ENV, str(tmp_path_factory.mktemp("ckbot_c_cache")))
    yield
    patch.undo()

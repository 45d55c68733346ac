"""The canbench pytest plugin: fixtures and virtual-time assertions for HIL-style benches.

Installed through the `pytest11` entry point, so any project with canbench installed gets the
fixtures (`canbench_world`, `canbench_log`, `canbench_bench`, `canbench_faults`,
`canbench_checks`, and `canbench_c_firmware` for C firmware built once per session), the marker
`@pytest.mark.canbench_bench(name, **params)` and the leak check. The helpers are imported:

    from canbench.pytest_plugin import expect_frame, expect_signal
"""

from canbench.pytest_plugin.bench import Bench, FaultKit
from canbench.pytest_plugin.c_firmware import CFirmwareBuilds, canbench_c_firmware
from canbench.pytest_plugin.expect import expect_frame, expect_signal
from canbench.pytest_plugin.plugin import (
    BenchFactory,
    CanbenchBusLeakWarning,
    ChecksFactory,
    WireLogs,
    _canbench_bus_leak_check,
    canbench_bench,
    canbench_checks,
    canbench_faults,
    canbench_log,
    canbench_world,
    pytest_addoption,
    pytest_collection_modifyitems,
    pytest_configure,
    pytest_report_header,
    pytest_runtest_call,
    pytest_runtest_makereport,
    pytest_runtest_setup,
)

__all__ = [
    "Bench",
    "BenchFactory",
    "CFirmwareBuilds",
    "CanbenchBusLeakWarning",
    "ChecksFactory",
    "FaultKit",
    "WireLogs",
    "_canbench_bus_leak_check",
    "canbench_bench",
    "canbench_c_firmware",
    "canbench_checks",
    "canbench_faults",
    "canbench_log",
    "canbench_world",
    "expect_frame",
    "expect_signal",
    "pytest_addoption",
    "pytest_collection_modifyitems",
    "pytest_configure",
    "pytest_report_header",
    "pytest_runtest_call",
    "pytest_runtest_makereport",
    "pytest_runtest_setup",
]

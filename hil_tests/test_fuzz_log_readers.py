"""The command line's log readers take broken files without a traceback: truncated, flipped,
spliced or random logs of every format end in exit 0 (with warnings) or one line and exit 2.

A fixed-seed hypothesis profile, a few hundred cases per format;
`python -m canbench.tools.benchmarks.fuzz_log_readers` runs 10,000 per format and counts them.
"""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canbench.tools.benchmarks.fuzz_log_readers import (
    FORMATS,
    OPERATIONS,
    mutate,
    run_case,
    seed_logs,
)
from canbench.tools.log_reader import ReadReport, read_log

CASES_PER_FORMAT = 200

mutations = st.lists(
    st.tuples(st.sampled_from(OPERATIONS), st.integers(0, 65535), st.integers(0, (1 << 16) - 1)),
    min_size=1,
    max_size=4,
)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    return seed_logs(tmp_path_factory.mktemp("seeds"))


@pytest.mark.parametrize("suffix", FORMATS)
def test_broken_logs_end_in_one_line_or_a_warning(logs, tmp_path, suffix):
    path = tmp_path / f"case{suffix}"
    verdicts = set()

    @settings(
        max_examples=CASES_PER_FORMAT,
        derandomize=True,  # the fixed seed: the same cases on every run
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(mutations)
    def case(ops):
        path.write_bytes(mutate(logs[suffix], ops))
        verdict = run_case(path)
        assert not verdict.startswith("failed"), verdict
        verdicts.add(verdict)

    case()
    assert "refused" in verdicts and verdicts & {"warned", "clean"}  # both kinds were reached


def test_a_seed_log_reads_cleanly_in_every_format(logs, tmp_path):
    for suffix, data in logs.items():
        path = tmp_path / f"clean{suffix}"
        path.write_bytes(data)
        report = ReadReport(path)
        frames = list(read_log(path, report))
        assert frames and report.warnings() == [] and run_case(path) == "clean", suffix

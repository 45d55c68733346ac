"""Sweeps: the space and its trials, rows equal to single runs, byte-identical re-runs, failures
as rows (raise, hang, timeout, a dying worker), the journal, --resume after SIGINT, the CLI."""

import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from canbench.tools.cli import main
from canbench.tools.runner import RunOptions, run_scenario
from canbench.tools.scenario import ScenarioError
from canbench.tools.sweep import (
    Grid,
    LocalExecutor,
    Range,
    Sample,
    SerialExecutor,
    Space,
    Sweep,
    run_sweep,
)
from canbench.tools.sweep.journal import read_journal, read_rows
from canbench.tools.sweep.space import SpaceError, parse_range, parse_seeds
from canbench.tools.sweep.trial import run_trial, summary_fields

HERE = Path(__file__).resolve().parent
TROUBLE = "sweep_benches:TroubleScenario"
#: what may differ between two runs of one trial: the wall clock and where it ran
UNSTABLE = {"wall_s", "real_time_factor", "worker"}
CLI = [sys.executable, "-m", "canbench.tools.cli"]


def stable(row):
    """A row without what may differ, as canonical JSON text (NaN parameters compare equal)."""
    return json.dumps({k: v for k, v in row.items() if k not in UNSTABLE}, sort_keys=True)


def as_table_cells(row):
    """A journal row as a table holds it: lists as JSON text."""
    return {k: json.dumps(v) if isinstance(v, list) else v for k, v in row.items()}


def cli(*argv):
    out = io.StringIO()
    return main(list(argv), out=out), out.getvalue()


@pytest.fixture
def trouble_path(monkeypatch):
    """Workers (spawned processes, Dask nannies) find sweep_benches.py through the path."""
    monkeypatch.syspath_prepend(str(HERE))
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")]))
    )


@pytest.fixture
def local_pool():
    """Local pools for a test, closed after it (a pool keeps its workers between sweeps)."""
    made = []

    def make(workers, **kwargs):
        made.append(LocalExecutor(workers, **kwargs))
        return made[-1]

    yield make
    for pool in made:
        pool.close()


# -- the space ---------------------------------------------------------------------------------
def test_ranges_and_seed_lists_are_inclusive():
    assert parse_seeds("0-9") == tuple(range(10))
    assert parse_seeds("3") == (3,)
    assert parse_seeds("0-2,10,20-21") == (0, 1, 2, 10, 20, 21)
    assert parse_range("m=0.01:1:8").points()[0] == 0.01
    assert parse_range("m=0.01:1:8").points()[-1] == 1.0
    assert len(parse_range("m=0.01:1:8").points()) == 8
    log = parse_range("m=log:0.01:1:3").points()
    assert log == pytest.approx([0.01, 0.1, 1.0])


@pytest.mark.parametrize(
    "text",
    ["9-0", "a-b", "1,1", "-3", ""],
)
def test_bad_seed_lists_are_refused(text):
    with pytest.raises(SpaceError):
        parse_seeds(text)


def test_product_runs_the_first_axis_slowest_and_zip_pairs_axes():
    space = Space(grids=(Grid("a", ("x", "y")), Range("b", 1.0, 2.0, 2)))
    assert space.points() == [
        {"a": "x", "b": 1.0},
        {"a": "x", "b": 2.0},
        {"a": "y", "b": 1.0},
        {"a": "y", "b": 2.0},
    ]
    zipped = Space(grids=space.grids, zip=True)
    assert zipped.points() == [{"a": "x", "b": 1.0}, {"a": "y", "b": 2.0}]
    with pytest.raises(SpaceError, match="differ in length"):
        Space(grids=(Grid("a", ("x",)), Range("b", 1.0, 2.0, 2)), zip=True).points()


def test_random_samples_come_from_their_seed_and_stay_in_bounds():
    def draw(seed):
        space = Space(
            samples=(Sample("f", "uniform", 0.3, 1.2),), sample_count=20, sample_seed=seed
        )
        return [p["f"] for p in space.points()]

    assert draw(4) == draw(4) and draw(4) != draw(5)
    assert all(0.3 <= f < 1.2 for f in draw(4))
    log = Space(samples=(Sample("m", "loguniform", 0.01, 1.0),), sample_count=50).points()
    assert all(0.01 <= p["m"] < 1.0 for p in log)
    assert (
        Space.from_dict(
            Space(samples=(Sample("f", "uniform", 0.3, 1.2),), sample_count=3).as_dict()
        ).points()
        == Space(samples=(Sample("f", "uniform", 0.3, 1.2),), sample_count=3).points()
    )


def test_trials_carry_full_parameters_and_are_numbered_point_first():
    sweep = Sweep("demo", Space(grids=(Grid("rate_hz", ("50", "100")),)), seeds=(7, 8))
    trials = sweep.trials()
    assert [(t.trial, t.params["rate_hz"], t.seed) for t in trials] == [
        (0, 50.0, 7), (1, 50.0, 8), (2, 100.0, 7), (3, 100.0, 8),
    ]  # fmt: skip
    assert trials[0].params == {"rate_hz": 50.0, "bitrate_bps": 500_000, "jitter_s": 50e-6}


def test_bad_names_and_values_fail_before_any_trial():
    with pytest.raises(ScenarioError, match="no parameter 'ratehz'"):
        Sweep("demo", Space(grids=(Grid("ratehz", ("1",)),))).trials()
    with pytest.raises(ScenarioError, match="must be <= 5000"):
        Sweep("demo", Space(grids=(Range("rate_hz", 1.0, 9000.0, 2),))).trials()
    with pytest.raises(ScenarioError, match="takes an int"):
        Sweep("demo", Space(grids=(Range("bitrate_bps", 1e5, 2e5, 4),))).trials()


# -- rows and re-runs --------------------------------------------------------------------------
GRIPPER_SPACE = Space(grids=(Grid("object", ("sphere", "cube")),))


def test_local_rows_equal_the_same_trials_run_one_by_one(tmp_path, local_pool):
    sweep = Sweep("gripper", GRIPPER_SPACE, seeds=(0, 1), duration_s=0.4)
    result = run_sweep(sweep, local_pool(2), tmp_path / "s.jsonl")
    rows = sorted(result.rows, key=lambda row: row["trial"])
    assert [row["status"] for row in rows] == ["ok"] * 4
    for row, trial in zip(rows, sweep.trials(), strict=True):
        summary = run_scenario(
            RunOptions("gripper", duration_s=0.4, seed=trial.seed, params=trial.params)
        )
        expected = summary_fields(summary)
        assert stable({k: row[k] for k in expected}) == stable(expected)
        assert row["param.object"] == trial.params["object"] and row["seed"] == trial.seed


def test_serial_and_local_give_the_same_rows(tmp_path, local_pool):
    sweep = Sweep("demo", Space(grids=(Range("rate_hz", 50.0, 400.0, 3),)), seeds=(0, 1))
    serial = run_sweep(sweep, SerialExecutor(), tmp_path / "a.jsonl").rows
    pool = local_pool(2)
    local = run_sweep(sweep, pool, tmp_path / "b.jsonl").rows
    again = run_sweep(sweep, pool, tmp_path / "c.jsonl").rows  # the pool's workers, kept
    assert sorted(map(stable, again)) == sorted(map(stable, local))
    by_trial = {row["trial"]: stable(row) for row in local}
    assert [stable(row) for row in serial] == [by_trial[i] for i in range(6)]


@pytest.mark.parametrize("table", [".jsonl", ".csv"])
def test_a_trial_run_again_from_the_sweep_writes_the_same_log(tmp_path, table):
    out = tmp_path / f"s{table}"
    code, _ = cli(
        "sweep", "gripper", "--grid", "object=poly12,bar", "--range", "mass_kg=0.02:0.05:2",
        "--seeds", "3-4", "--duration", "0.3", "--executor", "serial", "--out", str(out),
    )  # fmt: skip
    assert code == 0
    row = next(r for r in read_rows(out) if int(r["trial"]) == 5)
    assert row["param.object"] == "bar" and int(row["seed"]) == 4
    again, fresh = tmp_path / "again.log", tmp_path / "fresh.log"
    assert (
        cli("run", "gripper", "--from-sweep", str(out), "--trial", "5", "--log", str(again))[0] == 0
    )
    code, _ = cli(
        "run", "gripper", "--set", "object=bar", "--set", f"mass_kg={row['param.mass_kg']}",
        "--seed", "4", "--duration", "0.3", "--log", str(fresh),
    )  # fmt: skip
    assert code == 0
    assert again.read_bytes() == fresh.read_bytes() and len(fresh.read_bytes()) > 1000


# -- failures ----------------------------------------------------------------------------------
def trouble_sweep(troubles, **kwargs):
    space = Space(grids=(Grid("trouble", tuple(troubles)),))
    return Sweep(TROUBLE, space, duration_s=kwargs.pop("duration_s", 0.5), **kwargs)


def test_a_trial_that_raises_is_a_failure_row_with_its_log(tmp_path, trouble_path, local_pool):
    result = run_sweep(trouble_sweep(["none", "raise", "none"]), local_pool(2), tmp_path / "s.csv")
    rows = sorted(result.rows, key=lambda row: row["trial"])
    assert [row["status"] for row in rows] == ["ok", "error", "ok"]
    assert rows[1]["error"].startswith("TroubleError: trouble at 0.100 s")
    kept = Path(rows[1]["failed_log"])
    assert kept.parent == tmp_path / "s.failed" and kept.read_bytes().count(b"\n") > 5
    assert (tmp_path / "s.csv").read_text().count("\n") == 4  # header and three rows


def test_a_trial_over_its_budget_stops_cooperatively(tmp_path, trouble_path):
    sweep = trouble_sweep(["none"], duration_s=100_000.0, timeout_s=0.5)
    (row,) = run_sweep(sweep, SerialExecutor(), tmp_path / "s.jsonl").rows
    assert row["status"] == "timeout" and "budget of 0.5 s" in row["error"]
    assert Path(row["failed_log"]).is_file()


def test_a_hanging_trial_is_ended_by_a_worker_restart_and_the_sweep_completes(
    tmp_path, trouble_path, local_pool
):
    sweep = trouble_sweep(["block", "none", "none"], timeout_s=1.0)
    start = time.monotonic()
    rows = run_sweep(sweep, local_pool(2, backstop_grace_s=0.5), tmp_path / "s.jsonl").rows
    assert time.monotonic() - start < 60
    by_trial = {row["trial"]: row for row in rows}
    assert by_trial[0]["status"] == "timeout" and "worker restarted" in by_trial[0]["error"]
    assert [by_trial[i]["status"] for i in (1, 2)] == ["ok", "ok"]


def test_a_dead_worker_is_retried_once_then_recorded(tmp_path, trouble_path, local_pool):
    marker = tmp_path / "died-once"
    sweep = Sweep(
        TROUBLE,
        Space(grids=(Grid("trouble", ("die-once", "die")),)),
        fixed={"marker": str(marker)},
        duration_s=0.5,
    )
    rows = {row["trial"]: row for row in run_sweep(sweep, local_pool(2), tmp_path / "s.jsonl").rows}
    assert marker.exists() and rows[0]["status"] == "ok"
    assert rows[1]["status"] == "died" and "exit code 3" in rows[1]["error"]


def test_a_worker_of_another_version_is_refused():
    (trial,) = Sweep("demo", duration_s=0.1).trials()
    row = run_trial(trial, {"version": "0.0.1", "commit": "abc"}).row
    assert row["status"] == "refused" and "version" in row["error"]
    assert "sim_s" not in row


# -- the journal and resuming ------------------------------------------------------------------
def test_the_journal_refuses_to_be_overwritten_or_mixed(tmp_path):
    out = tmp_path / "s.jsonl"
    sweep = Sweep("demo", seeds=(0, 1), duration_s=0.1)
    run_sweep(sweep, SerialExecutor(), out)
    code, _ = cli("sweep", "demo", "--seeds", "0-1", "--duration", "0.1", "--out", str(out))
    assert code == 2
    code, _ = cli("sweep", "demo", "--seeds", "0-2", "--out", str(out), "--resume")
    assert code == 2
    header, rows, _ = read_journal(out)
    assert header["definition"]["seeds"] == [0, 1] and len(rows) == 2
    code, _ = cli("sweep", "demo", "--out", str(tmp_path / "none.jsonl"), "--resume")
    assert code == 2 and not (tmp_path / "none.jsonl").exists()


def test_resume_cuts_a_torn_line_and_runs_only_the_missing_trials(tmp_path):
    out = tmp_path / "s.jsonl"
    sweep = Sweep("demo", seeds=(0, 1, 2, 3), duration_s=0.1)
    run_sweep(sweep, SerialExecutor(), out)
    lines = out.read_bytes().split(b"\n")
    out.write_bytes(b"\n".join(lines[:3]) + b"\n" + lines[3][:10])  # two rows and a torn third
    result = run_sweep(sweep, SerialExecutor(), out, resume=True)
    assert result.progress.skipped == 2 and result.progress.finished == 2
    assert sorted(row["trial"] for row in result.rows) == [0, 1, 2, 3]


def test_resume_after_sigint_finishes_without_repeating_a_trial(tmp_path):
    out = tmp_path / "s.jsonl"
    argv = [
        *CLI, "sweep", "demo", "--range", "rate_hz=4000:5000:3", "--seeds", "0-3",
        "--duration", "6", "--workers", "2", "--out", str(out),
    ]  # fmt: skip
    first = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not out.exists() or out.read_text().count("\n") < 3):
        time.sleep(0.05)
    first.send_signal(signal.SIGINT)
    _, err = first.communicate(timeout=60)
    assert first.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    before = read_journal(out)[1]
    assert 2 <= len(before) < 12
    done = subprocess.run([*argv, "--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    after = read_journal(out)[1]
    assert after[: len(before)] == before
    assert sorted(row["trial"] for row in after) == list(range(12))


# -- the command line --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv, message",
    [
        (["--grid", "rate=1"], "has no parameter 'rate'"),
        (["--range", "rate_hz=1:2"], "START:STOP:COUNT"),
        (["--range", "rate_hz=log:0:2:3"], "positive bounds"),
        (["--sample", "rate_hz=normal:1:2", "--samples", "3"], "DIST:LOW:HIGH"),
        (["--sample", "rate_hz=uniform:1:2"], "--samples N"),
        (["--seeds", "5-1"], "FIRST-LAST"),
        (["--executor", "cloud"], "unknown executor"),
        (["--grid", "rate_hz=1", "--set", "rate_hz=2"], "both fixed"),
        (["--batch", "4"], "--batch applies to the dask executor"),
    ],
)
def test_bad_sweeps_are_one_line_and_exit_2(tmp_path, capsys, argv, message):
    code, _ = cli("sweep", "demo", *argv, "--out", str(tmp_path / "s.jsonl"))
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "s.jsonl").exists()


def test_from_sweep_errors_are_one_line(tmp_path, capsys):
    out = tmp_path / "s.jsonl"
    run_sweep(Sweep("demo", duration_s=0.1), SerialExecutor(), out)
    for argv in (
        ["run", "demo", "--from-sweep", str(out), "--trial", "9"],
        ["run", "gripper", "--from-sweep", str(out), "--trial", "0"],
        ["run", "demo", "--from-sweep", str(out)],
        ["run", "demo", "--from-sweep", str(out), "--trial", "0", "--seed", "3"],
        ["run", "demo", "--from-sweep", str(tmp_path / "none.jsonl"), "--trial", "0"],
    ):
        assert cli(*argv)[0] == 2
        assert capsys.readouterr().err.count("\n") == 1


def test_the_cli_reports_counts_and_writes_csv(tmp_path):
    code, text = cli(
        "sweep", "demo", "--range", "rate_hz=log:10:1000:3", "--seeds", "0-1",
        "--duration", "0.2", "--out", str(tmp_path / "s.csv"), "--workers", "2",
    )  # fmt: skip
    assert code == 0 and "6 (6 ok)" in text
    rows = read_rows(tmp_path / "s.csv")
    assert [float(r["param.rate_hz"]) for r in rows[::2]] == pytest.approx([10.0, 100.0, 1000.0])
    assert all(math.isclose(float(r["sim_s"]), 0.2) for r in rows)
    assert json.loads((tmp_path / "s.jsonl").read_text().splitlines()[0])["build"]["version"]


# -- Parquet and Dask (optional: pip install 'canbench[cluster]') ---------------------------
def test_parquet_holds_the_rows_and_reruns_from_it(tmp_path):
    pytest.importorskip("pyarrow")
    out = tmp_path / "s.parquet"
    sweep = Sweep("gripper", GRIPPER_SPACE, seeds=(2,), duration_s=0.3)
    result = run_sweep(sweep, SerialExecutor(), out)
    table = read_rows(out)
    journal = sorted(result.rows, key=lambda r: r["trial"])
    assert [stable(r) for r in table] == [stable(as_table_cells(r)) for r in journal]
    again, fresh = tmp_path / "again.log", tmp_path / "fresh.log"
    assert (
        cli("run", "gripper", "--from-sweep", str(out), "--trial", "1", "--log", str(again))[0] == 0
    )
    argv = ["--set", "object=cube", "--seed", "2", "--duration", "0.3", "--log", str(fresh)]
    assert cli("run", "gripper", *argv)[0] == 0
    assert again.read_bytes() == fresh.read_bytes()


@pytest.fixture(scope="module")
def dask_cluster():
    """One LocalCluster of two workers for the module's Dask tests (it takes seconds to start);
    its workers find sweep_benches.py through PYTHONPATH."""
    pytest.importorskip("distributed")
    from canbench.tools.sweep.dask_executor import DaskExecutor

    with pytest.MonkeyPatch.context() as patch:
        path = os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")]))
        patch.setenv("PYTHONPATH", path)
        patch.syspath_prepend(str(HERE))
        executor = DaskExecutor(workers=2, backstop_grace_s=0.5)
        yield executor
        executor.close()


def test_a_dask_local_cluster_gives_the_same_rows_as_local(
    tmp_path, dask_cluster, local_pool, monkeypatch
):
    sweep = Sweep("gripper", GRIPPER_SPACE, seeds=(5, 6), duration_s=0.3)
    local = run_sweep(sweep, local_pool(2), tmp_path / "local.jsonl").rows
    dask_rows = run_sweep(sweep, dask_cluster, tmp_path / "dask.jsonl").rows
    monkeypatch.setattr(dask_cluster, "batch", 3)
    batched = run_sweep(sweep, dask_cluster, tmp_path / "batched.jsonl").rows
    assert dask_cluster.workers == 2
    by_trial = {row["trial"]: stable(row) for row in local}
    assert sorted(by_trial) == [0, 1, 2, 3]
    assert {row["trial"]: stable(row) for row in dask_rows} == by_trial
    assert {row["trial"]: stable(row) for row in batched} == by_trial


# -- Dask batches --------------------------------------------------------------------------------
def test_guided_batches_shrink_to_single_trials():
    from canbench.tools.sweep.batches import batch_sizes, split

    sizes = batch_sizes(200, 2)
    assert sum(sizes) == 200 and sizes[0] == 50 and sizes[-3:] == [1, 1, 1]
    assert sizes == sorted(sizes, reverse=True) and len(sizes) < 20
    assert batch_sizes(10, 2, batch=4) == [4, 4, 2] and batch_sizes(0, 2) == []
    trials = Sweep("demo", seeds=tuple(range(7)), duration_s=0.1).trials()
    batches = split(trials, 1, batch=3)
    assert [[t.trial for t in b] for b in batches] == [[0, 1, 2], [3, 4, 5], [6]]


def test_rows_of_a_dask_batch_are_journalled_one_by_one(tmp_path, dask_cluster, monkeypatch):
    monkeypatch.setattr(dask_cluster, "batch", 4)
    out = tmp_path / "s.jsonl"
    seen = []

    def progress(state):
        seen.append((frozenset(state.running), state.finished, len(read_journal(out)[1])))

    sweep = Sweep("demo", seeds=(0, 1, 2, 3), duration_s=0.2)
    rows = run_sweep(sweep, dask_cluster, out, progress=progress).rows
    assert sorted(row["trial"] for row in rows) == [0, 1, 2, 3]
    counts = [finished for _, finished, _ in seen]
    assert counts == sorted(counts) and set(counts) == {0, 1, 2, 3, 4}  # trial by trial
    assert all(journalled == finished for _, finished, journalled in seen)
    # one batch, one worker: the last trial starts after the first three have their rows
    last_start = next(finished for running, finished, _ in seen if 3 in running)
    assert last_start == 3


def test_a_dask_batch_with_a_raise_a_hang_and_a_death_gives_each_trial_one_row(
    tmp_path, trouble_path, dask_cluster, monkeypatch
):
    troubles = ("none", "raise", "none", "die-once", "none", "block", "none")
    at_s = tuple(0.1 + i / 100 for i in range(len(troubles)))
    marker, tally = tmp_path / "died-once", tmp_path / "tally"
    sweep = Sweep(
        TROUBLE,
        Space(grids=(Grid("trouble", troubles), Grid("at_s", at_s)), zip=True),
        fixed={"marker": str(marker), "tally": str(tally)},
        duration_s=0.5,
        timeout_s=1.0,
    )
    monkeypatch.setattr(dask_cluster, "batch", len(troubles))  # all in one batch
    out = tmp_path / "s.jsonl"
    rows = run_sweep(sweep, dask_cluster, out).rows
    assert sorted(row["trial"] for row in read_journal(out)[1]) == list(range(len(troubles)))
    status = {row["trial"]: row["status"] for row in rows}
    assert [status[i] for i in range(len(troubles))] == [
        "ok", "error", "ok", "ok", "ok", "died", "ok",
    ]  # fmt: skip
    by_trial = {row["trial"]: row for row in rows}
    assert Path(by_trial[1]["failed_log"]).is_file() and "budget" in by_trial[5]["error"]
    runs = tally.read_text().split()
    # the trials before the first death finished once; the one that died once ran twice, the
    # one that hangs twice (its try and its retry), the rest once after the deaths
    assert {t: runs.count(repr(a)) for t, a in enumerate(at_s)} == {
        0: 1, 1: 1, 2: 1, 3: 2, 4: 1, 5: 2, 6: 1,
    }  # fmt: skip


def test_dask_failures_are_rows_and_the_sweep_completes(tmp_path, dask_cluster):
    sweep = trouble_sweep(["raise", "block", "none"], timeout_s=1.0)
    rows = {row["trial"]: row for row in run_sweep(sweep, dask_cluster, tmp_path / "s.jsonl").rows}
    assert rows[0]["status"] == "error" and "TroubleError" in rows[0]["error"]
    assert Path(rows[0]["failed_log"]).is_file()
    assert rows[1]["status"] == "died" and "budget" in rows[1]["error"]
    assert rows[2]["status"] == "ok"


def test_dask_workers_of_another_commit_are_refused(dask_cluster):
    from canbench.tools.sweep.dask_executor import ExecutorError

    own = {"version": "0.1.0", "core": "pure Python", "commit": "not-this-one"}
    with pytest.raises(ExecutorError, match="refused: worker runs canbench commit"):
        dask_cluster.check_workers(own)


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path, capsys):
    pytest.importorskip("distributed")
    code, _ = cli(
        "sweep", "demo", "--executor", "dask://127.0.0.1:9", "--out", str(tmp_path / "s.csv")
    )
    err = capsys.readouterr().err
    assert code == 2 and "cannot reach the Dask scheduler at 127.0.0.1:9" in err
    assert err.count("\n") == 1 and not (tmp_path / "s.jsonl").exists()


# -- the plot ----------------------------------------------------------------------------------
def test_plot_axes_keep_few_values_and_bin_many():
    from canbench.tools.sweep.plot import axis_labels

    assert axis_labels(["cube", "sphere", "cube"]) == (["cube", "sphere"], [0, 1, 0])
    assert axis_labels([0.5, 0.1, 0.5]) == (["0.1", "0.5"], [1, 0, 1])
    labels, index = axis_labels([i / 99 for i in range(100)])
    assert len(labels) == 8 and index[0] == 0 and index[-1] == 7
    assert sorted(index) == index


def test_failure_reasons_name_the_status_or_the_false_outcome():
    from canbench.tools.sweep.plot import default_success_field, failure_reason

    rows = [
        {"status": "ok", "result.grasped": True, "result.dropped": False},
        {"status": "ok", "result.grasped": False, "result.dropped": False},
        {"status": "died", "error": "worker died (exit code 3) on each of 2 tries"},
    ]
    assert default_success_field(rows) == "result.grasped"
    reasons = [failure_reason(row, "result.grasped") for row in rows]
    assert reasons == [None, "grasped false", "died: worker died"]


def test_the_cli_plots_a_map_with_failure_reasons(tmp_path, trouble_path):
    plot = tmp_path / "map.png"
    code, text = cli(
        "sweep", TROUBLE, "--grid", "trouble=none,raise", "--range", "rate_hz=100:200:2",
        "--duration", "0.2", "--executor", "serial", "--out", str(tmp_path / "s.jsonl"),
        "--plot", str(plot),
    )  # fmt: skip
    assert code == 0 and "plot" in text
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    metric = tmp_path / "metric.png"
    code, _ = cli(
        "sweep", "demo", "--range", "rate_hz=100:300:3", "--seeds", "0-1", "--duration", "0.2",
        "--executor", "serial", "--out", str(tmp_path / "m.jsonl"), "--plot", str(metric),
        "--metric", "result.echoes",
    )  # fmt: skip
    assert code == 0 and metric.is_file()


def test_a_plot_of_a_field_no_row_has_is_one_line(tmp_path, capsys):
    code, _ = cli(
        "sweep", "demo", "--duration", "0.1", "--executor", "serial",
        "--out", str(tmp_path / "s.jsonl"), "--plot", str(tmp_path / "p.png"), "--metric", "nope",
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "no row has a number in 'nope'" in err and err.count("\n") == 1

"""The grasp envelope's definition and its judging of rows (the sweep itself is a benchmark)."""

from __future__ import annotations

import math

import pytest

from canbench.tools.benchmarks.grasp_envelope import (
    DRAW_IN_MARGIN,
    draw_in_comparison,
    draw_in_tan,
    envelope_sweeps,
    outcome,
    table,
)


def test_the_default_envelope_is_over_2000_trials_of_six_objects_and_both_grasp_types():
    trials = [t for sweep in envelope_sweeps(340).values() for t in sweep.trials()]
    assert len(trials) >= 2000
    assert {t.params["object"] for t in trials} == {
        "sphere",
        "poly12",
        "poly16",
        "cube",
        "cone",
        "bar",
    }
    ys = [t.params["y_mm"] for t in trials]
    assert min(ys) < 45 and max(ys) > 85  # inside (squeezing) and outside (acquisitive) starts
    masses = [t.params["mass_kg"] for t in trials]
    assert min(masses) >= 0.01 and max(masses) <= 1.0
    assert all(t.params["hold_s"] >= 1.0 for t in trials)


def row(**result) -> dict:
    base = {"status": "ok", "param.object": "sphere", "param.y_mm": 70.0, "param.friction": 0.8}
    base.update({f"result.{k}": v for k, v in result.items()})
    return base


@pytest.mark.parametrize(
    ("result", "word"),
    [
        ({"phase": "FIRM", "grasped": True, "false_firm": False}, "firm"),
        ({"phase": "FIRM", "grasped": False, "false_firm": True}, "FALSE FIRM"),
        ({"phase": "FAILED", "reason": "PUSHED_OUT", "false_firm": False}, "FAILED/PUSHED_OUT"),
        ({"phase": "FAILED", "reason": "NO_OBJECT", "plant_touched": True}, "UNTRUE NO_OBJECT"),
        ({"phase": "FAILED", "reason": "NO_OBJECT", "plant_touched": False}, "FAILED/NO_OBJECT"),
        ({"phase": "LOST", "reason": "DROPPED", "false_firm": True}, "FALSE FIRM"),
        ({"phase": "SQUEEZING"}, "no verdict (SQUEEZING)"),
    ],
)
def test_each_row_gets_the_outcome_the_judge_and_the_firmware_give(result, word):
    assert outcome(row(**result)) == word


def test_the_draw_in_angle_of_a_first_upper_roller_contact():
    # sphere of radius 25 mm on a 10 mm roller, centre 17.5 mm above the roller's: 30 degrees
    assert draw_in_tan("sphere", 55.0 + 17.5) == pytest.approx(math.tan(math.radians(30.0)))
    assert draw_in_tan("sphere", 50.0) is None  # inside: no nip to draw it through
    assert draw_in_tan("sphere", 55.0 + 36.0) is None  # out of reach


def test_the_table_and_the_draw_in_comparison_count_what_the_rows_say():
    tan30 = math.tan(math.radians(30.0))
    rows = [
        {**row(phase="FIRM", grasped=True), "param.friction": DRAW_IN_MARGIN * tan30 + 0.01},
        {**row(phase="FAILED", reason="PUSHED_OUT"), "param.friction": 0.9 * tan30},
    ]
    for r in rows:
        r["param.y_mm"] = 72.5
    assert "| sphere | outside | 2 | 1 (50 %) | 0 | 0 | FAILED/PUSHED_OUT 1 |" in table(rows)
    text = draw_in_comparison(rows)
    assert "mu >= 1.2 tan(theta): 1 trials, firm 1 (100.0 %)" in text
    assert "mu < tan(theta): 1 trials, firm 0 (0.0 %); FAILED/PUSHED_OUT 1" in text

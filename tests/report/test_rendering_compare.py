"""``palpsim rendering-compare --quick --json`` (issue 15)."""

from __future__ import annotations

import json

import pytest

from palpsim.cli import main
from palpsim.params import RENDERING_METHODS

pytestmark = pytest.mark.slow  # runs the rendering comparison


ROW_KEYS = {"method", "control_period_s", "max_stable_stiffness_n_per_mm",
            "felt_stiffness_error_pct", "trace_radius_error_mm", "free_space_force_n"}


def test_json_rows_and_files(tmp_path, capsys):
    out = tmp_path / "rc"
    assert main(["rendering-compare", "--quick", "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    rows = doc["rows"]
    assert {(r["method"], r["control_period_s"]) for r in rows} == \
        {(m, p) for m in RENDERING_METHODS for p in (0.005, 0.001)}
    assert len(rows) == 2 * len(RENDERING_METHODS)
    for r in rows:
        assert ROW_KEYS <= set(r)
    by = {(r["method"], r["control_period_s"]): r for r in rows}
    # the paper's law stays the paper's: about 2 N/mm at 5 ms
    assert 1.5 < by[("paper", 0.005)]["max_stable_stiffness_n_per_mm"] < 3.0
    # the chosen method reaches the targets of the issue in the quick form too
    assert by[("damped", 0.005)]["max_stable_stiffness_n_per_mm"] >= 4.0
    assert by[("damped", 0.001)]["max_stable_stiffness_n_per_mm"] >= 6.0
    assert abs(by[("damped", 0.005)]["felt_stiffness_error_pct"]) <= 10.0
    full = json.loads((out / "rendering.json").read_text())
    assert full["rows"] == rows
    assert (out / "report.md").is_file() and (out / "figures" / "z_width.png").is_file()
    text = (out / "report.md").read_text()
    assert "Quick mode" in text and "| damped | 1 ms |" in text


def test_the_target_verdicts_judge_a_made_up_table():
    """target_verdicts is the one definition of the issue's targets: on a table whose
    answers are known."""
    from palpsim.report.rendering import target_verdicts

    rows, evals = [], []
    for m in RENDERING_METHODS:
        for p, k in ((0.005, 4.5), (0.001, 7.0)):
            rows.append({"method": m, "control_period_s": p,
                         "max_stable_stiffness_n_per_mm": k if m == "damped" else 2.0,
                         "felt_stiffness_error_pct": 3.0 if m == "damped" else None,
                         "trace_stable": m == "damped", "trace_radius_error_mm": 0.2,
                         "free_space_resistance_n": 0.25})
            evals.append({"method": m, "control_period_s": p, "stiffness_n_per_mm": 2.0,
                          "trace_buzz_rms_n": 0.003})
    v = {x["method"]: x for x in target_verdicts(rows, evals)}
    assert v["damped"]["met"] == {"stable_5ms": True, "felt_5ms": True, "stable_1khz": True,
                                  "trace_1khz": True, "free_space": False}
    assert not any(v["paper"]["met"].values())
    rows[2]["felt_stiffness_error_pct"] = 12.0  # damped at 5 ms: felt 12 % off
    assert not target_verdicts(rows, evals)[1]["met"]["felt_5ms"]
    rows[2]["felt_stiffness_error_pct"] = 3.0
    rows[3]["trace_radius_error_mm"] = 0.6  # damped at 1 kHz: 0.6 mm off the surface
    assert not target_verdicts(rows, evals)[1]["met"]["trace_1khz"]
    rows[3]["trace_radius_error_mm"] = 0.2
    for r in rows[2:4]:
        r["free_space_resistance_n"] = 0.15
    v = target_verdicts(rows, evals)[1]
    assert v["met"]["free_space"] and v["all_met"]

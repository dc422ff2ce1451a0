"""The calibrated preset reproduces the paper: every row with a paper value agrees, and the
stiffness limit emerges inside (2, 3) N/mm on the simulator and in the linear analysis."""

from __future__ import annotations

import pytest

from palpsim.analysis.stability import linear_stiffness_limit
from palpsim.calibration import load_targets
from palpsim.calibration.run import predict_rows
from palpsim.experiments import registry
from palpsim.experiments.limit import simulated_stiffness_limit
from palpsim.params import preset

pytestmark = pytest.mark.slow  # runs the paper's experiments


@pytest.fixture(scope="module")
def results():
    cfg = preset()
    return {n: e.run(e.full(cfg)) for n, e in registry.EXPERIMENTS.items()}


@pytest.mark.parametrize("name", list(registry.EXPERIMENTS))
def test_every_paper_row_agrees(results, name):
    bad = [(r.setting, r.axis, r.metric, r.value) for r in results[name].rows
           if r.verdict == "differs"]
    assert not bad


def test_row_verdicts_equal_the_target_verdicts(results):
    """One definition: the experiments' rows and the calibration targets agree."""
    t = load_targets()
    fit_rows, pred_rows = predict_rows(preset(), t)
    assert all(r["holds"] for r in fit_rows), fit_rows
    assert all(r["holds"] for r in pred_rows), pred_rows


def test_stiffness_limit_inside_the_paper_bracket_and_linear_agrees():
    cfg = preset()
    sim = simulated_stiffness_limit(cfg)
    k_sim = float(sim.limit_n_per_m[0])
    k_lin = linear_stiffness_limit(cfg)
    assert 2000.0 < k_sim < 3000.0
    assert 2000.0 < k_lin < 3000.0
    assert abs(k_lin - k_sim) <= 0.15 * k_sim
    # the scan found every grid point below the limit stable
    grid = list(sim.grid_n_per_m)
    assert all(sim.grid_stable[i, 0] for i, k in enumerate(grid) if k < sim.stable_n_per_m[0])


def test_paper_values_come_only_from_the_targets(results):
    """A row shows a paper value only where a target with a paper number exists, and its
    verdict is that target's (looked up by experiment, metric and setting)."""
    from palpsim.targets import paper_target

    for res in results.values():
        for r in res.rows:
            t = paper_target(r.experiment, r.metric, r.setting)
            if t is None:
                assert r.paper_value is None and r.verdict == "n/a"
            else:
                assert r.verdict in ("agrees", "differs")
                assert r.paper_value == (t.value if t.paper_number else None)
    gain_1hz = next(r for r in results["force_sine"].rows
                    if r.metric == "gain" and r.setting == "1 Hz")
    assert gain_1hz.paper_value is None  # Fig. 8a shows tracking, the text gives no number

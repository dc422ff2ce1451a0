"""The guard on the plant's integration step (issue 19): the default step keeps every
metric the paper's experiments report within the accuracy study's tolerance of the
reference (classical RK4 at 0.01 ms, whatever the default's integrator), verdicts
included. A change of the step or the integrator
that trades accuracy for speed fails here."""

import pytest

from palpsim.experiments.accuracy import (
    REFERENCE_STEP_S,
    TOLERANCE_REL,
    compare,
    metric_deviation,
)
from palpsim.experiments.base import MetricRow
from palpsim.params import preset

pytestmark = pytest.mark.slow  # runs experiments at two plant steps


@pytest.mark.parametrize("name", ["force_step", "lump_trace"])
def test_the_default_step_keeps_the_reported_metrics_of_the_reference(name):
    cfg = preset()
    c = compare(name, cfg, cfg.controller.plant_step_s, quick=True)
    bad = [r for r in c.rows if not r["holds"]]
    assert not bad, f"{name}: rows beyond {TOLERANCE_REL:.0%} of the reference: {bad}"
    assert c.rows and all(r["verdict"] == r["verdict_reference"] for r in c.rows)


def test_the_guard_sees_a_step_that_is_too_coarse(monkeypatch):
    """The same comparison at 2.5 ms (two plant steps per controller period, the
    default integrator) must fail: a guard that passes any step guards nothing."""
    monkeypatch.setattr("palpsim.simulate.stability.check_plant_step", lambda cfg: None)
    c = compare("force_step", preset(), 2.5e-3, quick=True)
    assert not c.holds and c.worst_deviation > TOLERANCE_REL


def test_deviation_is_relative_to_the_metric_scale_and_verdicts_must_match():
    ref = [MetricRow("e", "1 N", "x", "m", 1.0, "s", None, "n/a"),
           MetricRow("e", "5 N", "x", "m", 0.01, "s", None, "n/a"),
           MetricRow("e", "1 N", "x", "ok", True, "bool", True, "agrees")]
    same = metric_deviation(ref, ref)
    assert all(r["holds"] and r["deviation"] == 0.0 for r in same)
    moved = [MetricRow("e", "1 N", "x", "m", 1.0, "s", None, "n/a"),
             MetricRow("e", "5 N", "x", "m", 0.025, "s", None, "n/a"),  # 1.5 % of scale 1
             MetricRow("e", "1 N", "x", "ok", True, "bool", True, "differs")]
    d = metric_deviation(ref, moved)
    assert d[1]["deviation"] == pytest.approx(0.015) and not d[1]["holds"]
    assert not d[2]["holds"]  # same value, another verdict
    assert REFERENCE_STEP_S < preset().controller.plant_step_s

"""Smoke runs of each experiment with durations shortened through the scenario."""

import math

import pytest

from palpsim.experiments import disturbance, force_sine, force_step, lump_trace, registry, stiffness
from palpsim.experiments.base import VERDICTS
from palpsim.params import ParameterError


def check(result, settings):
    assert set(result.recordings) == set(settings)
    assert {r.setting for r in result.rows} == set(settings)
    for r in result.rows:
        assert r.experiment == result.experiment
        assert r.verdict in VERDICTS
        assert r.axis in ("x", "y", "x-y")
        if isinstance(r.value, float):
            assert math.isfinite(r.value), r


def test_force_step_smoke():
    res = force_step.run(force_step.Scenario(duration_s=0.8))
    check(res, ["1 N", "5 N"])
    rises = [r.value for r in res.rows if r.metric == "rise_time_10_90_s"]
    assert len(rises) == 4 and all(0 < v < 0.3 for v in rises)


def test_force_sine_smoke():
    res = force_sine.run(force_sine.Scenario(duration_s=2.0, skip_s=1.0))
    check(res, ["1 Hz", "3 Hz"])
    g = [r.value for r in res.rows if r.metric == "gain" and r.setting == "1 Hz"]
    assert all(0.5 < v < 1.5 for v in g)


def test_disturbance_smoke_only_tq_changes():
    res = disturbance.run(disturbance.Scenario(duration_s=1.5, skip_s=0.5))
    check(res, ["Tq=5 ms", "Tq=7 ms", "Tq=10 ms"])
    tomls = {lab: rec.meta["config_toml"] for lab, rec in res.recordings.items()}
    diff = [set(a.splitlines()) ^ set(tomls["Tq=10 ms"].splitlines()) for a in tomls.values()]
    assert all(all(line.startswith("q_time_constant_s") for line in d) for d in diff)


def test_stiffness_smoke():
    sc = stiffness.Scenario(depth_m=0.01, push_duration_s=1.0, hold_s=0.1, tail_s=0.1,
                            sensitivity_push_durations_s=())
    res = stiffness.run(sc)
    assert set(res.recordings) == {"K=1 N/mm", "K=2 N/mm", "K=3 N/mm"}
    assert {r.metric for r in res.rows} == {"measured_stiffness_n_per_mm", "stable"}
    assert all(isinstance(r.value, bool) for r in res.rows if r.metric == "stable")


@pytest.mark.parametrize("case", ["lump", "collapse"])
def test_lump_trace_smoke(case):
    res = lump_trace.run(lump_trace.Scenario(case=case, laps=0.5, period_s=2.0,
                                             approach_s=0.5))
    assert res.experiment == {"lump": "lump_trace", "collapse": "collapse"}[case]
    metrics = {r.metric for r in res.rows}
    assert {"radius_error_mm", "max_penetration_mm", "stable"} <= metrics
    assert ("felt_stiffness_ratio" in metrics) == (case == "collapse")


def test_scenarios_validate():
    with pytest.raises(ParameterError):
        force_step.Scenario(duration_s=0.1)
    with pytest.raises(ParameterError):
        lump_trace.Scenario(case="cube")
    with pytest.raises(ParameterError, match="force_step"):
        registry.get("nope")

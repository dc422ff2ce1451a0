"""Smoke runs of each experiment with durations shortened through the scenario."""

import math

import pytest

from palpsim.experiments import disturbance, force_sine, force_step, lump_trace, registry, stiffness
from palpsim.experiments.base import VERDICTS
from palpsim.params import ParameterError

pytestmark = pytest.mark.slow  # runs every experiment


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
    t63 = [r.value for r in res.rows if r.metric == "time_to_63_s"]
    rises = [r.value for r in res.rows if r.metric == "rise_time_10_90_s"]
    assert len(t63) == 4 and len(rises) == 4
    # the calibrated preset's force loop: 63 % at 0.05 s (the fitted target, +-0.01 s);
    # the 10-90 % rise of a near-first-order response is about 2.2 T (1.6-2.2 T with
    # the small overshoot measured here)
    assert all(abs(v - 0.05) < 0.005 for v in t63), t63
    assert all(1.5 * a < b < 2.3 * a for a, b in zip(t63, rises)), (t63, rises)


def test_force_sine_smoke():
    res = force_sine.run(force_sine.Scenario(duration_s=2.0, skip_s=1.0))
    check(res, ["1 Hz", "3 Hz"])
    # a first-order lag with the loop's T = 0.05 s gives |G| = 1/sqrt(1 + (w T)^2) and a
    # lag atan(w T): 0.954 / 17.4 deg at 1 Hz, 0.729 / 43.3 deg at 3 Hz; the loop is
    # close to it (measured 0.967 / 17.9 deg and 0.776 / 48.5 deg)
    for f_hz, gain, lag in ((1.0, 0.954, 17.4), (3.0, 0.729, 43.3)):
        g = [r.value for r in res.rows if r.metric == "gain" and r.setting == f"{f_hz:g} Hz"]
        ph = [r.value for r in res.rows
              if r.metric == "phase_lag_deg" and r.setting == f"{f_hz:g} Hz"]
        assert len(g) == 2 and all(abs(v - gain) < 0.06 for v in g), (f_hz, g)
        assert len(ph) == 2 and all(abs(v - lag) < 7.0 for v in ph), (f_hz, ph)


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

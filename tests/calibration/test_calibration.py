"""Calibration: the targets file, the verdict rules, and a synthetic fit whose truth is known."""

from __future__ import annotations

import dataclasses

import pytest

from palpsim.calibration import load_targets
from palpsim.calibration.fit import evaluate, fit, parameter_std
from palpsim.params import ParameterError, preset
from palpsim.targets import parse_targets
from palpsim.targets.verdicts import holds, target_value

pytestmark = pytest.mark.slow  # runs calibrations


def test_shipped_targets_split_fit_and_predict():
    t = load_targets()
    assert {x.experiment for x in t.fit} == {"force_step", "force_sine"}
    assert {x.experiment for x in t.predict} >= {"disturbance", "stiffness", "lump_trace",
                                                   "collapse"}
    assert all(x.source and x.definition for x in t.fit + t.predict)
    assert [p.key for p in t.free] == ["controller.nominal_time_constant_s"]


def test_targets_refuse_unknown_keys_and_paths():
    doc = {"fit": [{"id": "a", "experiment": "force_step", "metric": "time_to_63_s",
                    "source": "s", "definition": "d", "value": 0.05, "tolerance": 0.01}],
           "free": [{"key": "controller.nominal_time_constant_s", "low": 0.01, "high": 0.1,
                     "kind": "design", "reason": "r"}]}
    parse_targets(doc)
    with pytest.raises(ParameterError, match="unknown key"):
        parse_targets({**doc, "fitt": []})
    bad = dict(doc, free=[dict(doc["free"][0], key="controller.no_such")])
    with pytest.raises(ParameterError, match="no such configuration parameter"):
        parse_targets(bad)
    bad = dict(doc, free=[dict(doc["free"][0], low=0.2)])
    with pytest.raises(ParameterError, match="low must be < high"):
        parse_targets(bad)


def test_parameter_std_flags_an_unseen_direction():
    import numpy as np

    jac = np.array([[2.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    s = parameter_std(jac)
    assert s[0] == pytest.approx(1 / np.sqrt(5.0))
    assert s[1] == float("inf")


def test_synthetic_fit_recovers_a_known_tpn():
    """Targets made from a configuration with a known Tpn (41 ms) are fitted back to it."""
    t = load_targets()
    base = preset()
    true_tpn = 0.041
    truth = t.configure(base, {"controller.nominal_time_constant_s": true_tpn})
    vals = evaluate([truth], t.fit)[0]
    fit_targets, col = [], 0
    for x in t.fit:
        v = float(vals[col:col + len(x.axes)].mean())
        col += len(x.axes)
        fit_targets.append(dataclasses.replace(x, value=v))
    synth = dataclasses.replace(t, fit=tuple(fit_targets))
    r = fit(base, synth, seed=3, popsize=5, maxiter=8)
    got = r.values["controller.nominal_time_constant_s"]
    assert r.identified["controller.nominal_time_constant_s"]
    # within the fit's own uncertainty and within 5 % of the truth
    assert abs(got - true_tpn) <= max(2 * r.std["controller.nominal_time_constant_s"], 1e-3)
    assert abs(got - true_tpn) <= 0.05 * true_tpn


def test_verdict_rules():
    t = {x.id: x for x in load_targets().predict}
    from palpsim.experiments.base import MetricRow

    rows = [MetricRow("disturbance", f"Tq={q} ms", "x", "residual_force_rms_n", v, "N", None,
                      "n/a") for q, v in ((5, 0.30), (7, 0.31), (10, 0.33))]
    assert holds(t["disturbance_order"], target_value(t["disturbance_order"], rows))
    rows[1] = dataclasses.replace(rows[1], value=0.29)
    assert not holds(t["disturbance_order"], target_value(t["disturbance_order"], rows))
    r3 = [MetricRow("stiffness", "K=3 N/mm", "x", "stable", True, "bool", False, "differs")]
    assert not holds(t["unstable_3"], target_value(t["unstable_3"], r3))


def test_the_fit_reproduces_the_shipped_preset_from_its_seed():
    """`palpsim calibrate`'s search, from the targets file's seed, lands on the preset."""
    t = load_targets()
    base = preset()
    r = fit(base, t)
    key = "controller.nominal_time_constant_s"
    assert r.identified[key]
    assert abs(r.values[key] - base.controller.nominal_time_constant_s) <= r.std[key]
    cfg = t.configure(base, r.values)
    assert cfg.controller.nominal_gain_n_per_v == pytest.approx(
        base.controller.nominal_gain_n_per_v, rel=r.std[key] / r.values[key])
    assert all(abs(x) <= 1.0 for x in r.scaled_residuals)  # every fit target within tolerance


def test_monte_carlo_short_form():
    """The Monte Carlo's short form: every target gets a fraction, every draw a limit."""
    from palpsim.calibration.run import monte_carlo

    t = load_targets()
    mc = monte_carlo(preset(), t, n_draws=4, seed=1)
    assert [f["id"] for f in mc["fractions"]] == [x.id for x in t.fit + t.predict]
    assert all(0.0 <= f["fraction"] <= 1.0 for f in mc["fractions"])
    assert len(mc["limits_n_per_m"]) == 4 and all(k > 0 for k in mc["limits_n_per_m"])
    assert len(mc["draws"]) == 4
    for row in mc["draws"]:  # every draw inside the assumed ranges
        assert all(a.low <= v <= a.high for a, v in zip(t.assumed, row))


def test_calibrate_command_writes_the_configuration_and_report(tmp_path):
    from palpsim.cli import main
    from palpsim.params import load_config

    out = tmp_path / "cal"
    assert main(["calibrate", "--out", str(out), "--draws", "0"]) == 0
    cfg = load_config(out / "calibrated.toml")
    base = preset()
    assert cfg.controller.nominal_time_constant_s == pytest.approx(
        base.controller.nominal_time_constant_s, rel=0.05)
    text = (out / "report.md").read_text()
    assert "## Fitted targets (Figs. 7-8)" in text
    assert "## Predicted targets (Figs. 9-11, not used by the fit)" in text
    n = len(load_targets().predict)
    assert f"{n} of {n} predicted targets hold." in text


def _synthetic_report(limit_n_per_m, mc_limits, fraction):
    import numpy as np

    from palpsim.calibration.fit import FitResult
    from palpsim.calibration.run import CalibrationReport

    key = "controller.nominal_time_constant_s"
    fr = FitResult([key], {key: 0.0597}, {key: 0.004}, {key: True}, ["a"], np.zeros(1),
                   np.zeros(1), 0.12, 100, 5, np.zeros((1, 1)))
    mc = {"n_draws": len(mc_limits), "seed": 7, "limits_n_per_m": mc_limits,
          "fractions": [{"id": "stable_2", "group": "predict", "fraction": fraction,
                         "hangs_on": "mechanics.viscous_damping_n_s_per_m",
                         "hangs_on_shift": -0.3}]}
    return CalibrationReport(preset(), fr, [], [], [], 2370.0, limit_n_per_m, monte_carlo=mc,
                             seed=7)


def test_calibration_report_sentences_follow_the_numbers(tmp_path):
    """The report's sentences are the template's words around computed values: the
    verdict on the paper's bracket, the Monte Carlo summary and its aim follow them."""
    from palpsim.calibration.run import write_report

    t = load_targets()
    lo, hi, source = t.stability_bracket_n_per_mm()
    assert (lo, hi) == (2.0, 3.0) and "Fig. 10" in source  # from the targets, with source
    write_report(_synthetic_report(2180.0, [2100.0, 2500.0, 3500.0], 0.95), t, tmp_path / "a")
    a = (tmp_path / "a" / "report.md").read_text()
    assert ": 2.18 N/mm." in a and "lies inside the paper's bracket (2, 3)" in a
    assert "inside (2, 3) N/mm in 66.7 % of the draws" in a
    assert "Every verdict holds in at least 90 % of the draws." in a
    write_report(_synthetic_report(3400.0, [1500.0, 1600.0], 0.5), t, tmp_path / "b")
    b = (tmp_path / "b" / "report.md").read_text()
    assert ": 3.4 N/mm." in b and "lies outside the paper's bracket" in b
    assert "inside (2, 3) N/mm in 0.0 % of the draws" in b
    assert "Below 90 % of the draws: stable_2." in b and "| stable_2 | predict | 50.0 % |" in b


def test_monte_carlo_on_a_local_cluster_equals_the_same_chunks_in_this_process():
    """The Monte Carlo runs on the study engine: in chunks of 2 draws on two local Dask
    workers it gives exactly what the same chunks give in this process, and its
    experiments' verdicts are those of one batch of all draws."""
    from palpsim.calibration.run import monte_carlo
    from palpsim.sweep import Engine

    t = load_targets()
    inline = monte_carlo(preset(), t, n_draws=4, seed=1, engine=Engine(), chunk_size=2)
    with Engine(workers=2) as eng:
        dask = monte_carlo(preset(), t, n_draws=4, seed=1, engine=eng, chunk_size=2)
    assert dask == inline
    whole = monte_carlo(preset(), t, n_draws=4, seed=1)
    limit_ids = {x.id for x in t.fit + t.predict if x.experiment == "stiffness"}
    assert [f for f in whole["fractions"] if f["id"] not in limit_ids] == \
        [f for f in inline["fractions"] if f["id"] not in limit_ids]

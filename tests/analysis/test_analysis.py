"""palpsim.analysis: closed-form cases, simulation cross-check, CLI (identification:
test_identify.py)."""

from __future__ import annotations

import json
import math

import control as ct
import numpy as np
import pytest

from palpsim.analysis.models import ControllerModel, PlantModel, closed_loop
from palpsim.analysis.stability import bandwidth_hz, margins, max_stable_stiffness
from palpsim.analysis.validate import cross_validate
from palpsim.params import preset

TS = 0.005


@pytest.fixture(scope="module")
def cfg():
    return preset()


# ------------------------------------------------------------------ closed form
def test_discrete_integrator_with_delay_margins():
    # L(z) = k Ts / (z (z - 1)): |L| = k Ts / (2 sin(wT/2)), phase = -pi/2 - 3 wT / 2
    k = 40.0
    lg = ct.tf([k * TS], [1, -1, 0], TS)
    m = margins(lg)
    wt = 2 * math.asin(k * TS / 2)
    assert m.phase_margin_deg == pytest.approx(math.degrees(math.pi / 2 - 1.5 * wt), rel=1e-3)
    assert m.gain_margin == pytest.approx(1 / (k * TS), rel=1e-3)  # phase -180 at wT = pi/3
    assert m.phase_crossover_hz == pytest.approx(1 / (6 * TS), rel=1e-3)
    assert m.gain_crossover_hz == pytest.approx(wt / TS / (2 * math.pi), rel=1e-3)


@pytest.mark.parametrize("n", [1, 3])
def test_delay_phase(n):
    d = ControllerModel(TS, 0.02, 29.0, 0.01, 0.0, 0.0, 30.0, extra_delay_samples=n).delay()
    w = 2 * math.pi * 7.0
    h = complex(np.squeeze(d(np.exp(1j * w * TS))))
    assert abs(h) == pytest.approx(1.0)
    assert np.angle(h * np.exp(1j * w * n * TS)) == pytest.approx(0.0, abs=1e-9)


def test_perfect_nominal_model_gives_first_order_force_loop():
    # plant == nominal model, no velocity coupling, platform clamped: fg/fd = Pn(z)/Kpn
    tpn, kpn = 0.02, 29.0
    plant = PlantModel(tpn, kpn, 0.0, 0.12, 10.0, 0.1, 1e9, 0.0)
    loop = closed_loop(plant, ControllerModel(TS, tpn, kpn, 0.01, 0.0, 0.0, 30.0))
    t = loop.with_stiffness(0.0)[0, 0]
    a = math.exp(-TS / tpn)
    # |(1-a)/(e^jwT - a)|^2 = 1/2  ->  cos(wT) = (1 + a^2 - 2 (1-a)^2) / (2 a)
    wt = math.acos((1 + a * a - 2 * (1 - a) ** 2) / (2 * a))
    assert bandwidth_hz(t) == pytest.approx(wt / TS / (2 * math.pi), rel=1e-4)


def test_stiffness_limit_affine_matches_interconnect(cfg):
    from palpsim.analysis.models import build_loop

    loop = build_loop(cfg)
    k = 300.0
    # close fr = -K x with python-control feedback and compare the poles
    s = loop.sys[1, 0]  # fr -> x
    gain = np.zeros((2, 6))
    gain[0, 1] = k  # fr = -K x; the finger intent input stays open
    cl = ct.feedback(loop.sys, ct.ss([], [], [], gain, TS), sign=-1)
    assert np.max(np.abs(cl.poles())) == pytest.approx(loop.spectral_radius(k), rel=1e-9)
    assert s.dt == TS
    # the lump's damper acts on the contact-velocity estimate v_r (output "vr")
    b = 40.0
    assert loop.sys.output_labels[5] == "vr"
    gain[0, 5] = b
    cl = ct.feedback(loop.sys, ct.ss([], [], [], gain, TS), sign=-1)
    assert np.max(np.abs(cl.poles())) == pytest.approx(loop.spectral_radius(k, b), rel=1e-9)
    assert loop.spectral_radius(k, b) != pytest.approx(loop.spectral_radius(k), rel=1e-3)


def test_compensation_lowers_limit(cfg):
    p = PlantModel.from_config(cfg)
    c = ControllerModel.from_config(cfg)
    with_comp = max_stable_stiffness(closed_loop(p, c))
    without = max_stable_stiffness(closed_loop(p, c.replace(mass_compensation_kg=0.0,
                                                          damping_compensation_n_s_per_m=0.0)))
    delayed = max_stable_stiffness(closed_loop(p, c.replace(extra_delay_samples=1)))
    assert without > with_comp > delayed > 0


# --------------------------------------------------------- against simulation
def test_cross_validation_within_15_percent(cfg):
    v = cross_validate(cfg)
    assert abs(v["linear_vs_simulated_error"]) < 0.15
    lo, hi = v["simulated_without_friction_bracket_n_per_m"]
    assert lo < hi


# ----------------------------------------------------------------------- CLI
def test_analyze_json_schema(capsys):
    from palpsim.cli import main

    assert main(["analyze", "--json", "--quick"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in ("max_stable_stiffness_n_per_mm", "min_robust_tq_s", "force_bandwidth_hz",
                "force_loop_gain_margin_db", "force_loop_phase_margin_deg",
                "colgate_max_stiffness_n_per_mm"):
        assert isinstance(res[key], float), key
    assert 0.1 < res["max_stable_stiffness_n_per_mm"] < 5.0
    assert 0 < res["min_robust_tq_s"] < res["configured_tq_s"] * 10
    assert len(res["bode"]["frequency_hz"]) == len(res["bode"]["magnitude_db"])


def test_analyze_bad_gain_ratio(capsys):
    from palpsim.cli import main

    assert main(["analyze", "--gain-ratio", "0.5"]) == 2
    assert "gain-ratio" in capsys.readouterr().err


def test_force_loop_margins_match_a_brute_force_sweep(cfg):
    """The preset force loop's margins from a dense numpy sweep of L(e^jwT), independent of
    python-control's margin code (its polynomial default gave a negative gain margin)."""
    from palpsim.analysis.models import force_loop, loop_transfer
    from palpsim.analysis.stability import is_stable

    loop = force_loop(cfg)
    assert is_stable(loop)
    lg = loop_transfer(loop.plant, loop.controller)
    ts = loop.period_s
    w = np.linspace(1e-3, math.pi / ts, 100001)[:-1]
    big_l = np.squeeze(lg(np.exp(1j * w * ts)))
    mag, ph = np.abs(big_l), np.angle(big_l)
    gc = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
    pc = np.nonzero((np.diff(np.sign(big_l.imag)) != 0) & (big_l.real[:-1] < 0))[0]
    pm = min(180.0 + np.degrees(ph[i]) for i in gc)
    gm = min(1.0 / mag[i] for i in pc)
    m = margins(lg)
    assert m.gain_margin > 1.0  # a stable loop has a positive gain margin in dB
    assert m.gain_margin == pytest.approx(gm, rel=2e-3)
    assert m.phase_margin_deg == pytest.approx(pm, abs=0.05)
    assert m.stability_margin == pytest.approx(np.min(np.abs(1.0 + big_l)), rel=1e-3)

"""palpsim.analysis.identify: exactness on the reduced model, interval coverage over many
seeds, the high-fidelity hand test, runtime (Excitation) recordings, bad recordings, CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpsim.analysis.identify import (
    apply_identified,
    identified_toml,
    identify,
    make_excitation_recording,
    make_test_recording,
    simulate_reduced_recording,
)
from palpsim.analysis.models import PlantModel
from palpsim.control import Excitation
from palpsim.params import ParameterError, load_config, loads_config, preset
from palpsim.plant.linearize import linearize
from palpsim.recording import Recording
from palpsim.runtime.rtcheck import config_for_rate

pytestmark = pytest.mark.slow  # simulates identification runs


EQ1 = ("time_constant_s", "gain_n_per_v", "velocity_gain_n_s_per_m", "gain_rate_n_per_s_v")
EQ2 = ("moving_mass_kg", "viscous_damping_n_s_per_m")


@pytest.fixture(scope="module")
def cfg():
    return preset()


def _reduced_truth(p: PlantModel) -> dict[str, float]:
    return {"time_constant_s": p.time_constant_s, "gain_n_per_v": p.gain_n_per_v,
            "velocity_gain_n_s_per_m": p.velocity_gain_n_s_per_m,
            "gain_rate_n_per_s_v": p.gain_n_per_v / p.time_constant_s,
            "moving_mass_kg": p.mass_kg, "viscous_damping_n_s_per_m": p.damping_n_s_per_m}


def _lin_truth(cfg) -> dict[str, float]:
    lin = linearize(cfg)
    return {"time_constant_s": lin.time_constant_s, "gain_n_per_v": lin.gain_n_per_v,
            "velocity_gain_n_s_per_m": lin.velocity_gain_n_s_per_m,
            "gain_rate_n_per_s_v": lin.gain_rate_n_per_s_v}


# ---------------------------------------------------------------- reduced model
def test_identify_reduced_round_trip():
    """Another plant than the preset: each estimate within 1.5 of its 95 % half-widths
    (3 sigma; the coverage itself is tested below) and a few per cent precise."""
    p = PlantModel(0.18, 250.0, 80.0, 0.15, 8.0, 0.1, 3000.0, 30.0)
    r = identify(simulate_reduced_recording(p, 12.0, seed=3))
    for name, val in _reduced_truth(p).items():
        e = getattr(r, name)
        assert e.identified, name
        assert abs(e.value - val) <= 1.5 * e.ci95, (name, e, val)
        assert 0 < e.ci95 < 0.05 * abs(val), name


def test_noise_free_reduced_recording_is_fitted_exactly(cfg):
    """Without noise and with a fine encoder Eq. (1) is recovered to 1e-5: the held
    command's zero-order-hold equivalent is exact (the hold's half-period delay alone,
    without the images it aliases, leaves Tp and Kp 1e-3 off at 5 ms)."""
    p = PlantModel.from_config(cfg, grip=True, spool=False, accel="ideal")
    rec = simulate_reduced_recording(p, 12.0, force_noise_n=0.0, sensor_noise_n=0.0,
                                     encoder_resolution_m=1e-9)
    r = identify(rec)
    truth = _reduced_truth(p)
    for name in EQ1:
        assert getattr(r, name).value == pytest.approx(truth[name], rel=1e-5), name
    # Eq. (2): the reduced simulation holds the hand over 1/20 of a period
    for name in EQ2:
        assert getattr(r, name).value == pytest.approx(truth[name], rel=3e-3), name


@pytest.mark.parametrize("period_s, draws", [(0.005, 200), (0.001, 100)])
def test_95_percent_intervals_cover_the_truth(cfg, period_s, draws):
    """Empirical coverage of the 95 % intervals over many seeds of the reduced model
    (parameters known exactly), and their width against the seeds' scatter.

    Coverage: with p = 0.95 the number of misses in n draws is binomial (mean 0.05 n,
    sd sqrt(0.0475 n)); at least 88 % covered (n = 200: <= 24 misses, 4.5 sd above the
    mean 10) or 86 % (n = 100: <= 14 misses, 4.1 sd above 5) fails a correct estimator
    with probability below 1e-3 per parameter, and an interval too narrow by 1.4x
    (coverage ~83 %) with probability above 0.9. Width: an interval 1.4x too wide
    covers ~99.5 %, which coverage alone cannot refuse, so the seeds' standard
    deviation over the mean claimed sigma must lie in [0.7, 1.35] (its own sampling
    error is about 1 / sqrt(2 n) = 5-7 %). Measured: coverage 0.915-0.965 (5 ms) and
    0.93-0.98 (1 ms) over Tp, Kp, Kv, Kp/Tp, m, b, ratios 0.94-1.07 and 0.86-1.10.
    """
    p = PlantModel.from_config(cfg, grip=True, spool=False, accel="ideal")
    truth = _reduced_truth(p)
    est = {k: [] for k in truth}
    for seed in range(draws):
        r = identify(simulate_reduced_recording(p, 8.0, period_s=period_s, seed=seed))
        for k in truth:
            e = getattr(r, k)
            est[k].append((e.value, e.ci95))
    min_cover = 0.88 if draws >= 200 else 0.86
    for k, val in truth.items():
        a = np.array(est[k])
        cover = float(np.mean(np.abs(a[:, 0] - val) <= a[:, 1]))
        ratio = float(np.std(a[:, 0]) / np.mean(a[:, 1] / 1.959963984540054))
        assert cover >= min_cover, (k, cover)
        assert 0.7 <= ratio <= 1.35, (k, ratio)


# ---------------------------------------------------------- high-fidelity hand test
@pytest.fixture(scope="module")
def hand_ident(cfg):
    return identify(make_test_recording(cfg, duration_s=12.0))


def test_hand_test_mass_is_the_configured_one(cfg, hand_ident):
    """The hand test's mass: 0.162 +- 0.004 kg for 0.12 kg once, from the simulated hand
    (see make_test_recording); now its interval holds the configured mass."""
    m = hand_ident.moving_mass_kg
    assert m.identified
    assert m.contains(cfg.mechanics.moving_mass_kg), m
    assert m.ci95 < 0.05 * cfg.mechanics.moving_mass_kg
    applied = apply_identified(cfg, hand_ident)
    assert applied.controller.mass_compensation_kg == m.value


def test_hand_test_matches_linearize(cfg, hand_ident):
    for name, val in _lin_truth(cfg).items():
        e = getattr(hand_ident, name)
        assert e.contains(val), (name, e, val)
        assert e.ci95 < 0.04 * val, name
    # b: the friction model moves it by more than its interval (Stribeck friction in the
    # simulator): it must then be flagged, never identified and wrong
    b = hand_ident.viscous_damping_n_s_per_m
    assert not b.identified or b.contains(cfg.mechanics.viscous_damping_n_s_per_m), b
    if not b.identified:
        assert any("viscous_damping_n_s_per_m" in n for n in hand_ident.notes)
        applied = apply_identified(cfg, hand_ident)
        assert applied.mechanics.viscous_damping_n_s_per_m == \
            cfg.mechanics.viscous_damping_n_s_per_m


# ------------------------------------------------- runtime recordings (Excitation)
@pytest.fixture(scope="module", params=[0.005, 0.001], ids=["5ms", "1ms"])
def excitation_run(request, tmp_path_factory):
    c = config_for_rate(preset(), 1.0 / request.param)
    path = tmp_path_factory.mktemp("exc") / "excitation.h5"
    exc = Excitation(c)
    rec = make_excitation_recording(c, path, excitation=exc)
    return c, exc, rec, path


def test_excitation_recording_contains_the_linearisation(excitation_run):
    """Done when: the default Excitation on the simulated device (free platform, through
    the real-time loop) gives Tp, Kp, Kv (and Kp/Tp) whose 95 % intervals hold the
    simulator's linearisation at the null, at 5 ms and at 1 ms."""
    c, exc, rec, _ = excitation_run
    r = identify(rec, free_platform=True)
    assert r.time_channel == "device_time_s"
    assert r.start_s == pytest.approx(exc.settle_s)  # the capture transient is left out
    assert r.spool_natural_frequency_hz == c.valve.spool_natural_frequency_hz
    for name, val in _lin_truth(c).items():
        e = getattr(r, name)
        assert e.identified, name
        assert e.contains(val), (name, e, val)
    # a free platform pins Kp/Tp, its scale only weakly (module notes): measured
    # +-0.7 % / +-0.3 % and +-15 % / +-7 % at 5 / 1 ms
    assert r.gain_rate_n_per_s_v.ci95 < 0.015 * r.gain_rate_n_per_s_v.value
    assert r.time_constant_s.ci95 < 0.25 * r.time_constant_s.value


def test_excitation_recording_mass_and_damping_are_not_claimed(excitation_run):
    """On a free platform friction is as large as b v: the friction model moves m and b
    beyond their intervals, so neither is identified, and nothing of them is applied."""
    c, _, rec, _ = excitation_run
    r = identify(rec, free_platform=True)
    for name in EQ2:
        assert not getattr(r, name).identified, name
        assert any(name in n for n in r.notes), name
    out = apply_identified(c, r)
    assert out.mechanics == c.mechanics
    assert out.controller.mass_compensation_kg == c.controller.mass_compensation_kg
    assert out.controller.nominal_gain_n_per_v == pytest.approx(
        c.controller.nominal_time_constant_s * r.gain_rate_n_per_s_v.value)
    text = identified_toml(c, r, source="x.h5")
    assert "NOT IDENTIFIED" in text and "applied: controller.nominal_gain_n_per_v" in text
    assert "mechanics.moving_mass_kg" not in text.split("applied:")[1].splitlines()[0]
    assert loads_config(text).mechanics == c.mechanics


def test_runtime_recording_needs_the_free_platform_declared(excitation_run):
    _, _, rec, _ = excitation_run
    assert np.isnan(rec["force_sensor_n"]).all()  # SimDevice has no force sensor
    with pytest.raises(ParameterError, match="NaN throughout.*free_platform=True"):
        identify(rec)


def test_force_from_the_pressures_is_the_measured_force(excitation_run):
    """Without measured_force_n the force comes from the recorded pressures and the
    recording's areas (the one formula): the same fit."""
    _, _, rec, _ = excitation_run
    a = identify(rec, free_platform=True)
    ch = {k: v for k, v in rec.channels.items() if k != "measured_force_n"}
    b = identify(Recording(rec.time_s, ch, rec.units, rec.meta), free_platform=True)
    assert b.force_channel == "head_pressure_pa, rod_pressure_pa"
    for name in EQ1 + EQ2:
        assert getattr(b, name).value == pytest.approx(getattr(a, name).value, rel=1e-9)


def test_missed_slots_are_refused(excitation_run):
    _, _, rec, _ = excitation_run
    dev_t = rec["device_time_s"].copy()
    dev_t[len(dev_t) // 2:] += 2 * (dev_t[1] - dev_t[0])  # two slots lost mid-test
    ch = dict(rec.channels, device_time_s=dev_t)
    with pytest.raises(ParameterError, match="irregular sample interval"):
        identify(Recording(rec.time_s, ch, rec.units, rec.meta), free_platform=True)


def test_closed_loop_recording_without_excitation_is_refused(tmp_path):
    """What ``palpsim run --record`` writes with the ForceController: no open-loop test
    in it, so no fit (the force sensor is NaN, and the loop is closed)."""
    from palpsim.analysis.identify import PacedSimClock
    from palpsim.assemble import sim_system
    from palpsim.recording import load_recording
    from palpsim.runtime.rtcheck import run_system

    c = preset()
    s = sim_system(c)
    path = tmp_path / "run.h5"
    out = run_system(c, s.device, s.controller, s.supervisor, 3.0, path, realtime=False,
                     clock=PacedSimClock(), max_lateness_s=None)
    assert out["fault"] is None
    rec = load_recording(path)
    with pytest.raises(ParameterError, match="free_platform"):
        identify(rec)
    with pytest.raises(ParameterError, match="non-physical|no usable excitation"):
        identify(rec, free_platform=True)


# -------------------------------------------------------------- bad recordings
def _rec():
    p = PlantModel(0.2, 300.0, 100.0, 0.12, 10.0, 0.1, 3000.0, 30.0)
    return simulate_reduced_recording(p, 4.0)


def test_bad_recording_missing_channel():
    rec = _rec()
    del rec.channels["force_sensor_n"]
    with pytest.raises(ParameterError, match="missing channel.*force_sensor_n"):
        identify(rec)


def test_bad_recording_nan():
    rec = _rec()
    rec.channels["valve_voltage_v"][10, 0] = np.nan
    with pytest.raises(ParameterError, match="valve_voltage_v.*NaN"):
        identify(rec)


def test_bad_recording_too_short():
    with pytest.raises(ParameterError, match="too few samples"):
        identify(_rec().window(0.0, 0.5))


def test_bad_recording_no_excitation():
    rec = _rec()
    rec.channels["valve_voltage_v"][:] = 5.0
    with pytest.raises(ParameterError, match="no excitation"):
        identify(rec)


@pytest.mark.parametrize("kw, needle", [({"cutoff_hz": 150.0}, "cutoff_hz"),
                                        ({"spool_natural_frequency_hz": -1.0}, "spool"),
                                        ({"start_s": 3.9}, "too few samples")])
def test_bad_arguments(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        identify(_rec(), **kw)


# ----------------------------------------------------------------------- CLI
def test_identify_cli_round_trip(tmp_path, capsys):
    from palpsim.cli import main

    rec = tmp_path / "chirp.h5"
    assert main(["identify", "--make-test-recording", str(rec)]) == 0
    out = tmp_path / "identified.toml"
    assert main(["identify", str(rec), "--out", str(out)]) == 0
    cfg = load_config(out)
    lin = linearize(preset())
    assert cfg.controller.nominal_gain_n_per_v == pytest.approx(
        cfg.controller.nominal_time_constant_s * lin.gain_rate_n_per_s_v, rel=0.02)
    assert cfg.mechanics.moving_mass_kg == pytest.approx(
        preset().mechanics.moving_mass_kg, rel=0.05)
    assert "time_constant_s" in out.read_text()


def test_identify_cli_free_platform(excitation_run, tmp_path, capsys):
    from palpsim.cli import main

    c, _, _, path = excitation_run
    assert main(["identify", str(path)]) == 2
    assert "--free-platform" in capsys.readouterr().err
    out = tmp_path / "identified.toml"
    assert main(["identify", str(path), "--free-platform", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "moving_mass_kg" in text and "NOT IDENTIFIED" in text
    got = load_config(out)
    assert got.mechanics == c.mechanics
    assert got.controller.nominal_gain_n_per_v == pytest.approx(
        c.controller.nominal_time_constant_s * linearize(c).gain_rate_n_per_s_v, rel=0.015)


def test_identify_cli_json(excitation_run, capsys):
    import json

    from palpsim.cli import main

    _, _, _, path = excitation_run
    assert main(["identify", str(path), "--free-platform", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["free_platform"] is True and d["moving_mass_kg"]["identified"] is False
    assert math.isfinite(d["gain_rate_n_per_s_v"]["value"])


def test_identify_cli_missing_file(tmp_path, capsys):
    from palpsim.cli import main

    assert main(["identify", str(tmp_path / "nope.h5")]) == 2
    assert "no such recording" in capsys.readouterr().err

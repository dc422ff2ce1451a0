"""palpsim.control.Excitation: the controller contract, validation, the signal, and a run
in the real-time loop on the simulated device."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpsim.control import Excitation, ForceController
from palpsim.control.excitation import log_sweep_phase_rad
from palpsim.layout import HEAD_PRESSURE, POSITION, ROD_PRESSURE
from palpsim.messages import Measurement
from palpsim.params import ParameterError, preset
from palpsim.plant.linearize import linearize


@pytest.fixture(scope="module")
def cfg():
    return preset()


def _meas(cfg, x=0.0, p1=2.8e5, p2=None):
    m = Measurement(cfg.n_axes)
    m.data[:] = 0.0
    m.data[HEAD_PRESSURE] = p1
    m.data[ROD_PRESSURE] = cfg.pneumatic.rod_pressure_pa if p2 is None else p2
    m.data[POSITION] = x
    m.data[4] = np.nan  # no force sensor
    return m


def _run(exc, cfg, n, x=0.0):
    out = []
    for _ in range(n):
        out.append(exc.step(_meas(cfg, x=x), None).valve_voltage_v.copy())
    return np.array(out)


@pytest.mark.parametrize("kw, name", [
    ({"axis": 2}, "axis"), ({"amplitude_v": 0.0}, "amplitude_v"),
    ({"amplitude_v": 0.5}, "amplitude_v"), ({"start_frequency_hz": 30.0}, "start_frequency_hz"),
    ({"stop_frequency_hz": 50.0}, "stop_frequency_hz"),  # above a tenth of 200 Hz
    ({"hold_bandwidth_hz": 0.5}, "hold_bandwidth_hz"),  # not well below 1 Hz
    ({"capture_bandwidth_hz": 0.1}, "capture_bandwidth_hz"), ({"sweep_s": -1.0}, "sweep_s"),
    ({"null_voltage_v": 11.0}, "null_voltage_v"), ({"limit_v": 6.0}, "limit_v"),
    ({"hold_position_m": 0.02}, "hold_position_m"), ({"amplitude_v": math.nan}, "amplitude_v"),
    ({"settle_s": "4"}, "settle_s"),
])
def test_parameters_are_validated(cfg, kw, name):
    with pytest.raises(ParameterError, match=name):
        Excitation(cfg, **kw)


def test_force_n_is_the_force_controllers(cfg):
    """force_n is fg = p1 A1 - p2 A2 - p_atm A_rod from the pressures, as the
    ForceController computes it (the same function), so the loop records it."""
    exc, fc = Excitation(cfg), ForceController(cfg)
    m = _meas(cfg, p1=np.array([2.6e5, 3.1e5]), p2=np.array([3.0e5, 3.02e5]))
    exc.step(m, None)
    fc.step(m, None)
    np.testing.assert_allclose(exc.force_n, fc.force_n, rtol=1e-12, atol=1e-12)
    assert not np.allclose(exc.force_n, 0.0)


def test_pure_and_reset_starts_over(cfg):
    exc = Excitation(cfg, settle_s=0.1)
    a = _run(exc, cfg, 600, x=1e-3)
    exc.reset()
    b = _run(exc, cfg, 600, x=1e-3)
    np.testing.assert_array_equal(a, b)
    assert np.ptp(a[:, 0]) > 0


def test_command_is_the_d_a_output_within_the_limit(cfg):
    exc = Excitation(cfg)  # capture gains first: far off, the integrator saturates
    dac = cfg.dac
    for x in (0.0, 0.02, -0.02):  # at the hold position and far off it
        exc.reset()
        u = _run(exc, cfg, 2000, x=x)
        steps = (u - dac.min_voltage_v) / dac.lsb_v
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
        assert np.all(np.abs(u - exc.null_voltage_v) <= exc.limit_v + dac.lsb_v / 2)
    # far off the hold position both axes are driven back to the limit
    assert u[-1, 0] == pytest.approx(exc.null_voltage_v + exc.limit_v, abs=dac.lsb_v)


def test_chirp_only_on_the_excited_axis(cfg):
    """At the hold position the PI does nothing: the excited axis carries the chirp (its
    amplitude within one D/A step), the other axis the null."""
    exc = Excitation(cfg, axis=1, settle_s=0.0, fade_s=0.0)
    u = _run(exc, cfg, 4000)
    lsb = cfg.dac.lsb_v
    assert np.ptp(u[:, 0]) <= lsb
    assert np.max(np.abs(u[:, 1] - exc.null_voltage_v)) == pytest.approx(exc.amplitude_v,
                                                                         abs=lsb)


def test_capture_phase_has_no_chirp(cfg):
    exc = Excitation(cfg)
    n = int(exc.settle_s / exc.period_s)
    u = _run(exc, cfg, n)
    assert np.ptp(u) <= cfg.dac.lsb_v  # the null guess, held
    assert exc.blend(exc.settle_s - 1e-9) == 0.0 and exc.blend(exc.settle_s + exc.fade_s) == 1.0


def test_log_sweep_is_continuous_and_spans_the_band():
    f0, f1, sweep = 1.0, 20.0, 30.0
    dt = 1e-4
    t = np.arange(0.0, 4 * sweep, dt)
    ph = log_sweep_phase_rad(t, f0, f1, sweep)
    f = np.diff(np.unwrap(ph)) / (2 * np.pi * dt)  # instantaneous frequency
    assert f.min() == pytest.approx(f0, rel=1e-3) and f.max() == pytest.approx(f1, rel=1e-3)
    i = np.searchsorted(t, [0.0, sweep, 2 * sweep, 3 * sweep])
    np.testing.assert_allclose(f[np.minimum(i, len(f) - 1)], [f0, f1, f0, f1], rtol=2e-3)
    assert np.max(np.abs(np.diff(f))) < 1e-3 * f1  # no jump in frequency
    assert np.max(np.abs(np.diff(np.cos(ph)))) < 2 * np.pi * f1 * dt * 1.01  # nor in value


def test_hold_gains_follow_the_bandwidths(cfg):
    exc = Excitation(cfg)
    g = Excitation.velocity_gain_m_per_s_v(cfg)
    lin = linearize(cfg)
    assert g == pytest.approx(lin.gain_n_per_v / (lin.velocity_gain_n_s_per_m
                                                  + cfg.mechanics.viscous_damping_n_s_per_m))
    k = exc.hold_gains
    assert k["hold_gain_v_per_m"] * g == pytest.approx(2 * math.pi * exc.hold_bandwidth_hz)
    assert k["capture_gain_v_per_m"] * g == pytest.approx(2 * math.pi * exc.capture_bandwidth_hz)


def test_finds_the_null_in_the_real_time_loop(cfg, tmp_path):
    """On the simulated device (whose null is 40 mV below the 5 V neutral it starts
    from) the capture finds the null and centres the free platform, through the loop and
    supervisor a rig uses; the recording has what identify reads."""
    from palpsim.analysis.identify import make_excitation_recording

    exc = Excitation(cfg)
    rec = make_excitation_recording(cfg, tmp_path / "e.h5", exc.settle_s + 2.0, excitation=exc)
    null = linearize(cfg).null_voltage_v
    assert abs(cfg.valve.neutral_voltage_v - null) > 0.03
    np.testing.assert_allclose(exc.null_estimate_v, null, atol=1e-3)
    x = rec["encoder_position_m"]
    late = (rec.time_s > exc.settle_s - 1.0) & (rec.time_s < exc.settle_s)
    assert np.max(np.abs(x[late])) < 1e-3
    for ch in ("measured_force_n", "valve_voltage_v", "device_time_s", "force_sensor_n"):
        assert ch in rec
    assert rec.meta["excitation_start_s"] == exc.settle_s
    assert rec.meta["controller"] == "Excitation"

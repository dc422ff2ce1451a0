"""Metric functions against synthetic signals with known answers."""

import math

import numpy as np
import pytest

from palpsim.experiments import metrics as m

DT = 0.001


def first_order_step(tau, t_step=0.2, final=2.0, t_end=1.0):
    t = np.arange(0, t_end, DT)
    y = np.where(t >= t_step, final * (1 - np.exp(-(t - t_step) / tau)), 0.0)
    return t, y


@pytest.mark.parametrize("tau", [0.01, 0.023, 0.05])
def test_first_order_rise_time_and_time_constant(tau):
    t, y = first_order_step(tau)
    assert m.rise_time_10_90_s(t, y, 0.2, 0.0, 2.0) == pytest.approx(tau * math.log(9), rel=2e-3)
    assert m.time_to_63_s(t, y, 0.2, 0.0, 2.0) == pytest.approx(tau, rel=2e-3, abs=DT / 10)
    assert m.overshoot_pct(t, y, 0.2, 0.0, 2.0) == 0.0
    assert m.steady_state_error_n(t, y, 2.0) == pytest.approx(0.0, abs=1e-4)


def test_second_order_overshoot():
    zeta, wn = 0.4, 60.0
    t = np.arange(0, 1, DT)
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2)
                                      * np.sin(wd * t))
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert m.overshoot_pct(t, y, 0.0, 0.0, 1.0) == pytest.approx(expected, rel=1e-3)


def test_step_that_never_arrives_is_nan():
    t, y = first_order_step(0.02, final=0.5)
    assert math.isnan(m.rise_time_10_90_s(t, y, 0.2, 0.0, 2.0))


@pytest.mark.parametrize("lag_deg", [0.0, 10.0, 50.0, 120.0, -30.0])
def test_phase_lag_and_gain_of_shifted_sine(lag_deg):
    f = 3.0
    t = np.arange(0, 2, DT)
    ref = 1.0 + 2.0 * np.sin(2 * np.pi * f * t)
    y = 0.5 + 1.4 * np.sin(2 * np.pi * f * t - math.radians(lag_deg))
    assert m.phase_lag_deg(t, ref, y, f) == pytest.approx(lag_deg, abs=1e-6)
    assert m.gain(t, ref, y, f) == pytest.approx(0.7, rel=1e-9)
    amp, _, off = m.fit_sinusoid(t, y, f)
    assert (amp, off) == (pytest.approx(1.4), pytest.approx(0.5))


def test_residual_force():
    r = np.array([0.0, 1.0, -2.0, 1.0])
    assert m.residual_force_rms_n(r + 3.0, np.full(4, 3.0)) == pytest.approx(math.sqrt(1.5))
    assert m.residual_force_peak_n(r, np.zeros(4)) == 2.0


def test_measured_stiffness_uses_contact_part_only():
    x = np.linspace(-0.02, 0.0, 2001)  # m
    wall = -0.015
    f = np.where(x > wall, 2000.0 * (x - wall), 0.0) + 0.3  # a friction-like offset
    assert m.measured_stiffness_n_per_mm(x, f, wall) == pytest.approx(2.0, rel=1e-9)
    assert m.linear_slope([1.0, 2.0, 3.0], [2.0, 4.0, 6.0]) == pytest.approx(2.0)
    assert math.isnan(m.measured_stiffness_n_per_mm(x, f, 0.01))


def test_highpass_removes_slow_motion():
    t = np.arange(0, 4, 0.005)
    slow = np.sin(2 * np.pi * 0.5 * t)
    assert np.sqrt(np.mean(m.highpass(slow, 0.005, 3.0)[100:-100] ** 2)) < 0.05


def test_trace_metrics_on_a_circle():
    th = np.linspace(0, 2 * np.pi, 400)
    p = np.column_stack([0.009 * np.cos(th) + 0.001, 0.009 * np.sin(th)])
    assert m.radius_error_mm(p, (0.001, 0.0), 0.010) == pytest.approx(1.0)
    assert m.max_penetration_mm(p, (0.001, 0.0), 0.010) == pytest.approx(1.0)
    assert m.max_penetration_mm(p * 0 + 0.02, (0.0, 0.0), 0.010) == 0.0


def test_felt_stiffness_ratio():
    d = np.linspace(0, 0.003, 100)
    soft = np.arange(100) % 2 == 0
    f = np.where(soft, 1000.0, 2000.0) * d
    ratio, ks, kh = m.felt_stiffness_ratio(d, f, soft)
    assert (ratio, ks, kh) == (pytest.approx(0.5), pytest.approx(1000.0), pytest.approx(2000.0))
    assert math.isnan(m.felt_stiffness_ratio(d * 0, f, soft)[0])

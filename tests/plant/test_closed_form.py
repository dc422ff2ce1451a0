"""Closed-form checks of the plant models and the reduced closed loop."""

import dataclasses
import math

import numpy as np
import pytest

from palpsim.control.dob import controller_consts
from palpsim.layout import (
    N_CONTROL_STATE,
    PC_A1,
    PC_B,
    PC_CQ,
    PC_HALF_STROKE,
    PC_INV_1MB,
    PC_LAM_SLOPE,
    PC_PATM,
    PC_PS,
    PC_RLAM,
    PC_RT,
    PC_V0,
)
from palpsim.params import preset
from palpsim.plant.hifi import (
    chamber_dp1_dt,
    edge_flow_kg_per_s,
    equilibrium_head_pressure_pa,
    force_range_n,
    plant_consts,
)
from palpsim.plant.reduced import ReducedAxis
from palpsim.simulate.reduced import reduced_loop_matrices, run_reduced_loop


def _reduced_loop(cfg, axis, fd, x0=0.0):
    n = len(fd)
    xs = np.zeros((3, 1))
    xs[1, 0] = x0
    cs = np.zeros((1, N_CONTROL_STATE, 1))
    rec = np.zeros((n, 3, 1))
    ad, bd = reduced_loop_matrices([axis], cfg.controller.control_period_s)
    run_reduced_loop(ad, bd, controller_consts(cfg)[:, None], xs, cs, fd[:, None],
                     np.zeros((n, 1)), n, rec)
    return rec[:, :, 0]


def test_dob_with_exact_nominal_plant_gives_first_order_response():
    """If the plant equals the nominal model (and motion has no influence, Kv = 0), the
    DOB loop is exactly the nominal first-order lag: fg[k] = 1 - a^k for a unit step."""
    cfg = preset()
    ct = cfg.controller
    axis = dataclasses.replace(ReducedAxis.from_config(cfg),
                               time_constant_s=ct.nominal_time_constant_s,
                               gain_n_per_v=ct.nominal_gain_n_per_v, velocity_gain_n_s_per_m=0.0)
    n = 60
    rec = _reduced_loop(cfg, axis, np.ones(n))
    a = math.exp(-ct.control_period_s / ct.nominal_time_constant_s)
    k = np.arange(n)
    np.testing.assert_allclose(rec[:, 0], 1.0 - a**k, atol=1e-9)


def test_mechanics_damped_oscillation():
    """With no force (Kp = Kv = 0) the platform held by the finger is a damped oscillator."""
    cfg = preset()
    axis = dataclasses.replace(ReducedAxis.from_config(cfg), gain_n_per_v=0.0,
                               velocity_gain_n_s_per_m=0.0)
    n = 200
    x0 = 1e-3
    rec = _reduced_loop(cfg, axis, np.zeros(n), x0=x0)
    m, b = axis.mass_kg, axis.damping_n_s_per_m + axis.finger_damping_n_s_per_m
    k = axis.finger_stiffness_n_per_m
    wn = math.sqrt(k / m)
    zeta = b / (2 * math.sqrt(k * m))
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.arange(n) * cfg.controller.control_period_s
    x = x0 * np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    np.testing.assert_allclose(rec[:, 1], x, atol=1e-9)
    assert zeta < 1.0  # it does oscillate: the check above is not trivial


def test_force_range_and_null_pressure_match_physics_notes():
    cfg = preset()
    fmin, fmax = force_range_n(cfg)
    assert fmin == pytest.approx(-12.2, abs=0.3)
    assert fmax == pytest.approx(15.0, abs=0.3)
    p0 = equilibrium_head_pressure_pa(cfg, 0.0)
    assert p0 == pytest.approx(281e3, rel=0.01)
    assert equilibrium_head_pressure_pa(cfg, 1.0) - p0 == pytest.approx(14.7e3, rel=0.01)


def test_edge_flow_is_continuous_and_choked():
    pc = plant_consts(preset())
    args = (pc[PC_B], pc[PC_INV_1MB], pc[PC_RLAM], pc[PC_LAM_SLOPE])
    cq = pc[PC_CQ]
    pu = 5e5
    # choked below the critical ratio: flow independent of pd
    m1 = edge_flow_kg_per_s(cq, 1.0, pu, 0.1 * pu, *args)
    m2 = edge_flow_kg_per_s(cq, 1.0, pu, 0.25 * pu, *args)
    assert m1 == pytest.approx(m2)
    # smooth at the laminar junction and zero (sign change) through r = 1
    r = pc[PC_RLAM]
    lo = edge_flow_kg_per_s(cq, 1.0, pu, pu * (r - 1e-9), *args)
    hi = edge_flow_kg_per_s(cq, 1.0, pu, pu * (r + 1e-9), *args)
    assert lo == pytest.approx(hi, rel=1e-5)
    assert edge_flow_kg_per_s(cq, 1.0, pu, pu, *args) == 0.0
    assert edge_flow_kg_per_s(cq, 1.0, pu * 0.99, pu, *args) < 0.0


def _integrate_chamber(cfg, s, x_of_t, v_of_t, t_end=0.2, h=1e-5):
    pc = plant_consts(cfg)[:, None]
    p = equilibrium_head_pressure_pa(cfg, 0.0)
    args = (pc[PC_B, 0], pc[PC_INV_1MB, 0], pc[PC_RLAM, 0], pc[PC_LAM_SLOPE, 0])
    eps = cfg.valve.underlap
    o_in = min(max(s + eps, 0.0), 1.0)
    o_out = min(max(-s + eps, 0.0), 1.0)
    mass_in = 0.0
    out = []
    t = 0.0
    for _ in range(int(t_end / h)):
        def f(tt, pp):
            return chamber_dp1_dt(pc, 0, pp, s, x_of_t(tt), v_of_t(tt))

        def mdot(tt, pp):
            return (edge_flow_kg_per_s(pc[PC_CQ, 0], o_in, pc[PC_PS, 0], pp, *args)
                    - edge_flow_kg_per_s(pc[PC_CQ, 0], o_out, pp, pc[PC_PATM, 0], *args))

        k1 = f(t, p)
        k2 = f(t + h / 2, p + h / 2 * k1)
        k3 = f(t + h / 2, p + h / 2 * k2)
        k4 = f(t + h, p + h * k3)
        m1 = mdot(t, p)
        m2 = mdot(t + h / 2, p + h / 2 * k1)
        m3 = mdot(t + h / 2, p + h / 2 * k2)
        m4 = mdot(t + h, p + h * k3)
        p += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        mass_in += h / 6 * (m1 + 2 * m2 + 2 * m3 + m4)
        t += h
        vol = pc[PC_V0, 0] + pc[PC_A1, 0] * (pc[PC_HALF_STROKE, 0] + x_of_t(t))
        out.append((p, vol, mass_in))
    return np.array(out), pc[PC_RT, 0]


def test_chamber_mass_conservation_isothermal():
    """With all exponents 1 the chamber holds m = p V / (R T): its change equals the
    integrated valve mass flow, while the piston moves."""
    cfg = preset()
    cfg = cfg.replace(pneumatic=cfg.pneumatic.replace(filling_exponent=1.0, venting_exponent=1.0,
                                                      work_exponent=1.0))
    w = 2 * math.pi * 3.0
    res, rt = _integrate_chamber(cfg, 0.05, lambda t: 0.01 * math.sin(w * t),
                                 lambda t: 0.01 * w * math.cos(w * t))
    m_air = res[:, 0] * res[:, 1] / rt
    m0 = m_air[0] - res[0, 2]
    np.testing.assert_allclose(m_air - res[:, 2], m0, rtol=1e-6)
    assert np.ptp(res[:, 2]) > 1e-3 * m0  # mass really flowed


def test_closed_chamber_is_polytropic():
    """Valve shut (no underlap, spool centred): p V^n stays constant under compression."""
    cfg = preset()
    cfg = cfg.replace(valve=cfg.valve.replace(underlap=0.0))
    res, _ = _integrate_chamber(cfg, 0.0, lambda t: -0.05 * t, lambda t: -0.05)
    n = cfg.pneumatic.work_exponent
    inv = res[:, 0] * res[:, 1] ** n
    np.testing.assert_allclose(inv, inv[0], rtol=1e-6)
    assert res[-1, 0] > 1.2 * res[0, 0]  # it was compressed

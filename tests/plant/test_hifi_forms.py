"""The fast forms of the high-fidelity derivative equal the textbook forms.

The kernel evaluates the ISO 6358 flow without a division, friction with a
rational smooth sign, and the linear spool and accelerometer lag by their RK4
step written in closed form. These tests hold each against the plain formula.
"""

import math

import numpy as np
import pytest

from palpsim.layout import (
    PC_B,
    PC_CQ,
    PC_INV_1MB,
    PC_LAM_SLOPE,
    PC_RLAM,
)
from palpsim.params import preset
from palpsim.plant.hifi import (
    axis_derivative_c,
    consts_at,
    edge_flow_kg_per_s,
    plant_consts,
    rk4_filter_coefficients,
    rk4_linear_coefficients,
)


def _phi_textbook(r, b, rl):
    """ISO 6358 with the linear branch above rl (the definition in docs/parameters.md)."""
    if r <= b:
        return 1.0
    if r < rl:
        return math.sqrt(1.0 - ((r - b) / (1.0 - b)) ** 2)
    phi_rl = math.sqrt(1.0 - ((rl - b) / (1.0 - b)) ** 2)
    return phi_rl * (1.0 - r) / (1.0 - rl)


@pytest.mark.parametrize("r", [0.0, 0.1, 0.3, 0.31, 0.5, 0.8, 0.99, 0.995, 0.997, 0.9999, 1.0])
def test_division_free_edge_flow_equals_iso6358(r):
    pc = plant_consts(preset())
    b, rl = pc[PC_B], pc[PC_RLAM]
    args = (pc[PC_B], pc[PC_INV_1MB], pc[PC_RLAM], pc[PC_LAM_SLOPE])
    pu, opening = 6.0e5, 0.37
    want = pc[PC_CQ] * opening * pu * _phi_textbook(r, b, rl)
    got = edge_flow_kg_per_s(pc[PC_CQ], opening, pu, r * pu, *args)
    assert got == pytest.approx(want, rel=1e-12, abs=1e-18)
    # reversed pressures reverse the flow
    assert edge_flow_kg_per_s(pc[PC_CQ], opening, r * pu, pu, *args) == pytest.approx(-want)


def _friction_n(cfg, v):
    """Friction force from the derivative: everything else held at zero."""
    c = tuple(float(x) for x in plant_consts(cfg))
    # platform at mid-stroke, head pressure making zero generation force, no operator
    from palpsim.plant.hifi import equilibrium_head_pressure_pa

    p1 = equilibrium_head_pressure_pa(cfg, 0.0)
    d = axis_derivative_c.py_func(c, 0.0, v, p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    m = cfg.mechanics.moving_mass_kg + cfg.operator.finger_mass_kg
    return d[1] * m + cfg.mechanics.viscous_damping_n_s_per_m * v


def test_friction_smooth_sign_shape():
    cfg = preset()
    me = cfg.mechanics
    e = me.friction_smoothing_velocity_m_per_s
    fc, fs, vs = me.coulomb_friction_n, me.stribeck_friction_n, me.stribeck_velocity_m_per_s
    for v in (1e-5, 1e-4, 3e-3, 0.02, 0.2):
        f = _friction_n(cfg, v)
        assert _friction_n(cfg, -v) == pytest.approx(-f, rel=1e-12)  # odd
        sgn = v * (v + e) / (v * v + e * v + e * e)
        assert f == pytest.approx(-(fc + (fs - fc) / (1 + (v / vs) ** 2)) * sgn, rel=1e-9)
    # slope 1/e at rest, and within e^2/v^2 of Coulomb + Stribeck far from it
    small = 1e-7
    assert _friction_n(cfg, small) == pytest.approx(-fs * small / e, rel=1e-3)
    v = 100 * e
    full = fc + (fs - fc) / (1 + (v / vs) ** 2)
    assert abs(-_friction_n(cfg, v) - full) <= full * (e / v) ** 2


def _rk4_direct(f, y0, h):
    k1 = f(y0, 0)
    k2 = f(y0 + 0.5 * h * k1, 1)
    k3 = f(y0 + 0.5 * h * k2, 2)
    k4 = f(y0 + h * k3, 3)
    stages = [y0, y0 + 0.5 * h * k1, y0 + 0.5 * h * k2, y0 + h * k3]
    return y0 + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), stages


def test_closed_form_rk4_of_a_linear_system_equals_the_four_stages():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(2, 2)) * 50.0
    b = rng.normal(size=(2, 1)) * 30.0
    h = 1e-3
    co = rk4_linear_coefficients(a, b, h)
    for _ in range(5):
        y0, u = rng.normal(size=2), rng.normal(size=1)
        y1, stages = _rk4_direct(lambda y, _i, u=u: a @ y + b @ u, y0, h)
        z = np.concatenate([y0, u])
        np.testing.assert_allclose(co["update"] @ z, y1, rtol=1e-12, atol=1e-14)
        for m, s in zip(co["stages"], stages, strict=True):
            np.testing.assert_allclose(m @ z, s, rtol=1e-12, atol=1e-14)
    # and RK4 is fourth order: close to the matrix exponential
    from scipy.linalg import expm

    big = expm(np.block([[a, b], [np.zeros((1, 3))]]) * h)
    assert np.max(np.abs(co["update"] - big[:2])) < 1e-6


def test_closed_form_rk4_of_the_accelerometer_lag():
    rate, h = 1000.0, 1e-4
    r, *c = rk4_filter_coefficients(rate, h)
    rng = np.random.default_rng(2)
    af0, acc = rng.normal(), rng.normal(size=4)
    af1, _ = _rk4_direct(lambda y, i: np.array([rate * (acc[i] - y[0])]), np.array([af0]), h)
    assert r * af0 + float(np.dot(c, acc)) == pytest.approx(af1[0], rel=1e-12)
    assert r == pytest.approx(math.exp(-rate * h), rel=1e-6)


def test_kernel_tick_equals_plain_rk4_of_the_full_state():
    """One controller period of the kernel (open loop, the valve voltage held, an
    operator intent moving) equals classical RK4 of axis_derivative_c on all six
    states, stage by stage, in plain Python."""
    from palpsim.operator import Sinusoid
    from palpsim.simulate.run import ClosedLoopRun

    cfg = preset()
    volt = np.array([6.3, 4.1])
    op = Sinusoid(amplitude_m=0.004, frequency_hz=3.0, fade_in_s=0.0)
    run = ClosedLoopRun([cfg], 2 * cfg.controller.control_period_s, operator=op,
                        voltage_override=lambda t: np.ones_like(t)[:, None] * volt)
    run.xs[:, 1, 0] = [0.01, -0.02]  # moving, so friction and the work term matter
    x_start = run.xs[:, :, 0].copy()
    inputs = run.inputs[:, :, 0].copy()
    run.advance(0, 1, np.zeros((1, 1, run.n_axes * 4)))
    got = run.xs[:, :, 0]

    from palpsim.simulate.kernel import IN_B, IN_F, IN_K, IN_X, N_INPUT

    c = tuple(float(x) for x in plant_consts(cfg))
    ts, n = cfg.controller.control_period_s, cfg.controller.substeps
    h = ts / n
    deriv = axis_derivative_c.py_func
    s_cmd = [min(max((v - cfg.valve.neutral_voltage_v)
                     / (cfg.valve.full_scale_voltage_v - cfg.valve.neutral_voltage_v), -1), 1)
             for v in volt]
    for ax in range(cfg.n_axes):
        b = ax * N_INPUT
        xa, xb = inputs[0, b + IN_X], inputs[1, b + IN_X]
        kh, bh, fi = inputs[0, b + IN_K], inputs[0, b + IN_B], inputs[0, b + IN_F]
        vi = (xb - xa) / ts

        def f(yy, stage, sub, xa=xa, xb=xb, kh=kh, bh=bh, fi=fi, vi=vi, u=s_cmd[ax]):
            frac = (sub + (0.0, 0.5, 0.5, 1.0)[stage]) / n
            xi = xa + (xb - xa) * frac
            return np.array(deriv(c, *yy, u, fi + kh * xi + bh * vi, kh, bh)[:6])

        y = x_start[ax, :6].copy()  # the rigid contact: the six states of the platform
        for sub in range(n):
            y, _ = _rk4_direct(lambda yy, stage, sub=sub: f(yy, stage, sub), y, h)
        scale = np.maximum(np.abs(y), [1e-6, 1e-6, 1e3, 1e-3, 1e-1, 1e-3])
        np.testing.assert_array_less(np.abs(got[ax, :6] - y) / scale, 1e-9)
        # and the finger's rows hold the platform's position and velocity
        assert (got[ax, 6], got[ax, 7]) == (got[ax, 0], got[ax, 1])


def test_consts_at_covers_every_row():
    pc = plant_consts(preset())[:, None]
    assert len(consts_at.py_func(pc, 0)) == pc.shape[0]

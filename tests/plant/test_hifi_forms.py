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


def _phis(z: float) -> tuple[float, float, float, float, float]:
    """(e^(z/2), e^z, phi1(z/2), then phi1, phi2, phi3 at z) in 50-digit decimals: the
    textbook closed forms, independent of the kernel's series (hifi.etd_coefficients)."""
    from decimal import Decimal, localcontext

    with localcontext() as ctx:
        ctx.prec = 50
        if z == 0.0:
            return 1.0, 1.0, 1.0, 1.0, 0.5, 1.0 / 6.0
        zd = Decimal(z)
        e, e2 = zd.exp(), (zd / 2).exp()
        p1 = (e - 1) / zd
        p2 = (e - 1 - zd) / zd ** 2
        p3 = (e - 1 - zd - zd ** 2 / 2) / zd ** 3
        return tuple(float(v) for v in (e2, e, (e2 - 1) / (zd / 2), p1, p2, p3))


def _etdrk4_direct(f, y0, h, lam):
    """Cox & Matthews (2002) ETDRK4 of y' = L y + N(y), L = diag(lam), N = f - L y, in
    its textbook form (stage values a, b, c); lam = 0 rows are classical RK4."""
    co = np.array([_phis(h * x) for x in lam])
    e2, e, g = co[:, 0], co[:, 1], 0.5 * h * co[:, 2]
    p1, p2, p3 = co[:, 3], co[:, 4], co[:, 5]

    def n(y, stage):
        return f(y, stage) - lam * y

    nu = n(y0, 0)
    a = e2 * y0 + g * nu
    na = n(a, 1)
    b = e2 * y0 + g * na
    nb = n(b, 2)
    c = e2 * a + g * (2.0 * nb - nu)
    nc = n(c, 3)
    return e * y0 + h * ((p1 - 3 * p2 + 4 * p3) * nu + 2 * (p2 - 2 * p3) * (na + nb)
                         + (4 * p3 - p2) * nc)


@pytest.mark.parametrize("integrator", ["rk4", "etdrk4"])
def test_kernel_tick_equals_the_plain_integrator_of_the_full_state(integrator):
    """One controller period of the kernel (open loop, the valve voltage held, an
    operator intent moving) equals, in plain Python on all six states stage by stage:
    classical RK4 of axis_derivative_c (``rk4``), or Cox-Matthews ETDRK4 with the head
    pressure's slope (hifi.chamber_slope at each sub-step's start) as its linear part and
    every other state at slope 0 (``etdrk4``, the default)."""
    from palpsim.operator import Sinusoid
    from palpsim.plant.hifi import chamber_slope_c
    from palpsim.simulate.run import ClosedLoopRun

    cfg = preset()
    # RK4 at a step inside its region; the default (1 ms) for the exponential step
    step = 1.25e-4 if integrator == "rk4" else cfg.controller.plant_step_s
    cfg = cfg.replace(controller=cfg.controller.replace(plant_integrator=integrator,
                                                        plant_step_s=step))
    pn = cfg.pneumatic
    volt = np.array([6.3, 4.1]) if integrator == "rk4" else np.array([9.0, 1.0])
    op = Sinusoid(amplitude_m=0.004, frequency_hz=3.0, fade_in_s=0.0)
    run = ClosedLoopRun([cfg], 2 * cfg.controller.control_period_s, operator=op,
                        voltage_override=lambda t: np.ones_like(t)[:, None] * volt)
    run.xs[:, 1, 0] = [0.01, -0.02]  # moving, so friction and the work term matter
    if integrator == "etdrk4":  # filling near the supply, venting near atmosphere: stiff
        run.xs[:, 2, 0] = [0.99 * pn.supply_pressure_pa, 1.01 * pn.atmospheric_pressure_pa]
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
    lams = []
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
            if integrator == "rk4":
                y, _ = _rk4_direct(lambda yy, stage, sub=sub: f(yy, stage, sub), y, h)
            else:
                lam = min(chamber_slope_c.py_func(c, y[2], y[3], y[1], y[0]), 0.0)
                lams.append(lam)
                y = _etdrk4_direct(lambda yy, stage, sub=sub: f(yy, stage, sub), y, h,
                                   np.array([0.0, 0.0, lam, 0.0, 0.0, 0.0]))
        scale = np.maximum(np.abs(y), [1e-6, 1e-6, 1e3, 1e-3, 1e-1, 1e-3])
        np.testing.assert_array_less(np.abs(got[ax, :6] - y) / scale, 1e-9)
        # and the finger's rows hold the platform's position and velocity
        assert (got[ax, 6], got[ax, 7]) == (got[ax, 0], got[ax, 1])
    if integrator == "etdrk4":  # the exponential part was exercised, beyond the series
        assert min(lams) * h < -0.5


def test_consts_at_covers_every_row():
    pc = plant_consts(preset())[:, None]
    assert len(consts_at.py_func(pc, 0)) == pc.shape[0]

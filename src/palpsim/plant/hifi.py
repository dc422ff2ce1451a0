"""High-fidelity continuous-time model of one pneumatic axis.

Proportional 5/3 valve with second-order spool dynamics and underlap, ISO 6358
edge flows with a linear (laminar) branch near pressure ratio 1, a polytropic
head chamber whose volume follows the stroke (Richer & Hurmuzlu 2000), a
regulated (constant-pressure) rod chamber, and platform + finger mechanics
with end stops and optional Coulomb/Stribeck friction.

The derivative is written as scalar, branch-light numba code so that the
closed-loop kernel can inline it inside a loop over variants (SIMD-friendly):
no ``exp``/``tanh`` in the hot path (friction's smooth sign and Stribeck
bump are rational curves) and one division per derivative. Constants are packed once per variant by
:func:`plant_consts` (``PC_*`` rows) so the kernel reads folded numbers.

State per axis (``X_*`` rows): position (m, 0 at mid-stroke), velocity (m/s),
head pressure p1 (Pa abs), spool position s (-1..1), spool rate (1/s),
accelerometer-filtered acceleration (m/s^2).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .._jit import fsqrt, inline_kernel, kernel, select
from ..layout import (
    GRAVITY_M_PER_S2,
    N_PLANT_CONSTS,
    PC_2ZWN,
    PC_A1,
    PC_A2,
    PC_A_IN,
    PC_A_OUT,
    PC_A_WORK,
    PC_AF_C4,
    PC_AR,
    PC_B,
    PC_B_SIL,
    PC_B_SIL_Z,
    PC_C_STOP,
    PC_CQ,
    PC_DAMP,
    PC_EPS,
    PC_ETD,
    PC_F_OFF,
    PC_F_OFF_Z,
    PC_FC,
    PC_FINGER_MASS,
    PC_FS_MINUS_FC,
    PC_HALF_STROKE,
    PC_INV_1MB,
    PC_INV_1MB2,
    PC_INV_FINGER_MASS,
    PC_INV_MASS,
    PC_INV_MASS_XY3,
    PC_INV_TAU_ACC,
    PC_INV_VS2,
    PC_INV_VSPAN,
    PC_K_SIL,
    PC_K_SIL_Z,
    PC_K_STOP,
    PC_LAM_SLOPE,
    PC_NFC,
    PC_NFS_MINUS_FC,
    PC_NRQ_IN,
    PC_NRQ_OUT,
    PC_P2,
    PC_PATM,
    PC_PS,
    PC_RLAM,
    PC_RQ_IN,
    PC_RQ_OUT,
    PC_RT,
    PC_SP_S3A,
    PC_V0,
    PC_V_MID,
    PC_VEPS,
    PC_VEPS2,
    PC_VMIN_DEAD,
    PC_VN,
    PC_WN2,
    PC_WORK_A1,
)
from ..params import DeviceConfig


@inline_kernel
def piston_force_n(head_pressure_pa, rod_pressure_pa, head_area_m2, annulus_area_m2,
                   atmospheric_pressure_pa, rod_area_m2):
    """Generation force of the cylinder (N): fg = p1 A1 - p2 A2 - p_atm A_rod.

    The one definition of this force balance: the controller's force from the
    pressure sensors, the safety supervisor and the operating points call it; the
    plant's hot path uses its folded form A1 p1 - F_off, with the constant
    F_off (``PC_F_OFF``) computed by this function. Compiled, and callable from
    Python on floats or arrays.
    """
    return (head_pressure_pa * head_area_m2 - rod_pressure_pa * annulus_area_m2
            - atmospheric_pressure_pa * rod_area_m2)


def _force_offset_n(cfg: DeviceConfig) -> float:
    """p2 A2 + p_atm A_rod (N): what the head chamber must overcome at zero force."""
    c, pn = cfg.cylinder, cfg.pneumatic
    return -float(piston_force_n(0.0, pn.rod_pressure_pa, c.head_area_m2, c.annulus_area_m2,
                                 pn.atmospheric_pressure_pa, c.rod_area_m2))


def plant_key(cfg: DeviceConfig) -> tuple:
    """What the plant's constants depend on: every section but the controller's gains
    and the rendering (``tests/plant`` checks that the rest leaves them unchanged). Two
    configurations with one key share their folded constants and their integrator-step
    check (:func:`palpsim.simulate.stability.check_plant_step`)."""
    ct = cfg.controller
    return (cfg.n_axes, cfg.cylinder, cfg.pneumatic, cfg.valve, cfg.sensors, cfg.mechanics,
            cfg.operator, cfg.breast_model, ct.control_period_s, ct.plant_step_s,
            ct.plant_integrator)


_FOLDED: dict[tuple, np.ndarray] = {}
_FOLDED_MAX = 4096  # distinct plants kept (a few hundred bytes each)


def plant_consts(cfg: DeviceConfig) -> np.ndarray:
    """Fold a configuration into the plant constant vector (``PC_*`` rows); a new array.

    Folded once per :func:`plant_key` and copied from there: a study's variants that
    differ only in the controller share one plant, and a runner's set-up asks for the
    same configuration's constants several times."""
    key = plant_key(cfg)
    out = _FOLDED.get(key)
    if out is None:
        if len(_FOLDED) >= _FOLDED_MAX:
            _FOLDED.clear()
        out = _FOLDED[key] = _fold_plant_consts(cfg)
        out.flags.writeable = False
    return out.copy()


def _fold_plant_consts(cfg: DeviceConfig) -> np.ndarray:
    c, pn, v, me, op, s = cfg.cylinder, cfg.pneumatic, cfg.valve, cfg.mechanics, cfg.operator, \
        cfg.sensors
    b, rl = v.critical_pressure_ratio, v.laminar_pressure_ratio
    phi_lam = math.sqrt(1.0 - ((rl - b) / (1.0 - b)) ** 2)
    wn = 2.0 * math.pi * v.spool_natural_frequency_hz
    out = np.zeros(N_PLANT_CONSTS)
    out[PC_A1] = c.head_area_m2
    out[PC_A2] = c.annulus_area_m2
    out[PC_AR] = c.rod_area_m2
    out[PC_HALF_STROKE] = c.stroke_m / 2.0
    out[PC_V0] = c.dead_volume_m3 + pn.tube_volume_m3
    out[PC_RT] = pn.gas_constant_j_per_kg_k * pn.gas_temperature_k
    out[PC_PS], out[PC_P2] = pn.supply_pressure_pa, pn.rod_pressure_pa
    out[PC_PATM] = pn.atmospheric_pressure_pa
    # ISO 6358: mdot = C rho0 pu sqrt(T0/Tu) phi(r)
    out[PC_CQ] = (v.sonic_conductance_m3_per_s_pa * v.reference_density_kg_per_m3
                  * math.sqrt(v.reference_temperature_k / pn.gas_temperature_k))
    out[PC_B] = b
    out[PC_INV_1MB] = 1.0 / (1.0 - b)
    out[PC_RLAM] = rl
    out[PC_LAM_SLOPE] = phi_lam / (1.0 - rl)
    out[PC_EPS] = v.underlap
    out[PC_WN2] = wn * wn
    out[PC_2ZWN] = 2.0 * v.spool_damping_ratio * wn
    out[PC_A_IN] = pn.filling_exponent
    out[PC_A_OUT] = pn.venting_exponent
    out[PC_A_WORK] = pn.work_exponent
    out[PC_INV_MASS] = 1.0 / (me.moving_mass_kg + op.finger_mass_kg)  # stored inverted
    out[PC_DAMP] = me.viscous_damping_n_s_per_m
    out[PC_FC] = me.coulomb_friction_n
    out[PC_FS_MINUS_FC] = max(me.stribeck_friction_n - me.coulomb_friction_n, 0.0)
    out[PC_INV_VS2] = 1.0 / me.stribeck_velocity_m_per_s**2
    out[PC_VEPS2] = me.friction_smoothing_velocity_m_per_s**2
    out[PC_VEPS] = me.friction_smoothing_velocity_m_per_s
    out[PC_K_STOP] = me.end_stop_stiffness_n_per_m
    out[PC_C_STOP] = me.end_stop_damping_n_s_per_m
    out[PC_INV_TAU_ACC] = 1.0 / s.accel_lag_s
    out[PC_FINGER_MASS] = op.finger_mass_kg
    out[PC_VN] = v.neutral_voltage_v
    out[PC_INV_VSPAN] = 1.0 / (v.full_scale_voltage_v - v.neutral_voltage_v)
    out[PC_VMIN_DEAD] = 0.05 * max(c.dead_volume_m3 + pn.tube_volume_m3, 1e-9)
    out[PC_F_OFF] = _force_offset_n(cfg)
    out[PC_ETD] = 1.0 if cfg.controller.plant_integrator == "etdrk4" else 0.0
    _third_axis_rows(out, me, op)
    _series_rows(out, cfg)  # below: flow gains RT Cq a and negated copies, folded
    out[PC_RQ_IN] = out[PC_RT] * out[PC_CQ] * out[PC_A_IN]
    out[PC_RQ_OUT] = out[PC_RT] * out[PC_CQ] * out[PC_A_OUT]
    out[PC_NRQ_IN], out[PC_NRQ_OUT] = -out[PC_RQ_IN], -out[PC_RQ_OUT]
    out[PC_NFC] = -out[PC_FC]
    out[PC_NFS_MINUS_FC] = -out[PC_FS_MINUS_FC]
    out[PC_WORK_A1] = out[PC_A_WORK] * out[PC_A1]
    out[PC_INV_1MB2] = out[PC_INV_1MB] ** 2
    out[PC_V_MID] = out[PC_V0] + out[PC_A1] * out[PC_HALF_STROKE]
    h = cfg.controller.control_period_s / cfg.controller.substeps
    out[PC_SP_S3A:PC_AF_C4 + 1] = _linear_parts_rk4(wn, v.spool_damping_ratio,
                                                    1.0 / s.accel_lag_s, h)
    return out


def _third_axis_rows(out: np.ndarray, me, op) -> None:
    """The 3-axis rows: x and y carry the z cylinder; z lifts its own moving parts."""
    out[PC_INV_MASS_XY3] = 1.0 / (me.moving_mass_kg + me.z_stage_mass_kg + op.finger_mass_kg)
    out[PC_F_OFF_Z] = out[PC_F_OFF] + me.moving_mass_kg * GRAVITY_M_PER_S2


def _series_rows(out: np.ndarray, cfg: DeviceConfig) -> None:
    """The silicone breast model in series (plant.silicone): the fingertip's mass leaves
    the platform's and rests on the silicone; the force sensor reads the silicone."""
    if cfg.breast_model.contact != "silicone":
        return
    from .silicone import silicone_contact

    me, m_h = cfg.mechanics, cfg.operator.finger_mass_kg
    sil = silicone_contact(cfg.breast_model)
    out[PC_K_SIL] = sil.tangential_stiffness_n_per_m
    out[PC_B_SIL] = sil.tangential_damping_n_s_per_m
    out[PC_K_SIL_Z] = sil.normal_stiffness_n_per_m
    out[PC_B_SIL_Z] = sil.normal_damping_n_s_per_m
    out[PC_INV_FINGER_MASS] = 1.0 / m_h
    out[PC_INV_MASS] = 1.0 / me.moving_mass_kg
    out[PC_INV_MASS_XY3] = 1.0 / (me.moving_mass_kg + me.z_stage_mass_kg)
    out[PC_FINGER_MASS] = 0.0


@inline_kernel
def silicone_force_n(pc, x, v, xf, vf):
    """Force (N) the silicone puts on the platform (constants as a tuple ``pc``) with
    the platform at (x, v) and the fingertip at (xf, vf)."""
    return pc[PC_K_SIL] * (xf - x) + pc[PC_B_SIL] * (vf - v)


def axis_plant_consts(pc: np.ndarray, n_axes: int) -> np.ndarray:
    """The constants each axis runs with, (n_axes, N_PLANT_CONSTS, n_var) from ``pc``
    (N_PLANT_CONSTS, n_var): with 3 axes, x and y carry the z cylinder (PC_INV_MASS_XY3)
    and z lifts its moving parts (PC_F_OFF_Z) and meets the silicone's normal stiffness
    (PC_K_SIL_Z, PC_B_SIL_Z). The compiled kernel puts the same two
    rows in its lanes (simulate.kernel._advance_blocks); 2 axes share ``pc`` as is."""
    out = np.repeat(np.asarray(pc, dtype=float)[None], n_axes, axis=0)
    if n_axes == 3:
        out[:2, PC_INV_MASS] = pc[PC_INV_MASS_XY3]
        out[2, PC_F_OFF] = pc[PC_F_OFF_Z]
        out[2, PC_K_SIL] = pc[PC_K_SIL_Z]
        out[2, PC_B_SIL] = pc[PC_B_SIL_Z]
    return out


@functools.lru_cache(maxsize=256)
def _linear_parts_rk4(wn: float, zeta: float, accel_rate_per_s: float, h: float) -> tuple:
    """The ``PC_SP_*`` and ``PC_AF_*`` rows (cached: a batch's variants mostly share
    the valve and the accelerometer)."""
    # spool: (s, sd)' = [[0, 1], [-wn^2, -2 zeta wn]] (s, sd) + [0, wn^2] s_cmd
    sp = rk4_linear_coefficients(np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]]),
                                 np.array([[0.0], [wn * wn]]), h)
    rows = (list(sp["stages"][2][0]) + list(sp["stages"][3][0]) + list(sp["update"][0])
            + list(sp["update"][1]))
    # accelerometer lag: af' = (acc - af) / tau, acc different at every stage
    return tuple(rows + list(rk4_filter_coefficients(accel_rate_per_s, h)))


def rk4_linear_coefficients(a: np.ndarray, b: np.ndarray, h: float) -> dict:
    """One classical RK4 step of y' = A y + B u with u held, in closed form.

    RK4 applied to a linear system is linear in (y0, u): its stage states Y1..Y4
    and its result are fixed matrices acting on [y0; u]. Stepping with them gives
    the same numbers as evaluating the four stages (up to rounding) at a fraction
    of the cost. Returns ``{"stages": [M1..M4], "update": M}``, each (n, n + m).
    """
    n, m = b.shape
    bm = np.hstack([np.zeros((n, n)), b])
    m1 = np.hstack([np.eye(n), np.zeros((n, m))])
    k1 = a @ m1 + bm
    m2 = m1 + 0.5 * h * k1
    k2 = a @ m2 + bm
    m3 = m1 + 0.5 * h * k2
    k3 = a @ m3 + bm
    m4 = m1 + h * k3
    k4 = a @ m4 + bm
    return {"stages": [m1, m2, m3, m4], "update": m1 + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)}


def rk4_filter_coefficients(rate_per_s: float, h: float) -> np.ndarray:
    """One classical RK4 step of af' = rate (acc - af), with acc taking the values
    acc1..acc4 at the four stages: af1 = r af0 + c1 acc1 + ... + c4 acc4. Returns
    (r, c1, c2, c3, c4)."""
    basis = np.eye(5)  # coefficient vectors of (af0, acc1..acc4)
    af0 = basis[0]
    d1 = rate_per_s * (basis[1] - af0)
    d2 = rate_per_s * (basis[2] - (af0 + 0.5 * h * d1))
    d3 = rate_per_s * (basis[3] - (af0 + 0.5 * h * d2))
    d4 = rate_per_s * (basis[4] - (af0 + h * d3))
    return af0 + h / 6.0 * (d1 + 2 * d2 + 2 * d3 + d4)


@inline_kernel
def _edge_g(hi, lo, b, inv_1mb2, rl, lam_slope):
    """``hi * phi(lo / hi)`` (Pa) of the ISO 6358 curve, without a division.

    With r = lo/hi and z = (max(r, b) - b) / (1 - b), hi * sqrt(1 - z^2) equals
    sqrt(hi^2 - (t / (1 - b))^2) with t = max(lo - b hi, 0), and the laminar
    branch hi * slope * (1 - r) equals slope * (hi - lo). (t never exceeds
    (1 - b) hi, so the square root is real also where the laminar branch is
    taken.) Keeping the division out matters: the head pressure's dependency
    chain through this function sets the speed of a single run, and a batch
    shares the slow divide/square-root unit among all its lanes.
    """
    t = max(lo - b * hi, 0.0)
    turb = fsqrt(hi * hi - inv_1mb2 * t * t)
    lam = lam_slope * (hi - lo)
    return select(lo < rl * hi, turb, lam)


@inline_kernel
def edge_flow_kg_per_s(cq, opening, pu, pd, b, inv_1mb, rl, lam_slope):
    """Signed mass flow (kg/s) through one metering edge from pu to pd (ISO 6358).

    phi(r) = 1 for r <= b; sqrt(1 - ((r-b)/(1-b))^2) for b < r < r_lam; a linear
    (laminar) branch to 0 at r = 1 so that the flow is smooth through r = 1.
    """
    hi = max(pu, pd)
    lo = min(pu, pd)
    m = cq * opening * _edge_g(hi, lo, b, inv_1mb * inv_1mb, rl, lam_slope)
    return select(pu >= pd, m, -m)


@inline_kernel
def consts_at(pc, j):
    """Column ``j`` of a constant array as a tuple (``PC_*`` items; unused items
    cost nothing once inlined). Written out: numba needs a literal tuple."""
    return (pc[0, j], pc[1, j], pc[2, j], pc[3, j], pc[4, j], pc[5, j], pc[6, j], pc[7,
            j], pc[8, j], pc[9, j], pc[10, j], pc[11, j], pc[12, j], pc[13, j], pc[14,
            j], pc[15, j], pc[16, j], pc[17, j], pc[18, j], pc[19, j], pc[20, j], pc[21,
            j], pc[22, j], pc[23, j], pc[24, j], pc[25, j], pc[26, j], pc[27, j], pc[28,
            j], pc[29, j], pc[30, j], pc[31, j], pc[32, j], pc[33, j], pc[34, j], pc[35,
            j], pc[36, j], pc[37, j], pc[38, j], pc[39, j], pc[40, j], pc[41, j], pc[42,
            j], pc[43, j], pc[44, j], pc[45, j], pc[46, j], pc[47, j], pc[48, j], pc[49,
            j], pc[50, j], pc[51, j], pc[52, j], pc[53, j], pc[54, j], pc[55, j], pc[56,
            j], pc[57, j], pc[58, j], pc[59, j], pc[60, j], pc[61, j], pc[62, j], pc[63,
            j], pc[64, j], pc[65, j], pc[66, j], pc[67, j], pc[68, j])


@inline_kernel
def _chamber_dp1_dt_c(pc, p1, s, v, inv_vol):
    """dp1/dt (Pa/s) of the head chamber for spool s and velocity v, the chamber
    volume given as ``inv_vol`` = 1/V1 (1/m^3), the constants as a tuple ``pc``.

    Notes
    -----
    Richer & Hurmuzlu energy balance:
    dp1/dt = RT/V1 (a_in mdot_in - a_out mdot_out) - a p1 A1 v / V1,
    V1 = V0 + A1 (L/2 + x). Mass entering the chamber carries the supply's
    enthalpy (exponent a_in), mass leaving it a_out, whichever edge it passes.
    """
    b, ib2, rl, ls, ps, pa = (pc[PC_B], pc[PC_INV_1MB2], pc[PC_RLAM], pc[PC_LAM_SLOPE],
                              pc[PC_PS], pc[PC_PATM])
    g_in = _edge_g(max(ps, p1), min(ps, p1), b, ib2, rl, ls)
    g_out = _edge_g(max(p1, pa), min(p1, pa), b, ib2, rl, ls)
    w_in, w_out = _edge_weights(pc, p1, s)
    return (w_in * g_in - w_out * g_out - pc[PC_WORK_A1] * v * p1) * inv_vol


@inline_kernel
def _edge_weights(pc, p1, s):
    """The signed energy weights (RT Cq a times the opening) of the supply and exhaust
    edges at head pressure p1 and spool s, shared by dp1/dt and its slope."""
    # edge openings (the spool's travel limit +-1 needs no clamp of its own:
    # past it one opening is already 1 and the other 0)
    eps = pc[PC_EPS]
    open_in = min(max(s + eps, 0.0), 1.0)
    open_out = min(max(eps - s, 0.0), 1.0)
    # supply -> chamber fills (a_in) or, reversed, vents (a_out); chamber ->
    # atmosphere vents (a_out) or, reversed, fills (a_in)
    w_in = select(pc[PC_PS] >= p1, pc[PC_RQ_IN], pc[PC_NRQ_OUT]) * open_in
    w_out = select(p1 >= pc[PC_PATM], pc[PC_RQ_OUT], pc[PC_NRQ_IN]) * open_out
    return w_in, w_out


@inline_kernel
def _edge_g_slopes(hi, lo, b, inv_1mb2, rl, lam_slope, inv_turb):
    """(d/dhi, d/dlo) of :func:`_edge_g` (1/1), ``inv_turb`` = 1 / its turbulent value.

    Turbulent: g = sqrt(hi^2 - t^2 / (1 - b)^2), t = max(lo - b hi, 0), so
    dg/dlo = -t / ((1 - b)^2 g) and dg/dhi = (hi + b t / (1 - b)^2) / g (t = 0, the
    choked flow, does not depend on lo); laminar: g = slope (hi - lo).
    """
    t = max(lo - b * hi, 0.0)
    turbulent = lo < rl * hi
    d_lo = select(turbulent, -inv_1mb2 * t * inv_turb, -lam_slope)
    d_hi = select(turbulent, (hi + inv_1mb2 * t * b) * inv_turb, lam_slope)
    return d_hi, d_lo


@inline_kernel
def chamber_slope_c(pc, p1, s, v, x):
    """d(dp1/dt)/dp1 (1/s) of :func:`_chamber_dp1_dt_c` at position x, the constants as
    a tuple ``pc``: the head chamber's own rate, the one stiff mode of the plant
    (``-10^4`` 1/s in the laminar band of a fully open edge at the dead-volume end).
    The exponential integrator of the kernel (``controller.plant_integrator =
    "etdrk4"``) steps p1 exactly along it. One division."""
    b, ib2, rl, ls, ps, pa = (pc[PC_B], pc[PC_INV_1MB2], pc[PC_RLAM], pc[PC_LAM_SLOPE],
                              pc[PC_PS], pc[PC_PATM])
    hi_in, lo_in = max(ps, p1), min(ps, p1)
    hi_out, lo_out = max(p1, pa), min(p1, pa)
    t_in = max(lo_in - b * hi_in, 0.0)
    t_out = max(lo_out - b * hi_out, 0.0)
    # turbulent values, floored: where the laminar branch is taken they are not used,
    # and a zero there must not turn the shared reciprocal into inf * 0
    g_in = max(fsqrt(max(hi_in * hi_in - ib2 * t_in * t_in, 0.0)), 1.0)
    g_out = max(fsqrt(max(hi_out * hi_out - ib2 * t_out * t_out, 0.0)), 1.0)
    vol = _volume_m3(pc, x)
    r = 1.0 / (g_in * g_out * vol)
    dh_in, dl_in = _edge_g_slopes(hi_in, lo_in, b, ib2, rl, ls, g_out * vol * r)
    dh_out, dl_out = _edge_g_slopes(hi_out, lo_out, b, ib2, rl, ls, g_in * vol * r)
    d_in = select(ps >= p1, dl_in, dh_in)  # p1 is the supply edge's low side when filling
    d_out = select(p1 >= pa, dh_out, dl_out)  # and the exhaust edge's high side venting
    w_in, w_out = _edge_weights(pc, p1, s)
    return (w_in * d_in - w_out * d_out - pc[PC_WORK_A1] * v) * (g_in * g_out * r)


@inline_kernel
def chamber_slope(pc, j, p1, s, x, v):
    """:func:`chamber_slope_c` with the constants ``pc[:, j]``."""
    return chamber_slope_c(consts_at(pc, j), p1, s, v, x)


def _phi_series(k: int, scale: float = 1.0) -> tuple:
    """Taylor coefficients of phi_k(scale z) = sum_j (scale z)^j / (j + k)!, exact
    fractions rounded once."""
    from fractions import Fraction

    return tuple(Fraction(scale) ** j / math.factorial(j + k) for j in range(ETD_SERIES_DEGREE + 1))


ETD_SERIES_DEGREE = 12
"""Degree of the Taylor series of the phi functions for |z| < :data:`ETD_SERIES_BELOW`
(truncation about 1e-14 relative at the switch, far less below it)."""
ETD_SERIES_BELOW = 0.5
"""Below this |h lambda| the phi functions are summed as series: the closed forms
(e^z - 1 - z - z^2/2) / z^3 ... cancel there."""


def _etd_series() -> tuple:
    from fractions import Fraction

    p1, p2, p3 = _phi_series(1), _phi_series(2), _phi_series(3)
    g = _phi_series(1, Fraction(1, 2))
    f1 = [a - 3 * b + 4 * c for a, b, c in zip(p1, p2, p3)]
    f2 = [b - 2 * c for b, c in zip(p2, p3)]
    f3 = [-b + 4 * c for b, c in zip(p2, p3)]
    return tuple(tuple(float(v) for v in reversed(c)) for c in (g, f1, f2, f3))


_ETD_G, _ETD_F1, _ETD_F2, _ETD_F3 = _etd_series()  # highest power first (Horner)


@inline_kernel
def _horner13(c, z):
    """c[0] z^12 + ... + c[12] (``c`` a 13-tuple, highest power first)."""
    r = c[0]
    r = r * z + c[1]
    r = r * z + c[2]
    r = r * z + c[3]
    r = r * z + c[4]
    r = r * z + c[5]
    r = r * z + c[6]
    r = r * z + c[7]
    r = r * z + c[8]
    r = r * z + c[9]
    r = r * z + c[10]
    r = r * z + c[11]
    return r * z + c[12]


@inline_kernel
def etd_coefficients(z):
    """Coefficients of one exponential RK4 step (Cox & Matthews 2002) of a mode
    y' = lambda y + N, z = h lambda <= 0: (e^(z/2), phi1(z/2), f1, f2, f3) with
    f1 = phi1 - 3 phi2 + 4 phi3, f2 = phi2 - 2 phi3, f3 = -phi2 + 4 phi3 at z.
    At z = 0 they are RK4's (1, 1, 1/6, 1/6, 1/6). Series for |z| below
    :data:`ETD_SERIES_BELOW`, closed forms above; both are computed, one is kept."""
    e2 = math.exp(0.5 * z)
    zc = min(z, -ETD_SERIES_BELOW)  # the closed forms, finite also where not used
    iz = 1.0 / zc
    p1 = (e2 * e2 - 1.0) * iz
    p2 = (p1 - 1.0) * iz
    p3 = (p2 - 0.5) * iz
    small = z > -ETD_SERIES_BELOW
    g = select(small, _horner13(_ETD_G, z), 2.0 * (e2 - 1.0) * iz)
    f1 = select(small, _horner13(_ETD_F1, z), p1 - 3.0 * p2 + 4.0 * p3)
    f2 = select(small, _horner13(_ETD_F2, z), p2 - 2.0 * p3)
    f3 = select(small, _horner13(_ETD_F3, z), 4.0 * p3 - p2)
    return e2, g, f1, f2, f3


@inline_kernel
def _volume_m3(pc, x):
    """Head-chamber volume V1 (m^3) at position x, never below a small floor."""
    return max(pc[PC_V_MID] + pc[PC_A1] * x, pc[PC_VMIN_DEAD])


@inline_kernel
def chamber_dp1_dt(pc, j, p1, s, x, v):
    """dp1/dt (Pa/s) of the head chamber for spool s, position x, velocity v (see
    :func:`_chamber_dp1_dt_c`)."""
    c = consts_at(pc, j)
    return _chamber_dp1_dt_c(c, p1, s, v, 1.0 / _volume_m3(c, x))


@inline_kernel
def generation_force_n(pc, j, p1):
    """fg (N) at head pressure ``p1`` with the rod side at its regulated pressure."""
    return piston_force_n(p1, pc[PC_P2, j], pc[PC_A1, j], pc[PC_A2, j], pc[PC_PATM, j],
                          pc[PC_AR, j])


@inline_kernel
def sensed_contact_force_n(pc, j, f_op, acc):
    """What a force sensor between finger and platform sees (N): the operator force
    ``f_op`` minus what accelerates the finger's own mass (``acc`` in m/s^2)."""
    return f_op - pc[PC_FINGER_MASS, j] * acc


@inline_kernel
def spool_command(pc, volt):
    """Spool position (-1..1) the valve drives to for voltage ``volt`` (constants
    as a tuple ``pc``)."""
    return min(max((volt - pc[PC_VN]) * pc[PC_INV_VSPAN], -1.0), 1.0)


@inline_kernel
def axis_rates_c(pc, x, v, p1, s, f_free, kh, bh):
    """The nonlinear part of one axis' derivative: acceleration, dp1/dt and the
    operator force, the constants as a tuple ``pc`` (see :func:`axis_derivative_c`).

    Returns
    -------
    (acc, dp1, f_op) in m/s^2, Pa/s, N
    """
    fg = pc[PC_A1] * p1 - pc[PC_F_OFF]
    f_op = f_free - kh * x - bh * v
    # Smooth Coulomb + Stribeck friction, rational (no exp/tanh/sqrt):
    #   f_fric = -(Fc + (Fs - Fc) / q) sgn_e(v),  q = 1 + v^2 / vs^2,
    #   sgn_e(v) = v (|v| + e) / (v^2 + e |v| + e^2),
    # a smooth sign with slope 1/e at 0 that is within e^2/v^2 of +-1.
    av = abs(v)
    e = pc[PC_VEPS]
    vv = v * v
    q = 1.0 + vv * pc[PC_INV_VS2]
    den_fric = q * (vv + e * av + pc[PC_VEPS2])
    num_fric = (pc[PC_NFC] * q + pc[PC_NFS_MINUS_FC]) * (v * (av + e))
    # one division for both the friction and 1/V1 (divisions are the slowest operations)
    vol = _volume_m3(pc, x)
    inv = 1.0 / (vol * den_fric)
    f_fric = num_fric * vol * inv
    inv_vol = den_fric * inv
    hs = pc[PC_HALF_STROKE]
    pen = x - min(max(x, -hs), hs)  # penetration into an end stop (m)
    # select, not a conditional expression: no branch in the derivative, so a
    # loop over lanes around it vectorises (see palpsim._jit.select)
    f_stop = -pc[PC_K_STOP] * pen - select(pen != 0.0, pc[PC_C_STOP] * v, 0.0)
    acc = (fg + f_op - pc[PC_DAMP] * v + f_fric + f_stop) * pc[PC_INV_MASS]
    dp1 = _chamber_dp1_dt_c(pc, p1, s, v, inv_vol)
    return acc, dp1, f_op


@inline_kernel
def axis_derivative_c(pc, x, v, p1, s, sd, af, s_cmd, f_free, kh, bh):
    """Time derivative of one axis' state, the constants as a tuple ``pc``.

    Scalar code on values only (no arrays): a loop over lanes around it
    vectorises (arrays passed into inlined code leave reference counting in
    the loop).

    Parameters
    ----------
    pc : folded plant constants (``PC_*`` rows, one column per variant ``j``)
    x, v, p1, s, sd, af : state (m, m/s, Pa, -, 1/s, m/s^2)
    s_cmd : spool command (-1..1) of the held valve voltage (:func:`spool_command`)
    f_free, kh, bh : the operator: the force (N) the finger would put on a platform
        held at x = 0, v = 0, and the finger's stiffness (N/m) and damping
        (N s/m); for an intent (position xi, velocity vi, force fi),
        f_free = fi + kh xi + bh vi and f_op = f_free - kh x - bh v

    Returns
    -------
    (dx, dv, dp1, ds, dsd, daf), and the operator force on the platform (N)

    Notes
    -----
    Mechanics, Eq. (2) with the finger: (m + m_h) x'' = fg + f_op - b x' + f_fric + f_stop.
    The spool (second order) and the accelerometer lag (first order) are linear;
    the kernel steps them with :func:`rk4_linear_coefficients`.
    """
    acc, dp1, f_op = axis_rates_c(pc, x, v, p1, s, f_free, kh, bh)
    dsd = pc[PC_WN2] * (s_cmd - s) - pc[PC_2ZWN] * sd
    daf = (acc - af) * pc[PC_INV_TAU_ACC]
    return v, acc, dp1, sd, dsd, daf, f_op


@inline_kernel
def axis_derivative(pc, j, x, v, p1, s, sd, af, volt, xi, vi, fi, kh, bh):
    """Time derivative of one axis' state, constants ``pc[:, j]``, for valve
    voltage ``volt`` and the operator's intent: position xi (m), velocity vi
    (m/s), force fi (N), finger stiffness kh (N/m) and damping bh (N s/m) (see
    :func:`axis_derivative_c`)."""
    c = consts_at(pc, j)
    return axis_derivative_c(c, x, v, p1, s, sd, af, spool_command(c, volt),
                             fi + kh * xi + bh * vi, kh, bh)


@kernel
def null_spool_positions(pc, p1):
    """Spool position (-1..1) at which the head chamber of each variant (column of
    ``pc``) is in flow balance at head pressure ``p1[j]`` (Pa), at rest (bisection)."""
    out = np.empty(pc.shape[1])
    for j in range(pc.shape[1]):
        lo, hi = -1.0, 1.0
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if chamber_dp1_dt(pc, j, p1[j], mid, 0.0, 0.0) > 0.0:
                hi = mid
            else:
                lo = mid
        out[j] = 0.5 * (lo + hi)
    return out


def equilibrium_head_pressure_pa(cfg: DeviceConfig, force_n: float = 0.0) -> float:
    """Head pressure that makes the generation force ``force_n``."""
    return (force_n + _force_offset_n(cfg)) / cfg.cylinder.head_area_m2


def force_range_n(cfg: DeviceConfig) -> tuple[float, float]:
    """Generation force with the head chamber at atmosphere and at supply (N)."""
    c, pn = cfg.cylinder, cfg.pneumatic
    off = _force_offset_n(cfg)
    return (pn.atmospheric_pressure_pa * c.head_area_m2 - off,
            pn.supply_pressure_pa * c.head_area_m2 - off)

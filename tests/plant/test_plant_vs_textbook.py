"""The compiled plant against an independent textbook model integrated by SciPy.

The derivative below is written from the physics (docs/parameters.md,
shared/PHYSICS.md) and the configuration alone: no folded constant, no kernel
function. ``scipy.integrate.solve_ivp`` (adaptive, tight tolerances) integrates
it over a valve-voltage chirp held per controller period (the D/A's zero-order
hold) while the finger's intent moves. The kernel's fixed-step RK4 must follow
it to within its own truncation error: a wrong sign, a missing term or a wrong
constant anywhere in the folded kernel shows as a trajectory that drifts away.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from palpsim.layout import IN_B, IN_K, IN_X, N_INPUT
from palpsim.operator import Sinusoid
from palpsim.params import in_series, preset
from palpsim.plant.silicone import silicone_contact
from palpsim.simulate.run import ClosedLoopRun


def _phi(r, b, rl):
    """ISO 6358 flow function with a linear (laminar) branch from rl to r = 1."""
    if r <= b:
        return 1.0
    if r < rl:
        return math.sqrt(1.0 - ((r - b) / (1.0 - b)) ** 2)
    return math.sqrt(1.0 - ((rl - b) / (1.0 - b)) ** 2) * (1.0 - r) / (1.0 - rl)


def _textbook_rhs(cfg, silicone=None):
    """The axis' derivative; with ``silicone`` = (k_s, b_s) the fingertip is a mass of
    its own on the silicone (two more states, its position and velocity)."""
    c, pn, va, me, op = cfg.cylinder, cfg.pneumatic, cfg.valve, cfg.mechanics, cfg.operator
    a1 = math.pi * c.bore_m ** 2 / 4.0
    ar = math.pi * c.rod_diameter_m ** 2 / 4.0
    a2 = a1 - ar
    v0 = c.dead_volume_m3 + pn.tube_volume_m3
    rt = pn.gas_constant_j_per_kg_k * pn.gas_temperature_k
    cq = (va.sonic_conductance_m3_per_s_pa * va.reference_density_kg_per_m3
          * math.sqrt(va.reference_temperature_k / pn.gas_temperature_k))
    b, rl = va.critical_pressure_ratio, va.laminar_pressure_ratio
    wn = 2.0 * math.pi * va.spool_natural_frequency_hz
    m = me.moving_mass_kg + (0.0 if silicone else op.finger_mass_kg)
    half = c.stroke_m / 2.0

    def mdot(pu, pd, opening):  # signed mass flow from pu to pd (kg/s)
        hi, lo = max(pu, pd), min(pu, pd)
        q = cq * opening * hi * _phi(lo / hi, b, rl)
        return q if pu >= pd else -q

    def rhs(volt, xi, vi, kh, bh):
        s_cmd = min(max((volt - va.neutral_voltage_v)
                        / (va.full_scale_voltage_v - va.neutral_voltage_v), -1.0), 1.0)

        def f(_t, y):
            x, v, p1, s, sd = y[:5]
            xi_t = xi(_t)
            open_in = min(max(s + va.underlap, 0.0), 1.0)
            open_out = min(max(va.underlap - s, 0.0), 1.0)
            q_sup = mdot(pn.supply_pressure_pa, p1, open_in)      # + into the chamber
            q_exh = mdot(p1, pn.atmospheric_pressure_pa, open_out)  # + out of the chamber
            # energy balance (Richer & Hurmuzlu): entering gas with a_in, leaving a_out
            e_in = pn.filling_exponent * (max(q_sup, 0.0) + max(-q_exh, 0.0))
            e_out = pn.venting_exponent * (max(-q_sup, 0.0) + max(q_exh, 0.0))
            vol = max(v0 + a1 * (half + x), 0.05 * v0)
            dp1 = (rt * (e_in - e_out) - pn.work_exponent * p1 * a1 * v) / vol
            fg = p1 * a1 - pn.rod_pressure_pa * a2 - pn.atmospheric_pressure_pa * ar
            if silicone:  # the hand holds the fingertip, the silicone joins it to the platform
                xf, vf = y[5:]
                f_op = silicone[0] * (xf - x) + silicone[1] * (vf - v)
                af = (kh * (xi_t - xf) + bh * (vi - vf) - f_op) / op.finger_mass_kg
            else:
                f_op = kh * (xi_t - x) + bh * (vi - v)
            e = me.friction_smoothing_velocity_m_per_s
            sgn = v * (abs(v) + e) / (v * v + e * abs(v) + e * e)  # documented smooth sign
            fc, fs = me.coulomb_friction_n, me.stribeck_friction_n
            stribeck = max(fs - fc, 0.0) / (1.0 + (v / me.stribeck_velocity_m_per_s) ** 2)
            f_fric = -(fc + stribeck) * sgn
            pen = x - min(max(x, -half), half)
            f_stop = -me.end_stop_stiffness_n_per_m * pen - (
                me.end_stop_damping_n_s_per_m * v if pen != 0.0 else 0.0)
            acc = (fg + f_op - me.viscous_damping_n_s_per_m * v + f_fric + f_stop) / m
            dsd = wn * wn * (s_cmd - s) - 2.0 * va.spool_damping_ratio * wn * sd
            return [v, acc, dp1, sd, dsd] + ([y[6], af] if silicone else [])
        return f
    return rhs


@pytest.mark.parametrize("integrator", ["rk4", "etdrk4"])
@pytest.mark.parametrize("friction, contact", [(True, "rigid"), (False, "rigid"),
                                               (True, "silicone")])
def test_compiled_plant_follows_solve_ivp_over_a_chirp_with_a_moving_hand(friction, contact,
                                                                          integrator):
    # the model against the textbook at 0.1 ms, where either integrator's own error is
    # far below these bounds (the default step's error is the accuracy study's subject,
    # tests/simulate/test_integration_guard.py); both kernel paths (rigid, in series)
    cfg = preset()
    cfg = cfg.replace(controller=cfg.controller.replace(plant_step_s=1e-4,
                                                        plant_integrator=integrator))
    silicone = None
    if contact == "silicone":  # the breast model in series, its stiffness from plant.silicone
        cfg = in_series(cfg)
        sil = silicone_contact(cfg.breast_model)
        silicone = (sil.tangential_stiffness_n_per_m, sil.tangential_damping_n_s_per_m)
    if not friction:
        cfg = cfg.replace(mechanics=cfg.mechanics.replace(coulomb_friction_n=0.0,
                                                          stribeck_friction_n=0.0))
    ts = cfg.controller.control_period_s
    duration = 0.6
    n_ticks = int(round(duration / ts))

    def chirp(t):  # 1 -> 13 Hz around neutral, different on each axis
        t = np.asarray(t)
        ph = 2 * np.pi * (1.0 * t + 10.0 * t ** 2)
        return np.stack([5.0 + 0.6 * np.sin(ph), 5.0 - 0.4 * np.sin(1.3 * ph)], axis=-1)

    op = Sinusoid(amplitude_m=0.004, frequency_hz=2.0, fade_in_s=0.0)
    run = ClosedLoopRun([cfg], duration, operator=op, voltage_override=chirp)
    run.xs[:, 1, 0] = 0.0
    x0 = run.xs[:, :, 0].copy()
    inputs = run.inputs[:, :, 0].copy()
    run.advance(0, n_ticks, np.zeros((1, n_ticks, run.n_axes * 4)))
    got = run.xs[:, :, 0]

    rhs = _textbook_rhs(cfg, silicone)
    volts = chirp(np.arange(n_ticks) * ts)
    for ax in range(cfg.n_axes):
        base = ax * N_INPUT
        y = list(x0[ax, :5]) + (list(x0[ax, 6:8]) if silicone else [])
        swing = []
        for k in range(n_ticks):
            xa, xb = inputs[k, base + IN_X], inputs[k + 1, base + IN_X]
            kh, bh = inputs[k, base + IN_K], inputs[k, base + IN_B]
            vi = (xb - xa) / ts

            def xi(t, xa=xa, vi=vi, k=k):
                return xa + vi * (t - k * ts)
            sol = solve_ivp(rhs(volts[k, ax], xi, vi, kh, bh), (k * ts, (k + 1) * ts), y,
                            method="LSODA", rtol=1e-10,
                            atol=[1e-12, 1e-10, 1e-4, 1e-10, 1e-7]
                            + [1e-12, 1e-10] * bool(silicone))
            y = list(sol.y[:, -1])
            swing.append(y[2])
        assert np.ptp(swing) > 3e4  # the chirp moves the head pressure by more than 0.3 bar
        assert abs(y[1]) > 0.01  # the platform is moving at the end: velocity is compared
        # measured: 3e-9 m, 2e-7 m/s, 0.06 Pa, 2e-9 (RK4 at 0.1 ms against LSODA at
        # 1e-10); leaving out the rod's atmospheric term alone moves x by 2.5e-4 m
        assert got[ax, 0] == pytest.approx(y[0], abs=1e-7)   # position (m)
        assert got[ax, 1] == pytest.approx(y[1], abs=5e-6)   # velocity (m/s)
        assert got[ax, 2] == pytest.approx(y[2], abs=2.0)    # head pressure (Pa)
        assert got[ax, 3] == pytest.approx(y[3], abs=1e-7)   # spool
        if silicone:  # the fingertip; and the silicone is strained (it is in the loop)
            assert got[ax, 6] == pytest.approx(y[5], abs=1e-7)
            assert got[ax, 7] == pytest.approx(y[6], abs=5e-6)
            assert abs(y[5] - y[0]) > 1e-4

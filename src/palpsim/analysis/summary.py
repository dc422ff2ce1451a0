"""``palpsim analyze``: one result dict for a configuration, and the design aid."""

from __future__ import annotations

import math

import numpy as np

from ..params import DeviceConfig
from .models import build_loop
from .stability import (
    SWEEPS,
    colgate_bound,
    force_loop_report,
    max_stable_stiffness,
    min_robust_tq,
    stiffness_limit,
    sweep,
    z_width,
)

MARGIN = 0.7  # recommended stiffness limit = 70 % of the predicted one


def analyze_config(cfg: DeviceConfig, gain_ratio: float = 2.0, sweeps: bool = True,
                   zwidth: bool = True) -> dict:
    """Every number of ``palpsim analyze`` (SI inside; the JSON adds N/mm keys)."""
    c = cfg.controller
    fl = force_loop_report(cfg)
    kmax = stiffness_limit(cfg)
    tq_min = min_robust_tq(cfg, gain_ratio)
    b_phys = cfg.mechanics.viscous_damping_n_s_per_m
    net_b = b_phys - c.damping_compensation_n_s_per_m
    out = {
        "force_bandwidth_hz": fl.bandwidth_hz,
        "force_loop_gain_margin_db": fl.margins.gain_margin_db,
        "force_loop_phase_margin_deg": fl.margins.phase_margin_deg,
        "force_loop_gain_crossover_hz": fl.margins.gain_crossover_hz,
        "force_loop_phase_crossover_hz": fl.margins.phase_crossover_hz,
        "bode": {"frequency_hz": fl.frequency_hz.tolist(),
                 "magnitude_db": fl.magnitude_db.tolist(),
                 "phase_deg": fl.phase_deg.tolist()},
        "max_stable_stiffness_n_per_m": kmax,
        "max_stable_stiffness_n_per_mm": kmax / 1000.0,
        "max_stable_stiffness_operating_point": "contact point of the stability probe "
                                                "(palpsim.experiments.limit)",
        "configured_max_stiffness_n_per_mm": c.max_stiffness_n_per_m / 1000.0,
        "gain_ratio": gain_ratio,
        "min_robust_tq_s": tq_min,
        "configured_tq_s": c.q_time_constant_s,
        "configured_tq_robust": bool(c.q_time_constant_s >= tq_min),
        "colgate_max_stiffness_n_per_mm": colgate_bound(b_phys, c.control_period_s) / 1000.0,
        "colgate_max_stiffness_net_damping_n_per_mm":
            colgate_bound(max(net_b, 0.0), c.control_period_s) / 1000.0,
        "colgate_damping_n_s_per_m": b_phys,
        "net_device_damping_n_s_per_m": net_b,
        "control_period_s": c.control_period_s,
        "model": "ZOH-exact Eq. (1)-(2) linearised at null + light finger + spool + "
                 "lagged accelerometer; DOB, compensation and velocity filter as implemented",
    }
    if sweeps:
        out["sweeps"] = {name: sweep(cfg, name, gain_ratio=gain_ratio) for name in SWEEPS}
    if zwidth:
        z = z_width(cfg)
        out["z_width"] = {k: np.asarray(v).tolist() for k, v in z.items()}
    return out


def recommend(cfg: DeviceConfig, gain_ratio: float = 2.0, margin: float = MARGIN) -> dict:
    """Propose Tq, m_hat, b_hat and a stiffness limit, with the reasons in sentences."""
    c = cfg.controller
    ts = c.control_period_s
    tq_min = min_robust_tq(cfg, gain_ratio)
    # 1.5x the robust minimum, rounded up to 0.5 ms: smaller Tq renders stiffer walls here
    tq = math.ceil(1.5 * tq_min / 5e-4) * 5e-4 if math.isfinite(tq_min) else c.q_time_constant_s
    m, b = cfg.mechanics.moving_mass_kg, cfg.mechanics.viscous_damping_n_s_per_m
    target = c.max_stiffness_n_per_m
    best = None
    fracs = (1.0, 0.75, 0.5, 0.25, 0.0)
    table = []
    for fm in fracs:
        for fb in fracs:
            k = max_stable_stiffness(build_loop(cfg, q_time_constant_s=tq,
                                                mass_compensation_kg=fm * m,
                                                damping_compensation_n_s_per_m=fb * b))
            table.append((fm, fb, k))
    # most compensation (transparency) that still reaches the configured stiffness with margin
    ok = [r for r in table if margin * r[2] >= target]
    if ok:
        best = max(ok, key=lambda r: (r[0] + r[1], r[2]))
    else:
        best = max(table, key=lambda r: r[2])
    fm, fb, k = best
    k_now = stiffness_limit(cfg)
    reasons = [
        f"Tq = {tq * 1e3:.1f} ms: the force loop stays stable for a plant gain between "
        f"1/{gain_ratio:g} and {gain_ratio:g} times the linearised one down to Tq = "
        f"{tq_min * 1e3:.2f} ms ({tq_min / ts:.2f} periods); 1.5 times that leaves room for "
        "unmodelled lag, and in this loop a smaller Tq renders a stiffer wall (the DOB makes "
        "the plant follow the faster nominal model), so Tq should not be larger either.",
        f"m_hat = {fm * m:.3g} kg and b_hat = {fb * b:.3g} N s/m ({fm:.0%} and {fb:.0%} of the "
        f"device's m = {m:g} kg, b = {b:g} N s/m): compensation cancels the restriction "
        "force but removes the damping and inertia that stabilise the virtual spring "
        "acting through the lag of the force loop, so it is the most that still leaves "
        + (f"{margin:.0%} of the stiffness limit above the configured "
           f"{target / 1e3:g} N/mm." if ok else
           f"a usable stiffness; no setting reaches the configured {target / 1e3:g} N/mm "
           "with margin, so compensation is switched down to what maximises the limit."),
        f"Stiffness limit {margin * k / 1e3:.2f} N/mm: {margin:.0%} of the predicted "
        f"{k / 1e3:.2f} N/mm with these settings (the current settings give "
        f"{k_now / 1e3:.2f} N/mm); the margin covers the change of Tp, Kp and Kv with "
        "force and position (the limit drops by about 15 % at the contact point of the "
        "stiffness experiment) and a firmer finger.",
    ]
    if c.velocity_filter_hz > 10.0 and fb > 0.0:  # v_f only enters through b_hat
        k10 = max_stable_stiffness(build_loop(cfg, q_time_constant_s=tq,
                                              mass_compensation_kg=fm * m,
                                              damping_compensation_n_s_per_m=fb * b,
                                              velocity_filter_hz=10.0))
        reasons.append(f"A slower velocity filter also helps: at 10 Hz instead of "
                       f"{c.velocity_filter_hz:g} Hz the limit would be {k10 / 1e3:.2f} N/mm.")
    return {"q_time_constant_s": tq, "mass_compensation_kg": fm * m,
            "damping_compensation_n_s_per_m": fb * b,
            "max_stiffness_n_per_mm": margin * k / 1e3,
            "predicted_limit_n_per_mm": k / 1e3, "margin": margin,
            "reasons": reasons}

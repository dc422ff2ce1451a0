"""The plant integrator's accuracy study (issue 19), as JSON and a markdown table:
python bench/integrator_accuracy.py [--quick] [--candidates rk4:0.125,etdrk4:1] [--out DIR]

1. The reference, RK4 at 0.01 ms, against SciPy's ``solve_ivp`` (Radau, rtol 1e-10):
   the plant driven open loop by the valve voltages a closed-loop force step put out
   (held per controller period, as the D/A does), no finger on the platform; the worst
   difference of position, velocity, head pressure and spool over the run.
2. Each candidate (an integrator, ``rk4`` or ``etdrk4``, at a step) against the
   reference:
   - RK4 stable for every fast mode the candidate steps by RK4
     (:func:`palpsim.simulate.stability.checked_modes`), at the preset and at all 2^11
     corners of the calibration's assumed ranges (the candidate's runs bypass the
     check, so a step outside the region is still measured);
   - the paper's experiments (:data:`palpsim.experiments.accuracy.STUDY_EXPERIMENTS`,
     full scenarios unless --quick): every metric row ``palpsim reproduce`` reports
     (deviation relative to the metric's scale, verdicts equal) and the worst
     generation-force and position error;
   - every rendering method at 1 kHz with an 8 N/mm lump;
   - the chamber's stiff mode measured: the valve held fully open, filling and
     venting, at the preset and at the corner with the fastest chamber mode;
   - the preset's simulated stiffness limit (the same bisection bracket);
   - reported only: the silicone breast model in series and the 3-axis device on a
     force step.
   A candidate holds when all of them hold: every row within 1 %
   (:data:`palpsim.experiments.accuracy.TOLERANCE_REL`), every verdict equal, no mode
   outside RK4's region, the held-open p1 ending within 1 Pa of the reference, and the
   stiffness limit in the reference's bisection bracket.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def solve_ivp_check(duration_s: float = 1.0, rtol: float = 1e-10) -> dict:
    """RK4 at the reference step against Radau, open loop on the free platform."""
    from scipy.integrate import solve_ivp

    from palpsim.experiments.accuracy import REFERENCE_STEP_S, reference_config
    from palpsim.layout import X_ACC, X_P1, X_POS, X_SPOOL, X_SPOOL_RATE, X_VEL
    from palpsim.params import free_platform, preset
    from palpsim.plant.hifi import axis_derivative, axis_plant_consts, plant_consts
    from palpsim.simulate.run import simulate

    cfg = reference_config(free_platform(preset()))
    period = cfg.controller.control_period_s
    # the voltages of a closed-loop force step (1 N at 0.1 s, 3 N at 0.5 s) on this device
    closed = simulate(cfg, duration_s, settle_s=0.0, force_reference=lambda t: (
        np.where(t >= 0.1, 1.0, 0.0) + np.where(t >= 0.5, 2.0, 0.0)))
    volt = np.asarray(closed["valve_voltage_v"])
    n_ticks = len(volt)
    def held(t):  # tick k's voltage over [k T, (k + 1) T)
        return volt[np.minimum(np.round(np.asarray(t) / period).astype(int), n_ticks - 1)]

    rk4 = simulate(cfg, duration_s, voltage_override=held, settle_s=0.0)
    pcs = axis_plant_consts(plant_consts(cfg)[:, None], cfg.n_axes)
    idx = (X_POS, X_VEL, X_P1, X_SPOOL, X_SPOOL_RATE, X_ACC)
    from palpsim.layout import IN_B, IN_F, IN_K, IN_X, N_INPUT
    from palpsim.operator import Hold
    from palpsim.simulate.run import build_inputs, initial_state

    # the hand holding the finger (Hold: a spring-damper to a fixed intent), as the
    # kernel sees it: f_op = f0 + df (t - t_k) / T - kh x - bh v over tick k
    u = build_inputs(cfg, Hold(), np.arange(n_ticks + 1) * period)[:, :, 0]

    def operator(k: int, ax: int) -> tuple[float, float, float, float]:
        b = ax * N_INPUT
        xa, dxa = u[k, b + IN_X], u[k + 1, b + IN_X] - u[k, b + IN_X]
        kh, bh = u[k, b + IN_K], u[k, b + IN_B]
        return u[k, b + IN_F] + kh * xa + bh * dxa / period, kh * dxa, kh, bh

    y = initial_state(cfg, np.zeros(cfg.n_axes))[:, idx].ravel()
    scale = np.tile([1e-3, 1e-2, 1e4, 1e-2, 1.0, 1e-1], cfg.n_axes)
    states = [y.copy()]
    for k in range(n_ticks - 1):
        ops = [operator(k, ax) for ax in range(cfg.n_axes)]

        def rhs(t, s, k=k, ops=ops):
            d = np.empty_like(s)
            for ax in range(cfg.n_axes):
                z = s[6 * ax:6 * ax + 6]
                f0, df, kh, bh = ops[ax]
                d[6 * ax:6 * ax + 6] = axis_derivative(
                    pcs[ax], 0, z[0], z[1], z[2], z[3], z[4], z[5], volt[k, ax],
                    0.0, 0.0, f0 + df * t / period, kh, bh)[:6]
            return d
        sol = solve_ivp(rhs, (0.0, period), y, method="Radau", rtol=rtol, atol=rtol * scale)
        y = sol.y[:, -1]
        states.append(y.copy())
    s = np.array(states).reshape(n_ticks, cfg.n_axes, 6)
    names = ("position_m", "velocity_m_per_s", "true_head_pressure_pa", "spool_position")
    out = {"duration_s": duration_s, "reference_step_s": REFERENCE_STEP_S, "rtol": rtol}
    for i, name in enumerate(names):
        a = np.asarray(rk4[name])
        err = float(np.max(np.abs(a - s[:, :, i])))
        out[f"max_abs_error_{name}"] = err
        out[f"range_{name}"] = float(np.ptp(s[:, :, i]))
    return out


Candidate = tuple  # (integrator, step_s)


def label(c: Candidate) -> str:
    return f"{c[0]} {c[1] * 1e3:g} ms"


def study(candidates: list[Candidate], quick: bool) -> dict:
    from palpsim.experiments.accuracy import (
        REFERENCE_STEP_S,
        STUDY_EXPERIMENTS,
        TOLERANCE_REL,
        compare,
        reference_config,
        run_experiment,
        with_plant_step,
    )
    from palpsim.params import preset

    cfg = preset()
    rows = []
    for name in STUDY_EXPERIMENTS:
        t0 = time.perf_counter()
        ref = run_experiment(name, reference_config(cfg), quick)
        t_ref = time.perf_counter() - t0
        for cand in candidates:
            integ, h = cand
            t0 = time.perf_counter()
            c = compare(name, with_plant_step(cfg, h, integ), h, reference=ref, quick=quick)
            worst = max(c.rows, key=lambda r: r["deviation"]) if c.rows else None
            rows.append({"experiment": name, "candidate": label(cand), "integrator": integ,
                         "step_s": h, "holds": c.holds,
                         "worst_deviation": c.worst_deviation,
                         "worst_row": None if worst is None else
                         f"{worst['metric']} [{worst['setting']}, {worst['axis']}]",
                         "verdicts_equal": all(r["verdict"] == r["verdict_reference"]
                                               for r in c.rows),
                         "max_force_error_n": c.max_force_error_n,
                         "max_position_error_m": c.max_position_error_m,
                         "run_s": time.perf_counter() - t0, "reference_run_s": t_ref,
                         "rows": c.rows})
            print(f"{name}, {label(cand)}: worst {c.worst_deviation:.2e} "
                  f"({rows[-1]['worst_row']}), force {c.max_force_error_n:.2e} N, "
                  f"holds {c.holds}", flush=True)
    per = {}
    for cand in candidates:
        sel = [r for r in rows if r["candidate"] == label(cand)]
        per[label(cand)] = {"integrator": cand[0], "step_s": cand[1],
                            "holds": all(r["holds"] for r in sel),
                            "worst_deviation": max(r["worst_deviation"] for r in sel),
                            "max_force_error_n": max(r["max_force_error_n"] for r in sel),
                            "max_position_error_m": max(r["max_position_error_m"]
                                                        for r in sel),
                            "run_s": sum(r["run_s"] for r in sel)}
    return {"quick": quick, "tolerance_rel": TOLERANCE_REL, "reference_step_s": REFERENCE_STEP_S,
            "reference_integrator": "rk4", "per_candidate": per, "rows": rows}


RENDER_K_N_PER_M = 8000.0
"""Beyond the paper: an 8 N/mm lump (a carcinoma, issue 15) at 1 kHz with every
rendering method (the preset's rendering values, not a design per rate): the stable
verdicts of the press and of the trace, and the felt stiffness and the trace's radius
error of the runs the reference finds stable."""


def rendering_1khz(candidates: list[Candidate]) -> list[dict]:
    from palpsim.analysis.rendering import at_period, with_method
    from palpsim.experiments import rendering as er
    from palpsim.experiments.accuracy import (
        REFERENCE_INTEGRATOR,
        REFERENCE_STEP_S,
        TOLERANCE_REL,
        with_plant_step,
    )
    from palpsim.params import RENDERING_METHODS, preset

    def run(integ, h):
        cfgs = [with_plant_step(with_method(at_period(preset(), 1e-3), m), h, integ)
                for m in RENDERING_METHODS]
        felt, ok = er.felt_stiffness_n_per_mm(cfgs, RENDER_K_N_PER_M)
        tr = er.trace(cfgs, RENDER_K_N_PER_M)
        return felt, ok, tr

    ref = run(REFERENCE_INTEGRATOR, REFERENCE_STEP_S)
    out = []
    for cand in candidates:
        integ, h = cand
        if abs(1e-3 / h - round(1e-3 / h)) > 1e-9:
            out.append({"candidate": label(cand), "step_s": h, "holds": False,
                        "why": "does not divide the 1 ms controller period"})
            print(f"rendering at 1 kHz: {h * 1e3:g} ms does not divide 1 ms", flush=True)
            continue
        felt, ok, tr = run(integ, h)
        # numbers of the runs the reference finds stable (an oscillating press has no
        # felt stiffness); the verdicts of all of them must be equal
        sp, st = np.asarray(ref[1], bool), np.asarray(ref[2].stable, bool)
        dev = float(np.max(np.abs(felt[sp] - ref[0][sp]) / np.abs(ref[0][sp]))) \
            if sp.any() else 0.0
        rr = ref[2].radius_error_mm[st]
        dev_trace = float(np.max(np.abs(tr.radius_error_mm[st] - rr))
                          / max(np.max(np.abs(rr)), 1e-12)) if st.any() else 0.0
        same = bool(np.array_equal(ok, ref[1]) and np.array_equal(tr.stable, ref[2].stable))
        out.append({"candidate": label(cand), "step_s": h, "methods": list(RENDERING_METHODS),
                    "felt_n_per_mm": felt.tolist(), "felt_reference_n_per_mm": ref[0].tolist(),
                    "press_stable_reference": sp.tolist(), "trace_stable_reference": st.tolist(),
                    "felt_deviation": dev, "trace_radius_deviation": dev_trace,
                    "verdicts_equal": same,
                    "holds": bool(same and dev <= TOLERANCE_REL and dev_trace <= TOLERANCE_REL)})
        print(f"rendering at 1 kHz, 8 N/mm, {label(cand)}: felt {dev:.2e}, trace radius "
              f"{dev_trace:.2e}, verdicts equal {same}", flush=True)
    return out


def corner_configs() -> list:
    """The preset and every corner of the calibration's assumed ranges (the
    configurations its Monte Carlo and the example studies draw)."""
    import itertools

    from palpsim.params import preset
    from palpsim.targets import apply_values, load_targets

    base = preset()
    assumed = load_targets().assumed
    return [base] + [apply_values(base, {a.key: v for a, v in zip(assumed, corner)})
                     for corner in itertools.product(*[(a.low, a.high) for a in assumed])]


def unstable_modes(configs: list, cand: Candidate) -> list[str]:
    """The fast modes the candidate steps by RK4 (simulate.stability.checked_modes) that
    are outside RK4's region at its step, in any of ``configs``."""
    from palpsim.experiments.accuracy import with_plant_step
    from palpsim.simulate.stability import checked_modes, rk4_stable

    out = set()
    for cfg in configs:
        for name, lam in checked_modes(with_plant_step(cfg, cand[1], cand[0])):
            if not rk4_stable(cand[1], lam):
                out.add(name)
    return sorted(out)


def valve_held_open(configs: list, candidates: list[Candidate], duration_s: float = 0.6
                    ) -> dict:
    """The chamber's stiff mode measured, not only its eigenvalue: the valve held fully
    open (filling to supply, venting to atmosphere) on the free platform, at the preset and
    at the corner with the fastest chamber mode; the worst |p1 - reference| over the run
    and at its end."""
    from palpsim.experiments.accuracy import reference_config, with_plant_step
    from palpsim.params import free_platform
    from palpsim.simulate.run import simulate
    from palpsim.simulate.stability import _laminar_lambdas

    stiff = max(configs[1:], key=lambda c: float(np.max(np.abs(_laminar_lambdas(c)))))

    def p1(cfg, volt):
        rec = simulate(free_platform(cfg), duration_s, settle_s=0.0,
                       voltage_override=lambda t: np.full(len(t), volt))
        return np.asarray(rec["true_head_pressure_pa"])[:, 0]

    out = {}
    for cand in candidates:
        worst = {"max_abs_error_pa": 0.0, "end_abs_error_pa": 0.0}
        for cfg in (configs[0], stiff):
            for volt in (10.0, 0.0):
                ref = p1(reference_config(cfg), volt)
                got = p1(with_plant_step(cfg, cand[1], cand[0]), volt)
                worst["max_abs_error_pa"] = max(worst["max_abs_error_pa"],
                                                float(np.max(np.abs(got - ref))))
                worst["end_abs_error_pa"] = max(worst["end_abs_error_pa"],
                                                float(abs(got[-1] - ref[-1])))
        out[label(cand)] = worst
        print(f"valve held open, {label(cand)}: worst {worst['max_abs_error_pa']:.3g} Pa, "
              f"at the end {worst['end_abs_error_pa']:.3g} Pa", flush=True)
    return out


def stiffness_limits(candidates: list[Candidate]) -> dict:
    """The simulated stiffness limit (experiments.limit: bisection to 1/512 of the
    grid's spacing) of the preset at each candidate and at the reference."""
    from palpsim.experiments.accuracy import reference_config, with_plant_step
    from palpsim.experiments.limit import simulated_stiffness_limit
    from palpsim.params import preset

    def limit(cfg):
        r = simulated_stiffness_limit(cfg)
        return {"limit_n_per_m": float(r.limit_n_per_m[0]),
                "stable_n_per_m": float(r.stable_n_per_m[0]),
                "unstable_n_per_m": float(r.unstable_n_per_m[0])}

    out = {"reference": limit(reference_config(preset()))}
    for cand in candidates:
        out[label(cand)] = limit(with_plant_step(preset(), cand[1], cand[0]))
        print(f"stiffness limit, {label(cand)}: {out[label(cand)]['limit_n_per_m']:.1f} N/m "
              f"(reference {out['reference']['limit_n_per_m']:.1f})", flush=True)
    return out


def other_devices(candidates: list[Candidate]) -> dict:
    """Reported, not a criterion: the silicone breast model in series and the 3-axis
    device (neither is in the paper's experiments) following a force step (1 N at 0.2 s,
    3 N at 1 s, 2 s) on every axis: the worst generation-force and position difference
    against the reference."""
    from palpsim.experiments.accuracy import reference_config, with_plant_step
    from palpsim.params import in_series, preset, three_axis
    from palpsim.simulate.run import simulate

    def run(cfg):
        def fr(t):
            f = np.where(np.asarray(t) >= 0.2, 1.0, 0.0) + np.where(np.asarray(t) >= 1.0,
                                                                      2.0, 0.0)
            return np.repeat(f[:, None], cfg.n_axes, axis=1)
        rec = simulate(cfg, 2.0, force_reference=fr, settle_s=0.0)
        return np.asarray(rec["generation_force_n"]), np.asarray(rec["position_m"])

    out = {}
    for name, cfg in (("silicone in series", in_series(preset())),
                      ("3 axes", three_axis(preset()))):
        fr, xr = run(reference_config(cfg))
        for cand in candidates:
            f, x = run(with_plant_step(cfg, cand[1], cand[0]))
            out.setdefault(label(cand), {})[name] = {
                "max_force_error_n": float(np.max(np.abs(f - fr))),
                "max_position_error_m": float(np.max(np.abs(x - xr)))}
            print(f"{name}, {label(cand)}: force {out[label(cand)][name]['max_force_error_n']:.2e}"
                  f" N, position {out[label(cand)][name]['max_position_error_m'] * 1e6:.3g} um",
                  flush=True)
    return out


def table(doc: dict) -> str:
    lines = ["| candidate | holds (all) | paper experiments: worst deviation (share of the "
             "metric's scale) | worst force error, stable runs (N) | worst position error, "
             "stable runs (um) | 1 kHz, 8 N/mm, every method: holds | valve held open: "
             "worst / final p1 error (Pa) | fast modes outside RK4's stability region "
             "(preset or a corner of the assumed ranges) | stiffness limit (N/mm; reference "
             f"{doc['stiffness_limit']['reference']['limit_n_per_m'] / 1e3:.4g}) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, v in doc["per_candidate"].items():
        vo = doc["valve_held_open"][name]
        lines.append(f"| {name} | {'yes' if v['holds'] else 'no'} | "
                     f"{v['worst_deviation']:.2e} | {v['max_force_error_n']:.2e} | "
                     f"{v['max_position_error_m'] * 1e6:.2f} | "
                     f"{'yes' if v.get('rendering_1khz_holds') else 'no'} | "
                     f"{vo['max_abs_error_pa']:.3g} / {vo['end_abs_error_pa']:.2g} | "
                     f"{', '.join(v.get('rk4_unstable_modes', [])) or 'none'} | "
                     f"{doc['stiffness_limit'][name]['limit_n_per_m'] / 1e3:.4g} |")
    return "\n".join(lines)


VALVE_OPEN_END_TOLERANCE_PA = 1.0
"""A candidate holds the valve-held-open check when p1 ends within 1 Pa of the reference
(the fill settles; an RK4 step outside its region oscillates about the end value)."""

DEFAULT_CANDIDATES = ("rk4:0.1,rk4:0.125,rk4:0.25,rk4:0.5,rk4:1,etdrk4:0.125,etdrk4:0.5,"
                      "etdrk4:1,etdrk4:1.25,etdrk4:1.6666666666666667,etdrk4:2.5")
"""RK4 from the former 0.1 ms up, and the exponential step up to 2.5 ms (every step that
divides the 5 ms controller period from 1 ms on)."""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--candidates", default=DEFAULT_CANDIDATES,
                    help="integrator:step_ms, comma-separated")
    ap.add_argument("--out", default="out/integrator_accuracy")
    ap.add_argument("--no-ivp", action="store_true")
    args = ap.parse_args()
    cands = [(c.split(":")[0], float(c.split(":")[1]) * 1e-3)
             for c in args.candidates.split(",")]
    # measure candidates outside RK4's region too (the study reports them as failing)
    import palpsim.simulate.stability as stability

    stability.check_plant_step = lambda cfg: None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {}
    if not args.no_ivp:
        doc["solve_ivp_check"] = solve_ivp_check()
        print(json.dumps(doc["solve_ivp_check"], indent=1), flush=True)
    doc.update(study(cands, args.quick))
    doc["rendering_1khz"] = rendering_1khz(cands)
    configs = corner_configs()
    doc["valve_held_open"] = valve_held_open(configs, cands)
    doc["stiffness_limit"] = stiffness_limits(cands)
    doc["other_devices"] = other_devices(cands)
    ref_limit = doc["stiffness_limit"]["reference"]
    for cand, r in zip(cands, doc["rendering_1khz"]):
        v = doc["per_candidate"][label(cand)]
        v["rendering_1khz_holds"] = r["holds"]
        v["rk4_unstable_modes"] = unstable_modes(configs, cand)
        v["valve_held_open_holds"] = (doc["valve_held_open"][label(cand)]["end_abs_error_pa"]
                                      <= VALVE_OPEN_END_TOLERANCE_PA)
        lim = doc["stiffness_limit"][label(cand)]
        # the same bracket of the bisection: the limit unchanged to its resolution
        v["stiffness_limit_holds"] = (lim["stable_n_per_m"] == ref_limit["stable_n_per_m"]
                                      and lim["unstable_n_per_m"]
                                      == ref_limit["unstable_n_per_m"])
        v["holds"] = bool(v["holds"] and r["holds"] and not v["rk4_unstable_modes"]
                          and v["valve_held_open_holds"] and v["stiffness_limit_holds"])
    ok = [label(c) for c in cands if doc["per_candidate"][label(c)]["holds"]]
    doc["candidates_that_hold"] = ok
    (out / "accuracy.json").write_text(json.dumps(doc, indent=1, default=str))
    (out / "accuracy.md").write_text(table(doc) + "\n")
    print(table(doc))


if __name__ == "__main__":
    main()

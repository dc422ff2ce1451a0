"""The plant integrator's accuracy study (issue 19), as JSON and a markdown table:
python bench/integrator_accuracy.py [--quick] [--steps 0.1,0.2,0.25,0.5,1] [--out DIR]

1. The reference, RK4 at 0.01 ms, against SciPy's ``solve_ivp`` (Radau, rtol 1e-10):
   the plant driven open loop by the valve voltages a closed-loop force step put out
   (held per controller period, as the D/A does), no finger on the platform; the worst
   difference of position, velocity, head pressure and spool over the run.
2. Each candidate step against the reference: RK4 stable for every fast mode of the
   plant (:mod:`palpsim.simulate.stability`; the candidate's runs bypass that check, so
   a step outside the region is still measured), and on the paper's experiments
   (:data:`palpsim.experiments.accuracy.STUDY_EXPERIMENTS`, full scenarios unless
   --quick): every metric row ``palpsim reproduce`` reports (deviation relative to the
   metric's scale, verdicts equal) and the worst generation-force and position error.
   A candidate holds when every row of every experiment is within 1 %
   (:data:`palpsim.experiments.accuracy.TOLERANCE_REL`).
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

    from palpsim.experiments.accuracy import REFERENCE_STEP_S, with_plant_step
    from palpsim.layout import X_ACC, X_P1, X_POS, X_SPOOL, X_SPOOL_RATE, X_VEL
    from palpsim.params import free_platform, preset
    from palpsim.plant.hifi import axis_derivative, axis_plant_consts, plant_consts
    from palpsim.simulate.run import simulate

    cfg = with_plant_step(free_platform(preset()), REFERENCE_STEP_S)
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


def study(steps_s: list[float], quick: bool) -> dict:
    from palpsim.experiments.accuracy import (
        REFERENCE_STEP_S,
        STUDY_EXPERIMENTS,
        TOLERANCE_REL,
        compare,
        run_experiment,
        with_plant_step,
    )
    from palpsim.params import preset

    cfg = preset()
    rows = []
    for name in STUDY_EXPERIMENTS:
        t0 = time.perf_counter()
        ref = run_experiment(name, with_plant_step(cfg, REFERENCE_STEP_S), quick)
        t_ref = time.perf_counter() - t0
        for h in steps_s:
            t0 = time.perf_counter()
            c = compare(name, cfg, h, reference=ref, quick=quick)
            worst = max(c.rows, key=lambda r: r["deviation"]) if c.rows else None
            rows.append({"experiment": name, "step_s": h, "holds": c.holds,
                         "worst_deviation": c.worst_deviation,
                         "worst_row": None if worst is None else
                         f"{worst['metric']} [{worst['setting']}, {worst['axis']}]",
                         "verdicts_equal": all(r["verdict"] == r["verdict_reference"]
                                               for r in c.rows),
                         "max_force_error_n": c.max_force_error_n,
                         "max_position_error_m": c.max_position_error_m,
                         "run_s": time.perf_counter() - t0, "reference_run_s": t_ref,
                         "rows": c.rows})
            print(f"{name} at {h * 1e3:g} ms: worst {c.worst_deviation:.2e} "
                  f"({rows[-1]['worst_row']}), force {c.max_force_error_n:.2e} N, "
                  f"holds {c.holds}", flush=True)
    per_step = {}
    for h in steps_s:
        sel = [r for r in rows if r["step_s"] == h]
        per_step[f"{h:g}"] = {"holds": all(r["holds"] for r in sel),
                              "worst_deviation": max(r["worst_deviation"] for r in sel),
                              "max_force_error_n": max(r["max_force_error_n"] for r in sel),
                              "max_position_error_m": max(r["max_position_error_m"]
                                                          for r in sel)}
    ok = [h for h in steps_s if per_step[f"{h:g}"]["holds"]]
    return {"quick": quick, "tolerance_rel": TOLERANCE_REL, "reference_step_s": REFERENCE_STEP_S,
            "per_step": per_step, "largest_step_that_holds_s": max(ok) if ok else None,
            "rows": rows}


RENDER_K_N_PER_M = 8000.0
"""Beyond the paper: an 8 N/mm lump (a carcinoma, issue 15) at 1 kHz with every
rendering method (the preset's rendering values, not a design per rate): the stable
verdicts of the press and of the trace, and the felt stiffness and the trace's radius
error of the runs the reference finds stable."""


def rendering_1khz(steps_s: list[float]) -> list[dict]:
    from palpsim.analysis.rendering import at_period, with_method
    from palpsim.experiments import rendering as er
    from palpsim.experiments.accuracy import REFERENCE_STEP_S, TOLERANCE_REL, with_plant_step
    from palpsim.params import RENDERING_METHODS, preset

    def run(h):
        cfgs = [with_plant_step(with_method(at_period(preset(), 1e-3), m), h)
                for m in RENDERING_METHODS]
        felt, ok = er.felt_stiffness_n_per_mm(cfgs, RENDER_K_N_PER_M)
        tr = er.trace(cfgs, RENDER_K_N_PER_M)
        return felt, ok, tr

    ref = run(REFERENCE_STEP_S)
    out = []
    for h in steps_s:
        if abs(1e-3 / h - round(1e-3 / h)) > 1e-9:
            out.append({"step_s": h, "holds": False,
                        "why": "does not divide the 1 ms controller period"})
            print(f"rendering at 1 kHz: {h * 1e3:g} ms does not divide 1 ms", flush=True)
            continue
        felt, ok, tr = run(h)
        # numbers of the runs the reference finds stable (an oscillating press has no
        # felt stiffness); the verdicts of all of them must be equal
        sp, st = np.asarray(ref[1], bool), np.asarray(ref[2].stable, bool)
        dev = float(np.max(np.abs(felt[sp] - ref[0][sp]) / np.abs(ref[0][sp]))) \
            if sp.any() else 0.0
        rr = ref[2].radius_error_mm[st]
        dev_trace = float(np.max(np.abs(tr.radius_error_mm[st] - rr))
                          / max(np.max(np.abs(rr)), 1e-12)) if st.any() else 0.0
        same = bool(np.array_equal(ok, ref[1]) and np.array_equal(tr.stable, ref[2].stable))
        out.append({"step_s": h, "methods": list(RENDERING_METHODS),
                    "felt_n_per_mm": felt.tolist(), "felt_reference_n_per_mm": ref[0].tolist(),
                    "press_stable_reference": sp.tolist(), "trace_stable_reference": st.tolist(),
                    "felt_deviation": dev, "trace_radius_deviation": dev_trace,
                    "verdicts_equal": same,
                    "holds": bool(same and dev <= TOLERANCE_REL and dev_trace <= TOLERANCE_REL)})
        print(f"rendering at 1 kHz, 8 N/mm, {h * 1e3:g} ms: felt {dev:.2e}, trace radius "
              f"{dev_trace:.2e}, verdicts equal {same}", flush=True)
    return out


def corner_modes() -> list:
    """The fast modes of the preset and of every corner of the calibration's assumed
    ranges (the configurations its Monte Carlo and the example studies draw)."""
    import itertools

    from palpsim.params import preset
    from palpsim.simulate.stability import fast_modes
    from palpsim.targets import apply_values, load_targets

    base = preset()
    assumed = load_targets().assumed
    out = list(fast_modes(base))
    for corner in itertools.product(*[(a.low, a.high) for a in assumed]):
        out += fast_modes(apply_values(base, {a.key: v for a, v in zip(assumed, corner)}))
    return out


def table(doc: dict) -> str:
    lines = ["| step (ms) | holds (all) | paper experiments: worst deviation (share of the "
             "metric's scale) | worst force error, stable runs (N) | worst position error, "
             "stable runs (um) | 1 kHz, 8 N/mm, every method: holds | fast modes outside "
             "RK4's stability region (preset or a corner of the assumed ranges) |",
             "|---|---|---|---|---|---|---|"]
    for h, v in doc["per_step"].items():
        lines.append(f"| {float(h) * 1e3:g} | {'yes' if v['holds'] else 'no'} | "
                     f"{v['worst_deviation']:.2e} | {v['max_force_error_n']:.2e} | "
                     f"{v['max_position_error_m'] * 1e6:.2f} | "
                     f"{'yes' if v.get('rendering_1khz_holds') else 'no'} | "
                     f"{', '.join(v.get('rk4_unstable_modes', [])) or 'none'} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--steps", default="0.1,0.125,0.2,0.25,0.5,1,2.5")
    ap.add_argument("--out", default="out/integrator_accuracy")
    ap.add_argument("--no-ivp", action="store_true")
    args = ap.parse_args()
    steps = [float(s) * 1e-3 for s in args.steps.split(",")]
    # measure candidates outside RK4's region too (the study reports them as failing)
    import palpsim.simulate.stability as stability

    stability.check_plant_step = lambda cfg: None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {}
    if not args.no_ivp:
        doc["solve_ivp_check"] = solve_ivp_check()
        print(json.dumps(doc["solve_ivp_check"], indent=1), flush=True)
    doc.update(study(steps, args.quick))
    doc["rendering_1khz"] = rendering_1khz(steps)
    from palpsim.simulate.stability import rk4_stable

    modes = corner_modes()
    for r in doc["rendering_1khz"]:
        v = doc["per_step"][f"{r['step_s']:g}"]
        v["rendering_1khz_holds"] = r["holds"]
        unstable = sorted({n for n, lam in modes if not rk4_stable(r["step_s"], lam)})
        v["rk4_unstable_modes"] = unstable
        v["holds"] = bool(v["holds"] and r["holds"] and not unstable)
    ok = [h for h in steps if doc["per_step"][f"{h:g}"]["holds"]]
    doc["largest_step_that_holds_s"] = max(ok) if ok else None
    (out / "accuracy.json").write_text(json.dumps(doc, indent=1, default=str))
    (out / "accuracy.md").write_text(table(doc) + "\n")
    print(table(doc))


if __name__ == "__main__":
    main()

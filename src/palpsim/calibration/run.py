"""``palpsim calibrate``: fit, predict, limits, Monte Carlo, report.

Every sentence the report prints about results is made from the computed values.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..params import DeviceConfig, dumps_config
from ..params import preset as load_preset
from ..targets import Targets, apply_values, get_value
from ..targets.verdicts import describe, holds, target_value
from .fit import FitResult, fit, visibility

# design values the fit targets might see (checked, not fitted): (key, low, high)
DESIGN_CHECKS = (("controller.q_time_constant_s", 0.005, 0.02),
                 ("controller.velocity_filter_hz", 2.0, 20.0),
                 ("controller.damping_compensation_n_s_per_m", 0.0, 15.0),
                 ("controller.mass_compensation_kg", 0.0, 0.16))


PROBE_TAPS_M = (0.0, 0.5e-3, 1e-3, 2e-3)


def probe_sensitivity(cfg: DeviceConfig) -> list[dict]:
    """The simulated limit for other tap sizes of the probe, with and without friction."""
    import dataclasses

    from ..analysis.validate import without_friction
    from ..experiments.limit import simulated_stiffness_limits
    from ..experiments.stiffness import Scenario

    out = []
    for tap in PROBE_TAPS_M:
        sc = dataclasses.replace(Scenario(), tap_m=tap)
        lim = simulated_stiffness_limits([cfg, without_friction(cfg)], sc).limit_n_per_m
        out.append({"tap_m": tap, "limit_n_per_m": float(lim[0]),
                    "limit_without_friction_n_per_m": float(lim[1])})
    return out


@dataclass
class CalibrationReport:
    config: DeviceConfig
    fit: FitResult
    fit_rows: list[dict]
    predict_rows: list[dict]
    visibility: list[dict]
    linear_limit_n_per_m: float
    simulated_limit_n_per_m: float
    monte_carlo: dict[str, Any] = field(default_factory=dict)
    probe: list[dict] = field(default_factory=list)
    oat: list[dict] = field(default_factory=list)
    oat_fixed: list[dict] = field(default_factory=list)
    elapsed_s: float = 0.0
    seed: int = 0


def predict_rows(cfg: DeviceConfig, targets: Targets, quick: bool = False) -> tuple[list, list]:
    """Run the experiments the targets name (full scenarios) and check every target."""
    from ..experiments import registry

    names = sorted({t.experiment for t in targets.fit + targets.predict})
    rows = []
    for n in names:
        e = registry.get(n)
        rows += list(e.run(e.quick(cfg) if quick else e.full(cfg)).rows)
    out = {}
    for g in ("fit", "predict"):
        out[g] = []
        for t in getattr(targets, g):
            v = target_value(t, rows)
            out[g].append({"id": t.id, "experiment": t.experiment, "metric": t.metric,
                           "target": describe(t), "value": _plain(v), "holds": holds(t, v),
                           "source": t.source})
    return out["fit"], out["predict"]


def _plain(v):
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else round(float(v), 5)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


MC_GRID_N_PER_M = (500.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0, 3500.0, 4000.0, 5000.0)
"""Coarser scan of the Monte Carlo's limit search (it holds the paper's 1, 2 and 3 N/mm)."""
MC_REFINE = 4


def draw_assumed(base: DeviceConfig, targets: Targets, n: int,
                 seed: int) -> tuple[list, np.ndarray]:
    """``n`` configurations with the assumed values drawn uniformly (Latin hypercube)."""
    from scipy.stats import qmc

    lo = np.array([a.low for a in targets.assumed])
    hi = np.array([a.high for a in targets.assumed])
    u = qmc.LatinHypercube(len(lo), seed=seed).random(n)
    x = lo + u * (hi - lo)
    keys = [a.key for a in targets.assumed]
    # the derived values follow the drawn device, as the calibration procedure sets them
    cfgs = [targets.derive(apply_values(base, dict(zip(keys, row)))) for row in x]
    return cfgs, x


def one_at_a_time(cfg: DeviceConfig, targets: Targets, derived: bool = True) -> list[dict]:
    """Simulated limit with each assumed value at the low and the high end of its range
    (the others at the preset), with the derived values following (``derived``) or kept."""
    from ..experiments.limit import simulated_stiffness_limits

    cfgs = []
    for a in targets.assumed:
        for v in (a.low, a.high):
            c = apply_values(cfg, {a.key: v})
            cfgs.append(targets.derive(c) if derived else c)
    lim = simulated_stiffness_limits(cfgs).limit_n_per_m
    return [{"key": a.key, "low": a.low, "high": a.high,
             "limit_low_n_per_m": float(lim[2 * i]), "limit_high_n_per_m": float(lim[2 * i + 1])}
            for i, a in enumerate(targets.assumed)]


def monte_carlo(base: DeviceConfig, targets: Targets, n_draws: int, seed: int,
                progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """Fraction of draws in which each paper verdict holds; the stiffness limit per draw.

    Every experiment runs as one batch over the draws (variants innermost in the
    kernel); the stiffness verdicts come from the limit scan's grid points.
    """
    from ..experiments import registry
    from ..experiments.limit import simulated_stiffness_limits

    cfgs, x = draw_assumed(base, targets, n_draws, seed)
    rows = [[] for _ in cfgs]
    names = [n for n, e in registry.EXPERIMENTS.items() if e.run_batch is not None
             and any(t.experiment == n for t in targets.fit + targets.predict)]
    steps = 2 * len(names)  # the limit search costs about as much as the experiments
    for i, n in enumerate(names):
        e = registry.get(n)
        for j, r in enumerate(e.run_batch(e.full(None), cfgs)):
            rows[j] += list(r.rows)
        if progress is not None:
            progress((i + 1) / steps)

    def lim_progress(f):
        if progress is not None:
            progress((len(names) + f * len(names)) / steps)

    lim = simulated_stiffness_limits(cfgs, grid_n_per_m=MC_GRID_N_PER_M, n_refine=MC_REFINE,
                                     progress=lim_progress)
    grid = list(lim.grid_n_per_m)
    from ..experiments.base import MetricRow

    for j in range(len(cfgs)):
        for k in (1000.0, 2000.0, 3000.0):
            if k in grid:
                st = bool(lim.grid_stable[grid.index(k), j])
                rows[j].append(MetricRow("stiffness", f"K={k / 1e3:g} N/mm", "x", "stable", st,
                                         "bool", None, "n/a"))
        for k in (1000.0, 2000.0):
            if k in grid:
                rows[j].append(MetricRow("stiffness", f"K={k / 1e3:g} N/mm", "x",
                                         "measured_stiffness_n_per_mm",
                                         float(lim.grid_slope_n_per_mm[grid.index(k), j]),
                                         "N/mm", None, "n/a"))
    frac = []
    holds_mat = np.zeros((len(cfgs), len(targets.fit) + len(targets.predict)), bool)
    all_t = list(targets.fit) + list(targets.predict)
    for ti, t in enumerate(all_t):
        for j in range(len(cfgs)):
            holds_mat[j, ti] = holds(t, target_value(t, rows[j]))
    for ti, t in enumerate(all_t):
        h = holds_mat[:, ti]
        entry = {"id": t.id, "group": t.group, "fraction": float(h.mean())}
        if h.mean() < 1.0:
            # which assumed value the verdict hangs on: the largest shift of the
            # parameter's mean (in units of its range) between failing and passing draws
            span = np.array([a.high - a.low for a in targets.assumed])
            d = (x[~h].mean(axis=0) - x[h].mean(axis=0)) / span if h.any() else np.zeros(len(span))
            i = int(np.argmax(np.abs(d)))
            entry["hangs_on"] = targets.assumed[i].key
            entry["hangs_on_shift"] = float(d[i])
        frac.append(entry)
    return {"n_draws": n_draws, "seed": seed, "fractions": frac,
            "limits_n_per_m": [float(v) for v in lim.limit_n_per_m],
            "assumed_keys": [a.key for a in targets.assumed], "draws": x.tolist()}


def calibrate(targets: Targets, n_draws: int = 500, seed: int | None = None,
              progress: Callable[[str, float], None] | None = None) -> CalibrationReport:
    """The whole calibration (see the module doc); ``progress(stage, fraction)``."""
    from ..analysis.stability import linear_stiffness_limit
    from ..experiments.limit import simulated_stiffness_limit

    t0 = time.perf_counter()
    seed = targets.seed if seed is None else int(seed)
    base = load_preset(targets.preset)

    def stage(name):
        return None if progress is None else (lambda f: progress(name, f))

    fr = fit(base, targets, seed=seed, progress=stage("fit"))
    cfg = targets.configure(base, fr.values)
    vis_entries = [(a.key, a.low, a.high) for a in targets.assumed] + [
        d for d in DESIGN_CHECKS if d[0] not in fr.values]
    vis = visibility(cfg, targets, vis_entries)
    if progress is not None:
        progress("predict", 0.0)
    fit_rows, pred_rows = predict_rows(cfg, targets)
    if progress is not None:
        progress("predict", 1.0)
    lin = linear_stiffness_limit(cfg)
    sim = float(simulated_stiffness_limit(cfg, progress=stage("limit")).limit_n_per_m[0])
    probe = probe_sensitivity(cfg)
    oat = one_at_a_time(cfg, targets, derived=True)
    oat_fixed = one_at_a_time(cfg, targets, derived=False)
    mc = monte_carlo(cfg, targets, n_draws, seed, progress=stage("monte carlo")) \
        if n_draws > 0 else {}
    return CalibrationReport(cfg, fr, fit_rows, pred_rows, vis, lin, sim, mc, probe, oat,
                             oat_fixed, time.perf_counter() - t0, seed)


def _fmt(v) -> str:
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    if isinstance(v, tuple):
        return f"{v[0]}: {_fmt(v[1])}"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)


def write_report(rep: CalibrationReport, targets: Targets, out_dir: str | Path) -> dict:
    """Write ``calibrated.toml``, ``calibration.json``, ``report.md`` and the limit figure."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibrated.toml").write_text(dumps_config(rep.config), encoding="utf-8")
    fr = rep.fit
    lim_lin, lim_sim = rep.linear_limit_n_per_m / 1e3, rep.simulated_limit_n_per_m / 1e3
    agree_pct = abs(lim_lin - lim_sim) / lim_sim * 100 if lim_sim > 0 else math.inf
    doc = {
        "targets": targets.path, "seed": rep.seed, "elapsed_s": round(rep.elapsed_s, 1),
        "fitted": {k: {"value": fr.values[k], "std": fr.std[k], "identified": fr.identified[k]}
                   for k in fr.keys},
        "derived": {d.key: get_value(rep.config, d.key) for d in targets.derived},
        "fit_cost": fr.cost, "fit_evaluations": fr.n_evaluations,
        "fit_rows": rep.fit_rows, "predict_rows": rep.predict_rows,
        "visibility": rep.visibility,
        "linear_max_stable_stiffness_n_per_mm": lim_lin,
        "simulated_max_stable_stiffness_n_per_mm": lim_sim,
        "monte_carlo": {k: v for k, v in rep.monte_carlo.items() if k != "draws"},
        "probe_sensitivity": rep.probe,
        "one_at_a_time": rep.oat, "one_at_a_time_controller_fixed": rep.oat_fixed,
    }
    (out / "calibration.json").write_text(json.dumps(doc, indent=1, default=_plain),
                                          encoding="utf-8")
    figs = []
    if rep.monte_carlo:
        figs.append(_limit_figure(rep, out / "stiffness_limit_mc.png"))
    L = ["# palpsim calibrate", "",
         f"Targets `{targets.path}`, seed {rep.seed}, {rep.elapsed_s:.0f} s. "
         "Configuration written to `calibrated.toml`.", "",
         "## Fitted values (on the fit targets, Figs. 7-8)", "",
         "| parameter | value | 1-sigma | determined by the fit targets |", "|---|---|---|---|"]
    for k in fr.keys:
        L.append(f"| `{k}` | {fr.values[k]:.5g} | {fr.std[k]:.2g} | "
                 f"{'yes' if fr.identified[k] else 'no (unidentified)'} |")
    for d in targets.derived:
        L.append(f"| `{d.key}` | {get_value(rep.config, d.key):.5g} | (rule) | derived: "
                 f"{d.rule} |")
    L += ["", f"Cost (sum of squared residuals in tolerances): {fr.cost:.3g} over "
          f"{len(fr.residual_labels)} residuals, {fr.n_evaluations} simulated "
          "configurations.", "",
          "## Fitted targets (Figs. 7-8)", "", "| target | rule | value | holds | source |",
          "|---|---|---|---|---|"]
    for r in rep.fit_rows:
        L.append(f"| {r['id']} | {r['target']} | {_fmt(r['value'])} | "
                 f"{'yes' if r['holds'] else 'NO'} | {r['source']} |")
    L += ["", "## Predicted targets (Figs. 9-11, not used by the fit)", "",
          "| target | rule | value | holds | source |", "|---|---|---|---|---|"]
    for r in rep.predict_rows:
        L.append(f"| {r['id']} | {r['target']} | {_fmt(r['value'])} | "
                 f"{'yes' if r['holds'] else 'NO'} | {r['source']} |")
    n_ok = sum(r["holds"] for r in rep.predict_rows)
    L += ["", f"{n_ok} of {len(rep.predict_rows)} predicted targets hold.", "",
          "## What the fit targets can see", "",
          "Each value moved from low to high, the largest change of a fit target in units "
          "of its tolerance (below 1: the fit targets do not determine it; it keeps its "
          "assumed or design value).", "",
          "| parameter | value | range | max shift (tolerances) | identified by the fit |",
          "|---|---|---|---|---|"]
    for v in rep.visibility:
        L.append(f"| `{v['key']}` | {v['value']:.4g} | {v['low']:.3g} - {v['high']:.3g} | "
                 f"{v['max_shift_tolerances']:.2f} | {'yes' if v['identified_by_fit'] else 'no'} |")
    L += ["", "## Stiffness limit", "",
          f"Nonlinear simulator (scan-then-refine, the stiffness experiment's press with its "
          f"tap, `palpsim.experiments.detector`): {lim_sim:.3g} N/mm. Linear sampled-data "
          f"loop at the probe's contact operating point: {lim_lin:.3g} N/mm. They differ by "
          f"{agree_pct:.1f} %. The limit lies "
          + ("inside" if 2.0 < lim_sim < 3.0 else "outside")
          + " the paper's bracket (2, 3) N/mm."]
    if rep.probe:
        from ..experiments.stiffness import Scenario

        L += ["", "How the simulated limit depends on the probe's tap (the default is "
              f"{Scenario().tap_m * 1e3:g} mm) and on friction:", "",
              "| tap (mm) | limit with friction (N/mm) | without friction (N/mm) |",
              "|---|---|---|"]
        for p in rep.probe:
            L.append(f"| {p['tap_m'] * 1e3:g} | {p['limit_n_per_m'] / 1e3:.3g} | "
                     f"{p['limit_without_friction_n_per_m'] / 1e3:.3g} |")
        small = rep.probe[0]
        L += ["", f"Without a tap, friction holds the pressed platform still up to "
              f"{small['limit_n_per_m'] / 1e3:.3g} N/mm; the frictionless loop's own limit is "
              f"{small['limit_without_friction_n_per_m'] / 1e3:.3g} N/mm. The linear analysis "
              f"(no friction) gives {lim_lin:.3g} N/mm, "
              f"{(lim_lin / (small['limit_without_friction_n_per_m'] / 1e3) - 1) * 100:+.0f} % "
              "from that small-perturbation frictionless limit."]
    if rep.oat:
        L += ["", "Simulated limit (N/mm) with one assumed value at an end of its range. "
              "*Derived follow*: Kpn, m_hat and b_hat follow the device by their rules (as "
              "calibrating that device would set them); *controller kept*: the preset's "
              "controller on the other device (a wrong identification).", "",
              "| parameter | range | derived follow: low / high | controller kept: low / high |",
              "|---|---|---|---|"]
        for o, f in zip(rep.oat, rep.oat_fixed or rep.oat):
            L.append(f"| `{o['key']}` | {o['low']:.3g} - {o['high']:.3g} | "
                     f"{o['limit_low_n_per_m'] / 1e3:.3g} / {o['limit_high_n_per_m'] / 1e3:.3g} | "
                     f"{f['limit_low_n_per_m'] / 1e3:.3g} / {f['limit_high_n_per_m'] / 1e3:.3g} |")
    mc = rep.monte_carlo
    if mc:
        lims = np.array(mc["limits_n_per_m"]) / 1e3
        inside = float(np.mean((lims > 2.0) & (lims < 3.0)))
        L += ["", f"## Monte Carlo over the assumed values ({mc['n_draws']} draws, seed "
              f"{mc['seed']})", "",
              f"![stiffness limit distribution]({figs[0].name})", "",
              f"Stiffness limit: median {np.median(lims):.3g} N/mm, 5-95 % "
              f"{np.percentile(lims, 5):.3g}-{np.percentile(lims, 95):.3g} N/mm; inside "
              f"(2, 3) N/mm in {inside * 100:.1f} % of the draws.", "",
              "| target | group | holds in | fragile: hangs most on |", "|---|---|---|---|"]
        for f in mc["fractions"]:
            hang = (f"`{f['hangs_on']}` (failing draws shifted by "
                    f"{f['hangs_on_shift'] * 100:+.0f} % of its range)") if "hangs_on" in f else "-"
            L.append(f"| {f['id']} | {f['group']} | {f['fraction'] * 100:.1f} % | {hang} |")
        low = [f["id"] for f in mc["fractions"] if f["fraction"] < 0.9]
        L += ["", ("Every verdict holds in at least 90 % of the draws." if not low else
                   f"Below 90 % of the draws: {', '.join(low)}.")]
    L += ["", "## Ranges of the assumed values", "", "| parameter | range | reason |",
          "|---|---|---|"]
    for a in targets.assumed:
        L.append(f"| `{a.key}` | {a.low:.3g} - {a.high:.3g} | {a.reason} |")
    (out / "report.md").write_text("\n".join(L) + "\n", encoding="utf-8")
    return doc


def _limit_figure(rep: CalibrationReport, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lims = np.array(rep.monte_carlo["limits_n_per_m"]) / 1e3
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    finite = lims[np.isfinite(lims)]
    ax.hist(finite, bins=np.arange(0.0, 5.26, 0.125), color="#4a7ab5", edgecolor="white")
    ax.axvspan(2.0, 3.0, color="#d9f2d9", zorder=0, label="paper: stable at 2, unstable at 3")
    ax.axvline(rep.simulated_limit_n_per_m / 1e3, color="k", lw=1.5, label="calibrated preset")
    ax.set_xlabel("simulated stiffness limit [N/mm]")
    ax.set_ylabel("draws")
    ax.set_title(f"Stiffness limit over {len(lims)} draws of the assumed values")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

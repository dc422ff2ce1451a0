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

from .._templates import render as render_template
from ..params import DeviceConfig, dumps_config
from ..params import preset as load_preset
from ..sweep import Engine, ExperimentEvaluation, LimitEvaluation, VariantSpace, run_all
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


def _stiffness_rows(lim: dict, targets: Targets) -> list:
    """The stiffness experiment's rows of one draw, read off its limit scan's grid
    (:class:`palpsim.sweep.LimitEvaluation`) at the stiffnesses the targets name
    (stable verdict, measured slope)."""
    from ..experiments.base import MetricRow

    grid = list(lim["grid_n_per_m"])
    out = []
    for t in (*targets.fit, *targets.predict):
        if t.experiment != "stiffness" or not t.setting:
            continue
        k = float(t.setting.split("=")[1].split()[0]) * 1e3  # "K=2 N/mm" -> 2000 N/m
        if k not in grid:
            continue
        g = grid.index(k)
        if t.metric == "stable":
            out.append(MetricRow("stiffness", t.setting, "x", "stable",
                                 bool(lim["grid_stable"][g]), "bool", None, "n/a"))
        elif t.metric == "measured_stiffness_n_per_mm":
            out.append(MetricRow("stiffness", t.setting, "x", t.metric,
                                 float(lim["grid_slope_n_per_mm"][g]), "N/mm", None, "n/a"))
    return out


def _fractions(targets: Targets, rows: list[list], x: np.ndarray) -> list[dict]:
    """Per target: the share of draws in which it holds and, where it fails, the assumed
    value it hangs on most (the largest shift of that value's mean, in units of its
    range, between failing and passing draws)."""
    span = np.array([a.high - a.low for a in targets.assumed])
    out = []
    for t in (*targets.fit, *targets.predict):
        h = np.array([holds(t, target_value(t, r)) for r in rows])
        entry = {"id": t.id, "group": t.group, "fraction": float(h.mean())}
        if h.mean() < 1.0:
            d = (x[~h].mean(axis=0) - x[h].mean(axis=0)) / span if h.any() else np.zeros(len(span))
            i = int(np.argmax(np.abs(d)))
            entry["hangs_on"] = targets.assumed[i].key
            entry["hangs_on_shift"] = float(d[i])
        out.append(entry)
    return out


def monte_carlo(base: DeviceConfig, targets: Targets, n_draws: int, seed: int,
                progress: Callable[[float], None] | None = None,
                engine: Engine | None = None, chunk_size: int | None = None) -> dict[str, Any]:
    """Fraction of draws in which each paper verdict holds; the stiffness limit per draw.

    The draws are a study on the one engine (:mod:`palpsim.sweep.engine`): each
    experiment, then the limit search, over all draws; inline in one chunk by default
    (one batch over the draws, variants innermost in the kernel), or in chunks on a
    Dask cluster. The stiffness verdicts come from the limit scan's grid points.
    """
    from ..experiments import registry

    space = VariantSpace(base, tuple(a.key for a in targets.assumed), targets)
    x = draw_assumed(base, targets, n_draws, seed)[1]
    rows = [[] for _ in range(n_draws)]
    names = [n for n, e in registry.EXPERIMENTS.items() if e.run_batch is not None
             and any(t.experiment == n for t in targets.fit + targets.predict)]
    steps = 2 * len(names)  # the limit search costs about as much as the experiments

    def part(i0: float, share: float):
        return None if progress is None else (lambda f: progress((i0 + share * f) / steps))

    for i, n in enumerate(names):
        for j, r in enumerate(run_all(space, ExperimentEvaluation(n), x, chunk_size, engine,
                                      part(i, 1.0))):
            rows[j] += list(r)
    lims = run_all(space, LimitEvaluation(MC_GRID_N_PER_M, MC_REFINE), x, chunk_size, engine,
                   part(len(names), len(names)))
    for j in range(n_draws):
        rows[j] += _stiffness_rows(lims[j], targets)
    frac = _fractions(targets, rows, x)
    return {"n_draws": n_draws, "seed": seed, "fractions": frac,
            "limits_n_per_m": [r["limit_n_per_m"] for r in lims],
            "assumed_keys": [a.key for a in targets.assumed], "draws": x.tolist()}


def calibrate(targets: Targets, n_draws: int = 500, seed: int | None = None,
              progress: Callable[[str, float], None] | None = None,
              engine: Engine | None = None, chunk_size: int | None = None
              ) -> CalibrationReport:
    """The whole calibration (see the module doc); ``progress(stage, fraction)``. The
    Monte Carlo runs on ``engine`` in chunks of ``chunk_size`` draws (default: inline,
    one batch)."""
    from ..analysis.stability import linear_stiffness_limit
    from ..experiments.limit import simulated_stiffness_limit

    t0 = time.perf_counter()
    seed = targets.seed if seed is None else int(seed)
    base = load_preset(targets.preset)

    def stage(name):
        return None if progress is None else (lambda f: progress(name, f))

    fr = fit(base, targets, seed=seed, progress=stage("fit"), engine=engine)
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
    mc = monte_carlo(cfg, targets, n_draws, seed, progress=stage("monte carlo"),
                     engine=engine, chunk_size=chunk_size) if n_draws > 0 else {}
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
    fig = _limit_figure(rep, targets, out / "stiffness_limit_mc.png") if rep.monte_carlo \
        else None
    text = render_template("palpsim.calibration", "report.md.j2",
                           **report_context(rep, targets, fig))
    (out / "report.md").write_text(text, encoding="utf-8")
    return doc


MC_AIM = 0.9
"""The Monte Carlo aim: each verdict should hold in this share of the draws."""


def report_context(rep: CalibrationReport, targets: Targets, figure: Path | None) -> dict:
    """Every value ``report.md.j2`` prints, formatted from the computed report."""
    fr, g = rep.fit, (lambda v, d=3: f"{v:.{d}g}")
    lim_lin, lim_sim = rep.linear_limit_n_per_m / 1e3, rep.simulated_limit_n_per_m / 1e3
    lo, hi, source = targets.stability_bracket_n_per_mm()
    return {
        "targets_path": targets.path, "seed": rep.seed, "elapsed": f"{rep.elapsed_s:.0f}",
        "fitted": [{"key": k, "value": g(fr.values[k], 5), "std": g(fr.std[k], 2),
                    "identified": fr.identified[k]} for k in fr.keys],
        "derived": [{"key": d.key, "value": g(get_value(rep.config, d.key), 5), "rule": d.rule}
                    for d in targets.derived],
        "cost": g(fr.cost), "n_residuals": len(fr.residual_labels),
        "n_evaluations": fr.n_evaluations,
        "fit_rows": [{**r, "value": _fmt(r["value"])} for r in rep.fit_rows],
        "predict_rows": [{**r, "value": _fmt(r["value"])} for r in rep.predict_rows],
        "n_predict_hold": sum(r["holds"] for r in rep.predict_rows),
        "visibility": [{"key": v["key"], "value": g(v["value"], 4), "low": g(v["low"]),
                        "high": g(v["high"]), "shift": f"{v['max_shift_tolerances']:.2f}",
                        "identified": v["identified_by_fit"]} for v in rep.visibility],
        "lim_sim": g(lim_sim), "lim_lin": g(lim_lin),
        "agree_pct": f"{abs(lim_lin - lim_sim) / lim_sim * 100:.1f}" if lim_sim > 0 else "inf",
        "sim_inside": lo < lim_sim < hi,
        "bracket": {"low": f"{lo:g}", "high": f"{hi:g}", "source": source},
        "probe": _probe_context(rep, lim_lin), "oat": _oat_context(rep),
        "mc": _mc_context(rep, figure, lo, hi),
        "assumed": [{"key": a.key, "low": g(a.low), "high": g(a.high), "reason": a.reason}
                    for a in targets.assumed],
    }


def _probe_context(rep: CalibrationReport, lim_lin: float) -> dict | None:
    if not rep.probe:
        return None
    from ..experiments.stiffness import Scenario

    rows = [{"tap_mm": f"{p['tap_m'] * 1e3:g}", "with_friction": f"{p['limit_n_per_m'] / 1e3:.3g}",
             "without_friction": f"{p['limit_without_friction_n_per_m'] / 1e3:.3g}"}
            for p in rep.probe]
    small = rep.probe[0]["limit_without_friction_n_per_m"] / 1e3
    return {"default_tap_mm": f"{Scenario().tap_m * 1e3:g}", "rows": rows,
            "linear_vs_small": f"{(lim_lin / small - 1) * 100:+.0f}"}


def _oat_context(rep: CalibrationReport) -> list[dict]:
    def n_per_mm(x):
        return f"{x / 1e3:.3g}"
    return [{"key": o["key"], "low": f"{o['low']:.3g}", "high": f"{o['high']:.3g}",
             "follow_low": n_per_mm(o["limit_low_n_per_m"]),
             "follow_high": n_per_mm(o["limit_high_n_per_m"]),
             "kept_low": n_per_mm(f["limit_low_n_per_m"]),
             "kept_high": n_per_mm(f["limit_high_n_per_m"])}
            for o, f in zip(rep.oat, rep.oat_fixed or rep.oat)]


def _mc_context(rep: CalibrationReport, figure: Path | None, lo: float, hi: float) -> dict | None:
    mc = rep.monte_carlo
    if not mc:
        return None
    lims = np.array(mc["limits_n_per_m"]) / 1e3
    fractions = []
    for f in mc["fractions"]:
        hang = (f"`{f['hangs_on']}` (failing draws shifted by "
                f"{f['hangs_on_shift'] * 100:+.0f} % of its range)") if "hangs_on" in f else "-"
        fractions.append({"id": f["id"], "group": f["group"],
                          "pct": f"{f['fraction'] * 100:.1f}", "hang": hang})
    return {"n_draws": mc["n_draws"], "seed": mc["seed"], "figure": figure.name,
            "median": f"{np.median(lims):.3g}", "p5": f"{np.percentile(lims, 5):.3g}",
            "p95": f"{np.percentile(lims, 95):.3g}",
            "inside_pct": f"{np.mean((lims > lo) & (lims < hi)) * 100:.1f}",
            "fractions": fractions, "aim_pct": f"{MC_AIM * 100:g}",
            "low": [f["id"] for f in mc["fractions"] if f["fraction"] < MC_AIM]}


def _limit_figure(rep: CalibrationReport, targets: Targets, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lims = np.array(rep.monte_carlo["limits_n_per_m"]) / 1e3
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    finite = lims[np.isfinite(lims)]
    ax.hist(finite, bins=np.arange(0.0, 5.26, 0.125), color="#4a7ab5", edgecolor="white")
    lo, hi, _ = targets.stability_bracket_n_per_mm()
    ax.axvspan(lo, hi, color="#d9f2d9", zorder=0,
               label=f"paper: stable at {lo:g}, unstable at {hi:g}")
    ax.axvline(rep.simulated_limit_n_per_m / 1e3, color="k", lw=1.5, label="calibrated preset")
    ax.set_xlabel("simulated stiffness limit [N/mm]")
    ax.set_ylabel("draws")
    ax.set_title(f"Stiffness limit over {len(lims)} draws of the assumed values")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

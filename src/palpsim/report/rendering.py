"""``palpsim rendering-compare``: the lump-rendering methods side by side (issue 15).

For each controller rate of :data:`PERIODS_S` the configuration gets the design rule's
rendering values (:func:`palpsim.analysis.rendering.design_rendering`, one rule for
every rate), then every method of :data:`palpsim.params.RENDERING_METHODS` is measured
on the nonlinear simulator with the same finger and the same cases
(:mod:`palpsim.experiments.rendering`) and analysed linearly; the Z-width map of each
method puts the linear prediction and the simulator's bisection on one figure.

The targets checked here are palpsim's own (the issue that asked for this work), not the
paper's: the paper renders at most 2 N/mm and leaves stiffer lumps as future work. Each
is stated with its source in :data:`TARGETS`, and :func:`target_verdicts` is their one
definition.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from .._progress import percent_bar
from .._templates import render as render_template
from ..analysis.rendering import (
    Z_WIDTH_PARAMETER,
    at_period,
    designed,
    linear_z_width,
    with_method,
)
from ..analysis.stability import K_CAP_N_PER_M, linear_stiffness_limit
from ..experiments import lump_trace
from ..experiments import rendering as er
from ..params import RENDERING_METHODS, DeviceConfig, dumps_config, preset
from ..sweep import ConfigSpace, LimitEvaluation, run_all

PERIODS_S = (0.005, 0.001)
"""The paper's 5 ms and the 1 kHz the runtime holds (``palpsim rt-check``)."""
TARGET_STIFFNESS_N_PER_M = {0.005: 4000.0, 0.001: 6000.0}
"""The stiffness each rate is asked to render stably (N/m; :data:`TARGETS`)."""
AIM_STIFFNESS_N_PER_M = 10000.0
EVAL_STIFFNESSES_N_PER_M = (2000.0, 4000.0, 6000.0, 10000.0)
"""Intended stiffnesses every method is measured at (N/m): the paper's 2 N/mm, the two
targets and the aim."""
BASELINE = ("paper", 0.005, 2000.0)
"""The reference the buzz RMS is shown against: the paper's law at the paper's rate and
lump (2 N/mm), which the paper's operator called stable (the verdict "no buzz" is the
stability detector's)."""
Z_WIDTH_VALUES_N_S_PER_M = (0.0, 25.0, 50.0, 100.0, 150.0, 200.0, 300.0)
QUICK_Z_WIDTH_VALUES_N_S_PER_M = (0.0, 50.0, 150.0)

SOURCE = "palpsim issue 15 (beyond the paper; not a paper value)"
TARGETS = (
    {"id": "stable_5ms", "text": "at 5 ms, a stable lump of at least 4 N/mm (twice the "
     "paper's)", "source": SOURCE},
    {"id": "felt_5ms", "text": "at 5 ms, the 4 N/mm lump felt within 10 % of intended",
     "source": SOURCE},
    {"id": "stable_1khz", "text": "at 1 kHz, a stable lump of at least 6 N/mm (aim: 10 N/mm)",
     "source": SOURCE},
    {"id": "trace_1khz", "text": "at 1 kHz, the 6 N/mm lump traced with a radius error of at "
     "most 0.5 mm and no buzz (no sustained oscillation: the one stability detector)",
     "source": SOURCE},
    {"id": "free_space", "text": "free-space resistance at 50 mm/s below 0.2 N (asked of the "
     "method that reaches the other targets)", "source": SOURCE},
)
FELT_TOLERANCE = 0.10
RADIUS_ERROR_MAX_MM = 0.5
FREE_SPACE_MAX_N = 0.2


@dataclass(frozen=True)
class Settings:
    """What one comparison runs (``quick``: the smoke form of ``make test``)."""

    grid_n_per_m: tuple[float, ...]
    n_refine: int
    eval_n_per_m: tuple[float, ...]
    trace: lump_trace.Scenario
    z_width_values: tuple[float, ...]
    mode: str

    @classmethod
    def of(cls, quick: bool) -> Settings:
        if quick:
            return cls(er.QUICK_K_GRID_N_PER_M, 2,
                       tuple(sorted({BASELINE[2], *TARGET_STIFFNESS_N_PER_M.values()})),
                       lump_trace.Scenario(laps=0.75), QUICK_Z_WIDTH_VALUES_N_S_PER_M, "quick")
        return cls(er.K_GRID_N_PER_M, 4, EVAL_STIFFNESSES_N_PER_M,
                   lump_trace.Scenario(laps=er.TRACE_LAPS), Z_WIDTH_VALUES_N_S_PER_M, "full")


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _limit_fields(k_n_per_m: float, grid_top: float) -> dict:
    """The limit as JSON: N/mm, or the grid's top with ``..._is_lower_bound`` when the
    whole grid was stable."""
    if math.isinf(k_n_per_m):
        return {"max_stable_stiffness_n_per_mm": grid_top / 1e3,
                "max_stable_is_lower_bound": True}
    return {"max_stable_stiffness_n_per_mm": k_n_per_m / 1e3,
            "max_stable_is_lower_bound": False}


def _measure_rate(d: DeviceConfig, st: Settings) -> dict:
    """Every method at the designed configuration ``d``'s rate."""
    period_s = d.controller.control_period_s
    cfgs = [with_method(d, m) for m in RENDERING_METHODS]
    lim = er.stiffness_limits(cfgs, st.grid_n_per_m, st.n_refine)
    lin = [linear_stiffness_limit(c) for c in cfgs]
    free = er.free_space(cfgs)
    evals = []
    for k in st.eval_n_per_m:
        felt, press_ok = er.felt_stiffness_n_per_mm(cfgs, k)
        tr = er.trace(cfgs, k, st.trace)
        for j, m in enumerate(RENDERING_METHODS):
            evals.append({
                "method": m, "control_period_s": period_s, "stiffness_n_per_mm": k / 1e3,
                "press_stable": bool(press_ok[j]),
                "felt_stiffness_n_per_mm": _num(felt[j]) if press_ok[j] else None,
                "felt_stiffness_error_pct": _num(100.0 * (felt[j] * 1e3 - k) / k)
                if press_ok[j] else None,
                "trace_stable": bool(tr.stable[j]),
                "trace_radius_error_mm": float(tr.radius_error_mm[j]),
                "trace_max_penetration_mm": float(tr.max_penetration_mm[j]),
                "trace_buzz_rms_n": float(tr.buzz_rms_n[j]),
                "trace_energy_out_j": float(tr.energy_out_j[j])})
    rows = []
    k_t = TARGET_STIFFNESS_N_PER_M[period_s]
    for j, m in enumerate(RENDERING_METHODS):
        at = next(e for e in evals if e["method"] == m and
                  e["stiffness_n_per_mm"] == k_t / 1e3)
        rd = cfgs[j].rendering
        rows.append({
            "method": m, "control_period_s": period_s,
            **_limit_fields(float(lim.limit_n_per_m[j]), st.grid_n_per_m[-1]),
            "linear_max_stable_stiffness_n_per_mm": _num(lin[j] / 1e3),
            # the coupling's device never sees more than kc: no lump feels stiffer
            "felt_ceiling_n_per_mm": rd.coupling_stiffness_n_per_m / 1e3
            if m == "coupling" else None,
            "evaluated_stiffness_n_per_mm": k_t / 1e3,
            **{k: at[k] for k in ("felt_stiffness_n_per_mm", "felt_stiffness_error_pct",
                                  "trace_stable", "trace_radius_error_mm",
                                  "trace_max_penetration_mm", "trace_buzz_rms_n",
                                  "trace_energy_out_j")},
            "free_space_force_n": float(free.peak_force_n[j]),
            "free_space_resistance_n": float(free.resistance_n[j]),
            "free_space_inertial_n": float(free.inertial_n[j]),
            "rendering": rd.to_dict()})
    return {"rows": rows, "evaluations": evals,
            "design": {"control_period_s": period_s, **d.rendering.to_dict()}}


def _z_width(d: DeviceConfig, st: Settings) -> list[dict]:
    """The Z-width map of every method around the designed configuration ``d``."""
    period_s = d.controller.control_period_s
    items, cfgs = [], []
    for m in RENDERING_METHODS:
        key = Z_WIDTH_PARAMETER[m]
        values = (0.0,) if key is None else st.z_width_values
        for b in values:
            items.append((m, key, b))
            cfgs.append(with_method(d, m, **({key: float(b)} if key else {})))
    # a stability map: the limit search of every variant, on the one study engine
    space = ConfigSpace(tuple(cfgs))
    lims = run_all(space, LimitEvaluation(tuple(st.grid_n_per_m), st.n_refine),
                   space.indices())
    out = []
    for m in RENDERING_METHODS:
        key = Z_WIDTH_PARAMETER[m]
        values = [b for mm, _, b in items if mm == m]
        sim = [lims[i]["limit_n_per_m"] for i, it in enumerate(items) if it[0] == m]
        lin = linear_z_width(d, m, values)
        out.append({"method": m, "control_period_s": period_s, "parameter": key,
                    "damping_n_s_per_m": values,
                    "simulated_n_per_mm": [_num(k / 1e3) if math.isfinite(k) else None
                                           for k in sim],
                    "simulated_lower_bound": [math.isinf(k) for k in sim],
                    "linear_n_per_mm": None if lin is None else [_num(k / 1e3) for k in lin],
                    "designed_n_s_per_m": None if key is None else
                    float(getattr(d.rendering, key))})
    return out


def config_file_name(period_s: float) -> str:
    """``config_5ms.toml``: the designed configuration at one compared rate."""
    return f"config_{period_s * 1e3:g}ms.toml"


def target_verdicts(rows: list[dict], evaluations: list[dict]) -> list[dict]:
    """The one definition of the verdicts of :data:`TARGETS`, per method: ``met`` (each
    target judged for every method; ``all_met`` when all five hold)."""
    base = next(e for e in evaluations if (e["method"], e["control_period_s"],
                                           e["stiffness_n_per_mm"] * 1e3) == BASELINE)
    buzz_ref = base["trace_buzz_rms_n"]
    out = []
    for m in RENDERING_METHODS:
        r5 = next(r for r in rows if r["method"] == m and r["control_period_s"] == 0.005)
        r1 = next(r for r in rows if r["method"] == m and r["control_period_s"] == 0.001)
        felt = r5["felt_stiffness_error_pct"]
        v = {
            "stable_5ms": r5["max_stable_stiffness_n_per_mm"] * 1e3 >=
            TARGET_STIFFNESS_N_PER_M[0.005],
            "felt_5ms": felt is not None and abs(felt) <= 100 * FELT_TOLERANCE,
            "stable_1khz": r1["max_stable_stiffness_n_per_mm"] * 1e3 >=
            TARGET_STIFFNESS_N_PER_M[0.001],
            # no buzz: the one stability detector finds no sustained oscillation of the
            # trace (the buzz RMS is reported beside the paper law's for comparison)
            "trace_1khz": bool(r1["trace_stable"]) and
            r1["trace_radius_error_mm"] <= RADIUS_ERROR_MAX_MM,
        }
        # judged for every method; the target asks it of the method that meets the others
        v["free_space"] = max(r5["free_space_resistance_n"],
                              r1["free_space_resistance_n"]) < FREE_SPACE_MAX_N
        out.append({"method": m, "met": v, "buzz_reference_n": buzz_ref,
                    "all_met": all(v.values())})
    return out


def compare(config: DeviceConfig | None = None, quick: bool = False,
            progress: Callable[[float], None] | None = None,
            executor=None) -> dict[str, Any]:
    """Run the whole comparison; the JSON document (``rows``, ``evaluations``,
    ``z_width``, ``design``, ``targets``).

    Each rate's measurements and its Z-width maps are four independent tasks, run on
    ``executor`` (a ``concurrent.futures`` executor, e.g. the study engine's
    :meth:`palpsim.sweep.Engine.executor`; default: one after the other here)."""
    from ..sweep import Tasks

    base = preset() if config is None else config
    st = Settings.of(quick)
    t0 = time.perf_counter()
    tasks = Tasks(executor, 2 * len(PERIODS_S), progress)
    cfgs = {ts: designed(at_period(base, ts)) for ts in PERIODS_S}
    futures = [(tasks.submit(_measure_rate, cfgs[ts], st), tasks.submit(_z_width, cfgs[ts], st))
               for ts in PERIODS_S]
    rows, evals, design, zw = [], [], [], []
    for f_rate, f_zw in futures:
        r = f_rate.result()
        rows += r["rows"]
        evals += r["evaluations"]
        design.append(r["design"])
        zw += f_zw.result()
    verdicts = target_verdicts(rows, evals)
    best = [v["method"] for v in verdicts if all(
        ok for k, ok in v["met"].items() if k != "free_space")]
    method = best[0] if best else base.rendering.method
    configs = [{"file": config_file_name(ts), "control_period_s": ts, "method": method,
                "toml": dumps_config(with_method(cfgs[ts], method))} for ts in PERIODS_S]
    return {"palpsim_version": __version__, "mode": st.mode,
            "configs": configs,
            "elapsed_s": round(time.perf_counter() - t0, 2),
            "grid_n_per_mm": [k / 1e3 for k in st.grid_n_per_m],
            "rows": rows, "evaluations": evals, "design": design, "z_width": zw,
            "targets": [dict(t) for t in TARGETS], "verdicts": verdicts,
            "config_toml": dumps_config(base)}


# ------------------------------------------------------------------ output
def _f(x, digits: int = 3) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return f"{x:.{digits}g}"


def context(doc: dict) -> dict[str, Any]:
    """Everything the report template prints, formatted from ``doc``."""
    rows = []
    for r in doc["rows"]:
        k = r["max_stable_stiffness_n_per_mm"]
        rows.append({
            "method": r["method"], "rate": f"{r['control_period_s'] * 1e3:g} ms",
            "limit": (">= " if r["max_stable_is_lower_bound"] else "") + _f(k),
            "ceiling": "-" if r["felt_ceiling_n_per_mm"] is None else
            _f(r["felt_ceiling_n_per_mm"]),
            "linear": (">= " if r["linear_max_stable_stiffness_n_per_mm"] is not None and
                       r["linear_max_stable_stiffness_n_per_mm"] >= K_CAP_N_PER_M / 1e3
                       else "") + _f(r["linear_max_stable_stiffness_n_per_mm"]),
            "k_eval": _f(r["evaluated_stiffness_n_per_mm"]),
            "felt": _f(r["felt_stiffness_n_per_mm"]),
            "felt_err": _f(r["felt_stiffness_error_pct"], 2),
            "trace": "stable" if r["trace_stable"] else "unstable",
            "radius": _f(r["trace_radius_error_mm"], 2),
            "pen": _f(r["trace_max_penetration_mm"], 2),
            "buzz": _f(r["trace_buzz_rms_n"], 2),
            "energy": f"{r['trace_energy_out_j'] * 1e3:+.2f}",
            "free": _f(r["free_space_force_n"], 2),
            "free_res": _f(r["free_space_resistance_n"], 2),
        })
    evals = [{"method": e["method"], "rate": f"{e['control_period_s'] * 1e3:g} ms",
              "k": _f(e["stiffness_n_per_mm"]), "felt": _f(e["felt_stiffness_n_per_mm"]),
              "felt_err": _f(e["felt_stiffness_error_pct"], 2),
              "press": "stable" if e["press_stable"] else "unstable",
              "trace": "stable" if e["trace_stable"] else "unstable",
              "radius": _f(e["trace_radius_error_mm"], 2),
              "buzz": _f(e["trace_buzz_rms_n"], 2),
              "energy": f"{e['trace_energy_out_j'] * 1e3:+.2f}"} for e in doc["evaluations"]]
    names = {t["id"]: t["text"] for t in doc["targets"]}
    verdicts = [{"method": v["method"], "all": v["all_met"],
                 "met": [{"target": names[k], "met": ok} for k, ok in v["met"].items()]}
                for v in doc["verdicts"]]
    best = [v["method"] for v in doc["verdicts"] if all(
        ok for k, ok in v["met"].items() if k != "free_space")]
    design = [{"rate": f"{d['control_period_s'] * 1e3:g} ms",
               "b": _f(d["contact_damping_n_s_per_m"]),
               "kc": _f(d["coupling_stiffness_n_per_m"] / 1e3),
               "fr": _f(d["velocity_filter_hz"]),
               "alpha": _f(d["passivity_max_damping_n_s_per_m"])} for d in doc["design"]]
    return {"doc": doc, "rows": rows, "evals": evals, "verdicts": verdicts,
            "targets": doc["targets"], "design": design, "best": best,
            "buzz_ref": _f(doc["verdicts"][0]["buzz_reference_n"], 2),
            "baseline": {"method": BASELINE[0], "rate": f"{BASELINE[1] * 1e3:g} ms",
                         "k": _f(BASELINE[2] / 1e3)},
            "grid_top": _f(doc["grid_n_per_mm"][-1]), "configs": doc["configs"]}


COLORS = {0.005: "tab:blue", 0.001: "tab:red"}


def _z_width_figure(doc: dict, path: Path, plt) -> None:
    colors = COLORS
    fig, axs = plt.subplots(1, len(RENDERING_METHODS), figsize=(4 * len(RENDERING_METHODS), 3.6),
                            sharey=True)
    top = doc["grid_n_per_mm"][-1]
    for ax, m in zip(axs, RENDERING_METHODS):
        for z in (z for z in doc["z_width"] if z["method"] == m):
            c = colors[z["control_period_s"]]
            lab = f"{z['control_period_s'] * 1e3:g} ms"
            b = z["damping_n_s_per_m"]
            if z["linear_n_per_mm"] is not None:
                ax.plot(b, np.minimum(z["linear_n_per_mm"], top * 1.2),
                        "-" if len(b) > 1 else "s", mfc="none", color=c, label=f"{lab} linear")
            sim = [top if lb else (s if s is not None else np.nan)
                   for s, lb in zip(z["simulated_n_per_mm"], z["simulated_lower_bound"])]
            ax.plot(b, sim, "o", color=c, label=f"{lab} simulated")
            for bb, s, lb in zip(b, sim, z["simulated_lower_bound"]):
                if lb:
                    ax.annotate("", (bb, s + 1.0), (bb, s),
                                arrowprops={"arrowstyle": "->", "color": c})
            if z["designed_n_s_per_m"] is not None:
                ax.axvline(z["designed_n_s_per_m"], color=c, ls=":", lw=1)
        key = Z_WIDTH_PARAMETER[m]
        if key is None:
            ax.set_xlim(-25.0, 25.0)
            ax.set_xticks([0.0])
        ax.set_title(m)
        ax.set_xlabel("(no damping parameter)" if key is None else
                      key.replace("_n_s_per_m", " (N s/m)").replace("_", " "))
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("largest stable lump stiffness (N/mm)")
    axs[0].legend(fontsize=7)
    fig.suptitle("Z-width per method: stable below the curve (linear) and the points "
                 "(simulator; arrow: whole grid stable); dotted: designed value", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _limits_figure(doc: dict, path: Path, plt) -> None:
    fig, ax = plt.subplots(figsize=(7, 3.6))
    x = np.arange(len(RENDERING_METHODS))
    for i, ts in enumerate(PERIODS_S):
        rs = [next(r for r in doc["rows"] if r["method"] == m and r["control_period_s"] == ts)
              for m in RENDERING_METHODS]
        ax.bar(x + (i - 0.5) * 0.38, [r["max_stable_stiffness_n_per_mm"] for r in rs], 0.38,
               color=COLORS[ts], label=f"{ts * 1e3:g} ms (simulated)")
        ax.plot(x + (i - 0.5) * 0.38, [r["linear_max_stable_stiffness_n_per_mm"] or np.nan
                                       for r in rs], "k_", ms=14)
        ax.plot(x + (i - 0.5) * 0.38, [r["felt_ceiling_n_per_mm"] or np.nan for r in rs],
                "v", color="k", ms=7, label="felt at most (coupling: kc)" if i == 0 else None)
        ax.axhline(TARGET_STIFFNESS_N_PER_M[ts] / 1e3, color=COLORS[ts], ls="--", lw=1)
    ax.set_xticks(x, RENDERING_METHODS)
    ax.set_ylim(0, doc["grid_n_per_mm"][-1] * 1.05)
    ax.set_ylabel("largest stable stiffness (N/mm)")
    ax.set_title("Stiffness limit per method (bars: simulator, black: linear; dashed: "
                 "targets)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figures(doc: dict, fig_dir: Path) -> list[tuple[str, str]]:
    """The Z-width map (one panel per method) and the limits per method and rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    _z_width_figure(doc, fig_dir / "z_width.png", plt)
    _limits_figure(doc, fig_dir / "limits.png", plt)
    return [("z_width.png", "Z-width map per method, linear prediction and simulator"),
            ("limits.png", "Largest stable lump stiffness per method and rate")]


def write(doc: dict, out_dir: str | Path) -> Path:
    """Write ``rendering.json``, ``report.md``, the figures and the designed configuration
    of each rate (``config_5ms.toml``, ``config_1ms.toml``) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = figures(doc, out / "figures")
    (out / "rendering.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    for c in doc["configs"]:
        (out / c["file"]).write_text(c["toml"], encoding="utf-8")
    text = render_template("palpsim.report", "rendering.md.j2", **context(doc),
                           figures=[{"file": f"figures/{f}", "caption": c} for f, c in figs])
    (out / "report.md").write_text(text, encoding="utf-8")
    return out / "report.md"


def run_with_progress_bar(config=None, quick=False) -> dict[str, Any]:
    """:func:`compare` with a tqdm bar on stderr."""
    with percent_bar("rendering-compare") as progress:
        return compare(config, quick, progress)

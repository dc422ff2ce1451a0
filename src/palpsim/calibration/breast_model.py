"""``palpsim breast-model``: does the silicone breast model in series change the paper's
results? (issue 16, beyond the paper)

The paper's operator feels the platform through a silicone breast model (Fig. 1b);
the preset's contact is rigid (the finger's mass moves with the platform). This study
puts the silicone in series (:mod:`palpsim.plant.silicone`) and answers in three
steps, each from computed values:

1. **Same calibration.** Every experiment of the paper with the preset as calibrated,
   rigid against silicone: the values and their verdicts side by side.
2. **Recalibrated.** The silicone sits in the loop that the calibration fits (Figs.
   7-8), so the fit is rerun on the silicone device (the same targets, free values
   and rules as ``palpsim calibrate``) and the predictions (Figs. 9-11) are checked:
   fit and prediction reported apart.
3. **Across the assumption.** The silicone's modulus and thickness are assumed:
   step 2 over a grid of both, to show whether the answer holds across them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .._templates import render as render_template
from ..params import DeviceConfig, in_series, preset
from ..plant.silicone import silicone_contact
from .fit import fit
from .run import predict_rows

FREE_KEY = "controller.nominal_time_constant_s"
GRID_MODULUS_PA = (20e3, 60e3, 120e3, 240e3)
GRID_THICKNESS_M = (0.01, 0.02, 0.04)
SMALL_STRAIN = 0.2
"""Indentation over thickness up to which the linear contact at the preload is taken as
a small-strain model; grid points beyond it are flagged in the report."""


def _experiment_rows(cfg: DeviceConfig, quick: bool) -> tuple[dict[tuple, dict], dict]:
    """The rows of every experiment, and per experiment the largest force (N) the finger
    puts on the platform in the x-y plane (through the silicone, if any)."""
    from ..experiments import registry

    out, peaks = {}, {}
    for name, exp in registry.EXPERIMENTS.items():
        res = exp.run(exp.quick(cfg) if quick else exp.full(cfg))
        for r in res.rows:
            out[(name, r.setting, r.axis, r.metric)] = r.to_dict()
        peaks[name] = max(float(np.max(np.linalg.norm(rec["operator_force_n"][:, :2], axis=1)))
                          for rec in res.recordings.values())
    return out, peaks


def side_by_side(cfg: DeviceConfig, quick: bool = False) -> tuple[list[dict], list[dict]]:
    """Step 1: every row of the paper's experiments, rigid (``cfg``) and with the
    silicone in series (the same values otherwise); and per experiment the largest
    in-plane force through the silicone over the preload (the friction coefficient the
    finger needs to stick, which the model assumes)."""
    rigid, _ = _experiment_rows(cfg, quick)
    sil, peaks = _experiment_rows(in_series(cfg, **_breast_values(cfg)), quick)
    f0 = cfg.breast_model.preload_force_n
    stick = [{"experiment": k, "peak_force_n": v, "needed_friction": v / f0}
             for k, v in peaks.items()]
    rows = []
    for key, r in rigid.items():
        s = sil[key]
        rows.append({"experiment": key[0], "setting": key[1], "axis": key[2],
                     "metric": key[3], "unit": r["unit"], "paper": r["paper_value"],
                     "rigid": r["value"], "silicone": s["value"],
                     "rigid_verdict": r["verdict"], "silicone_verdict": s["verdict"],
                     "verdict_changed": r["verdict"] != s["verdict"]})
    return rows, stick


def _breast_values(cfg: DeviceConfig) -> dict[str, float]:
    """The silicone's values of ``cfg.breast_model`` (all but ``contact``)."""
    return {k: v for k, v in cfg.breast_model.to_dict().items() if k != "contact"}


def recalibrated(cfg: DeviceConfig, targets, seed: int) -> dict[str, Any]:
    """Step 2 for the silicone device ``cfg``: refit the free value on Figs. 7-8, then
    check every target; with the contact's stiffness for the record."""
    fr = fit(cfg, targets, seed=seed)
    fitted = targets.configure(cfg, fr.values)
    fit_rows, pred_rows = predict_rows(fitted, targets)
    sil = silicone_contact(cfg.breast_model)
    strain = sil.indentation_m / cfg.breast_model.thickness_m
    return {"modulus_kpa": cfg.breast_model.youngs_modulus_pa / 1e3,
            "indentation_over_thickness": strain,
            "contact_radius_over_thickness": sil.contact_radius_m / cfg.breast_model.thickness_m,
            "small_strain": strain <= SMALL_STRAIN,
            "thickness_mm": cfg.breast_model.thickness_m * 1e3,
            "tangential_stiffness_n_per_m": sil.tangential_stiffness_n_per_m,
            "normal_stiffness_n_per_m": sil.normal_stiffness_n_per_m,
            "free_values": dict(fr.values), "fit": fit_rows, "predict": pred_rows,
            "fit_holds": sum(r["holds"] for r in fit_rows), "n_fit": len(fit_rows),
            "predict_holds": sum(r["holds"] for r in pred_rows), "n_predict": len(pred_rows),
            "failing": [r["id"] for r in fit_rows + pred_rows if not r["holds"]]}


def _limits(label: str, cfg: DeviceConfig) -> tuple[str, dict[str, float]]:
    """The linear and the simulated stiffness limit of ``cfg`` (N/mm), a task of its own."""
    from ..analysis.stability import linear_stiffness_limit
    from ..experiments.limit import simulated_stiffness_limit

    return label, {"linear_n_per_mm": linear_stiffness_limit(cfg) / 1e3,
                   "simulated_n_per_mm":
                       float(simulated_stiffness_limit(cfg).limit_n_per_m[0]) / 1e3}


def study(cfg: DeviceConfig | None = None, quick: bool = False,
          progress: Callable[[float], None] | None = None,
          executor=None) -> dict[str, Any]:
    """The three steps (see the module doc) for the rigid configuration ``cfg`` (default:
    the preset; its ``breast_model`` values are the silicone's); a JSON-ready doc.

    Step 1, the refit, the limits and each grid point are independent tasks, run on
    ``executor`` (a ``concurrent.futures`` executor, e.g. the study engine's
    :meth:`palpsim.sweep.Engine.executor`; default: one after the other here). The
    refit of the configuration's own silicone is one fit: where the grid holds the same
    configuration, its fit is the refit (each fit is seeded, so the two would be equal).
    """
    from ..sweep import Tasks
    from ..targets import load_targets

    t0 = time.perf_counter()
    base = (preset() if cfg is None else cfg)
    base = base.replace(breast_model=base.breast_model.replace(contact="rigid"))
    targets = load_targets()
    sil = in_series(base, **_breast_values(base))
    bm = base.breast_model  # quick: only the configuration's own silicone
    mods, thick = ((bm.youngs_modulus_pa,), (bm.thickness_m,)) if quick else \
        (GRID_MODULUS_PA, GRID_THICKNESS_M)
    grid_cfgs = [in_series(sil, youngs_modulus_pa=e, thickness_m=h) for e in mods for h in thick]
    tasks = Tasks(executor, 1 + len(grid_cfgs) + 3 + (sil not in grid_cfgs), progress)
    submit = tasks.submit
    f_rows = submit(side_by_side, base, quick)
    f_grid = [submit(recalibrated, c, targets, targets.seed) for c in grid_cfgs]
    f_refit = f_grid[grid_cfgs.index(sil)] if sil in grid_cfgs else \
        submit(recalibrated, sil, targets, targets.seed)
    f_lim = [submit(_limits, "rigid", base), submit(_limits, "silicone", sil)]
    refit = f_refit.result()
    refit_cfg = targets.configure(sil, refit["free_values"])
    f_lim.append(submit(_limits, "silicone_refit", refit_cfg))
    limits = dict(f.result() for f in f_lim)
    rows, stick = f_rows.result()
    grid = [f.result() for f in f_grid]
    changed = [r for r in rows if r["verdict_changed"]]
    return {"mode": "quick" if quick else "full", "elapsed_s": time.perf_counter() - t0,
            "free_key": FREE_KEY, "rigid_free_value": _get(base, FREE_KEY),
            "silicone": {**_breast_values(base),
                         **{k: v for k, v in vars(silicone_contact(sil.breast_model)).items()}},
            "finger": {"mass_kg": base.operator.finger_mass_kg,
                       "stiffness_n_per_m": base.operator.finger_stiffness_n_per_m,
                       "grip_stiffness_n_per_m": base.operator.grip_stiffness_n_per_m},
            "rows": rows, "changed": changed, "stick": stick, "small_strain": SMALL_STRAIN,
            "refit": refit, "limits": limits,
            "grid": grid, "grid_all_hold": [g for g in grid if not g["failing"]]}


def _get(cfg: DeviceConfig, key: str) -> float:
    sec, name = key.split(".")
    return float(getattr(getattr(cfg, sec), name))


def figure(doc: dict, path: Path) -> None:
    """Targets holding after the refit, over the silicone's modulus and thickness."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    hs = sorted({g["thickness_mm"] for g in doc["grid"]})
    for i, h in enumerate(hs):
        pts = sorted((g["modulus_kpa"], g["fit_holds"] + g["predict_holds"])
                     for g in doc["grid"] if g["thickness_mm"] == h)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", color=f"C{i}",
                label=f"silicone {h:g} mm")
    g0 = doc["grid"][0]
    ax.axhline(g0["n_fit"] + g0["n_predict"], color="k", lw=0.8, ls="--",
               label="every target")
    ax.set_xscale("log")
    ax.set_xlabel("silicone Young's modulus (kPa)")
    ax.set_ylabel("targets that hold after the refit")
    ax.set_title("Breast model in series: the paper's targets after recalibration")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(doc: dict, out_dir: str | Path) -> Path:
    """Write ``breast_model.json``, ``breast_model.png`` and ``report.md``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figure(doc, out / "breast_model.png")
    (out / "breast_model.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    (out / "report.md").write_text(
        render_template("palpsim.calibration", "breast_model.md.j2", doc=doc),
        encoding="utf-8")
    return out / "report.md"

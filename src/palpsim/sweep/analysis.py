"""A finished study read back: outputs, global sensitivity indices (SALib), maps, report.

Outputs are the store's variables cell by cell: ``limit_n_per_m``, or
``time_to_63_s[5 N, x]`` for a metric's setting and axis. Sensitivity indices need a
study sampled for them (``sampling = "sobol"``: SALib's Saltelli design and Sobol'
first-order and total indices; ``"morris"``: elementary effects, mu* and sigma); an
output with any missing value (a failed chunk, a NaN metric) or no variation gets no
indices, and the report says which and why.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .spec import SweepSpec, parse_spec
from .store import DONE, ResultStore, open_results

MAX_OUTPUTS = 40
"""Outputs analysed and tabulated at most: the verdicts and the stiffness limit first
(``*_agrees``, ``stable``, ``limit_*``), then the metrics in the store's order; the
report says how many were left out (all are in the store)."""


def _verdict_first(name: str) -> int:
    base = name.split("[", 1)[0]
    return 0 if (base.endswith("_agrees") or base == "stable" or base.startswith("limit_")) \
        else 1


def flat_outputs(store: ResultStore) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``{label: values per variant}`` of every cell, and the variants' parameter values."""
    import xarray as xr

    ds = xr.open_zarr(store.path, consolidated=False)
    keys = json.loads(ds.attrs["parameters"])
    x = np.column_stack([np.asarray(ds[k].values, float) for k in keys])
    out: dict[str, np.ndarray] = {}
    for name in ds.data_vars:
        if name in ("chunk_status", "chunk_compute_s"):
            continue
        v = ds[name]
        a = np.asarray(v.values, float)
        if a.ndim == 1:
            out[name] = a
            continue
        extra = [d for d in v.dims if d != "variant"]
        labels = [list(map(str, ds[d].values)) for d in extra]
        for idx in np.ndindex(*a.shape[1:]):
            cell = a[(slice(None), *idx)]
            if np.all(np.isnan(cell)):
                continue
            tag = ", ".join(_fmt_label(d, labels[i][k]) for i, (d, k) in
                            enumerate(zip(extra, idx)))
            out[f"{name}[{tag}]"] = cell
    order = sorted(out, key=_verdict_first)  # stable sort: store order within each group
    return {k: out[k] for k in order}, x


def _fmt_label(dim: str, value: str) -> str:
    if dim == "stiffness_n_per_m":
        return f"K={float(value) / 1e3:g} N/mm"
    return value


def sensitivity(spec: SweepSpec, outputs: dict[str, np.ndarray], x: np.ndarray) -> dict:
    """SALib indices per output (``rows``) and outputs left out with the reason."""
    if spec.sampling not in ("sobol", "morris"):
        return {"method": None, "rows": [], "skipped": []}
    problem = spec.problem()
    rows, skipped = [], []
    for label, y in list(outputs.items())[:MAX_OUTPUTS]:
        if np.any(np.isinf(y)):
            skipped.append({"output": label, "why": f"{int(np.sum(np.isinf(y)))} variants "
                            "stable on the whole stiffness grid (limit above its top); "
                            "limit_stable_n_per_m holds the grid's top for them"})
            continue
        if np.any(np.isnan(y)):
            skipped.append({"output": label, "why": f"{int(np.sum(np.isnan(y)))} "
                                                    "variants without a value"})
            continue
        if np.ptp(y) == 0.0:
            skipped.append({"output": label, "why": "the same value in every variant"})
            continue
        rows += _indices(spec, problem, x, y, label)
    return {"method": spec.sampling, "rows": rows, "skipped": skipped}


def _indices(spec: SweepSpec, problem: dict, x: np.ndarray, y: np.ndarray,
             label: str) -> list[dict]:
    if spec.sampling == "sobol":
        from SALib.analyze import sobol

        si = sobol.analyze(problem, y, calc_second_order=True, seed=spec.seed)
        return [{"output": label, "parameter": k, "S1": float(si["S1"][i]),
                 "S1_conf": float(si["S1_conf"][i]), "ST": float(si["ST"][i]),
                 "ST_conf": float(si["ST_conf"][i])} for i, k in enumerate(problem["names"])]
    from SALib.analyze import morris

    si = morris.analyze(problem, x, y, seed=spec.seed)
    return [{"output": label, "parameter": k, "mu_star": float(si["mu_star"][i]),
             "mu_star_conf": float(si["mu_star_conf"][i]), "sigma": float(si["sigma"][i])}
            for i, k in enumerate(problem["names"])]


def map_figures(spec: SweepSpec, outputs: dict[str, np.ndarray], x: np.ndarray,
                out_dir: Path, n_maps: int = 4) -> list[dict]:
    """A metric over the first two varied parameters (a stability map for the limit or
    a verdict): a colour grid for a grid study, coloured points otherwise."""
    if x.shape[1] < 2:
        return _line_figures(spec, outputs, x, out_dir, n_maps)
    from matplotlib.figure import Figure

    figs = []
    k0, k1 = spec.keys[0], spec.keys[1]
    for i, (label, y) in enumerate(list(outputs.items())[:n_maps]):
        fig = Figure(figsize=(5.6, 4.4), layout="constrained")
        ax = fig.subplots()
        grid = _as_grid(spec, x, y)
        if grid is not None:
            gx, gy, gz = grid
            m = ax.pcolormesh(gx, gy, gz.T, shading="nearest", cmap="viridis")
        else:
            m = ax.scatter(x[:, 0], x[:, 1], c=y, s=9, cmap="viridis")
        fig.colorbar(m, ax=ax, label=label)
        ax.set_xlabel(k0)
        ax.set_ylabel(k1)
        extra = " (other parameters: all values)" if x.shape[1] > 2 else ""
        ax.set_title(f"{label}{extra}", fontsize=9)
        name = f"map_{i}.png"
        fig.savefig(out_dir / name, dpi=110)
        figs.append({"file": name, "output": label})
    return figs


def _as_grid(spec: SweepSpec, x: np.ndarray, y: np.ndarray):
    """(x0 values, x1 values, y on their grid) for a 2-parameter grid study, else None."""
    if spec.sampling != "grid" or x.shape[1] != 2:
        return None
    u0, u1 = np.unique(x[:, 0]), np.unique(x[:, 1])
    z = np.full((len(u0), len(u1)), np.nan)
    z[np.searchsorted(u0, x[:, 0]), np.searchsorted(u1, x[:, 1])] = y
    return u0, u1, z


def _line_figures(spec, outputs, x, out_dir: Path, n_maps: int) -> list[dict]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    order = np.argsort(x[:, 0])
    for label, y in list(outputs.items())[:n_maps]:
        ax.plot(x[order, 0], y[order], ".-", label=label)
    ax.set_xlabel(spec.keys[0])
    ax.legend(fontsize=7)
    fig.savefig(out_dir / "map_0.png", dpi=110)
    return [{"file": "map_0.png", "output": ", ".join(list(outputs)[:n_maps])}]


def _summary(y: np.ndarray) -> dict[str, Any]:
    """Variants with a value (inf counts: a limit above the grid), and min/median/max
    of the values (inf included, so a median can read "inf")."""
    f = y[~np.isnan(y)]
    if not len(f):
        return {"n": 0, "n_inf": 0, "min": None, "median": None, "max": None}
    return {"n": int(len(f)), "n_inf": int(np.sum(np.isinf(f))), "min": float(f.min()),
            "median": float(np.median(f)), "max": float(f.max())}


def write_report(out_dir: str | Path, run: Any = None) -> dict:
    """``report.md`` and ``report.json`` beside the store: outputs, maps, indices."""
    from .._templates import render

    out = Path(out_dir)
    store = ResultStore(out / "results.zarr")
    attrs = store.attrs()
    spec = parse_spec(attrs["spec"], Path(attrs.get("spec_dir", ".")))
    status = store.status()
    outputs, x = flat_outputs(store)
    doc = {
        "title": attrs.get("title") or "", "evaluation": attrs["evaluation"],
        "sampling": attrs["sampling"], "parameters": json.loads(attrs["parameters"]),
        "n_variants": int(attrs["n_variants"]), "n_chunks": int(len(status)),
        "chunks_done": int(np.sum(status == DONE)),
        "errors": [{"chunk": k, "error": v} for k, v in sorted(store.errors().items())
                   if status[k] != DONE],
        "version": attrs.get("palpsim_version"), "digest": attrs.get("spec_digest"),
        "outputs": [{"output": k, **_summary(v)} for k, v in list(outputs.items())[:MAX_OUTPUTS]],
        "n_outputs": len(outputs), "max_outputs": MAX_OUTPUTS,
        "maps": map_figures(spec, outputs, x, out),
        "sensitivity": sensitivity(spec, outputs, x),
        "run": None if run is None else {"computed": run.computed, "done_before":
                                         run.done_before, "failed": run.failed,
                                         "elapsed_s": run.elapsed_s, "where": run.where},
    }
    (out / "report.json").write_text(json.dumps(doc, indent=1, default=_json))
    (out / "report.md").write_text(render("palpsim.sweep", "report.md.j2", doc=doc,
                                          fmt=_fmt))
    return doc


def _json(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return str(v)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else ("inf" if v > 0 else "-inf"
                                                     if v < 0 else "nan")
    return str(v)


__all__ = ["flat_outputs", "map_figures", "open_results", "sensitivity", "write_report"]

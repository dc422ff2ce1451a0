"""``palpsim reproduce``: run the paper's experiments and write the report.

Writes, into one folder: ``index.html`` and its Markdown twin ``report.md``
(per experiment: figures in the style of the paper and a table of each
metric next to the paper's value with a verdict and a note),
``metrics.json`` (``{"rows": [...], ...}``), ``figures/*.png`` and
``config.toml`` (the resolved configuration, the same for every experiment).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from .. import __version__
from .._progress import percent_bar
from .._templates import render as render_template
from ..experiments import registry
from ..params import DeviceConfig, dumps_config, preset
from . import figures


def roles() -> dict[str, str]:
    """Experiment -> "fitted" (its figure calibrated the preset) or "predicted"
    (not used by the calibration), from the shipped calibration targets."""
    from ..targets import load_targets

    t = load_targets()
    fit = {x.experiment for x in t.fit}
    return {name: ("fitted" if name in fit else "predicted") for name in registry.EXPERIMENTS}


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "nan"
        return f"{v:.4g}"
    return str(v)


def make_figures(result, fig_dir: Path) -> list[tuple[Path, str]]:
    """The figures of one experiment result: list of (path, caption)."""
    name, recs = result.experiment, result.recordings
    out = []
    if name == "force_step":
        ts = result.scenario.step_time_s
        p = figures.plot_force_time(recs, fig_dir / "force_step.png",
                                    "Fig. 7: step response of the generation force",
                                    t_range_s=(ts - 0.1, ts + 0.5))
        out.append((p, "Generation force (pressure sensors) for 1 N and 5 N steps, x and y."))
    elif name == "force_sine":
        t1 = result.scenario.duration_s
        p = figures.plot_force_time(recs, fig_dir / "force_sine.png",
                                    "Fig. 8: response to a sinusoidal reference",
                                    t_range_s=(max(result.scenario.skip_s, t1 - 2.0), t1))
        out.append((p, "Reference and generation force at 1 Hz and 3 Hz."))
    elif name == "disturbance":
        t1 = result.scenario.duration_s
        p = figures.plot_disturbance(recs, fig_dir / "disturbance.png", result.scenario.axis,
                                     "Fig. 9: disturbance force rejection (fr = 0)",
                                     t_range_s=(max(result.scenario.skip_s, t1 - 3.0), t1))
        out.append((p, "Residual force fg - fd and platform displacement for Tq = 5, 7, 10 ms."))
    elif name == "stiffness":
        p = figures.plot_force_displacement(recs, fig_dir / "stiffness.png",
                                            wall_m=result.extras.get("wall_position_m"),
                                            title="Fig. 10: stiffness control property")
        out.append((p, "Force-sensor force against displacement (x + 25 mm) per K."))
    elif name in ("lump_trace", "collapse"):
        (label, rec), = recs.items()
        tag = "11a" if name == "lump_trace" else "11b"
        p = figures.plot_trace(rec, fig_dir / f"{name}.png", result.tissues.get(label),
                               f"Fig. {tag}: {label}")
        out.append((p, "Fingertip trajectory (encoder) with the virtual lump drawn."))
    return out


def _row_context(r) -> dict[str, str]:
    return {"setting": r.setting, "axis": r.axis, "metric": r.metric, "value": _fmt(r.value),
            "unit": r.unit, "paper": _fmt(r.paper_value), "verdict": r.verdict, "note": r.note}


def report_context(results, fig_paths, meta) -> dict[str, Any]:
    """Everything the report templates print, formatted from the computed results.

    The templates (``report/templates/*.j2``) hold the words; every number and
    every verdict in them comes from here, so a sentence cannot contradict the
    table next to it.
    """
    role = roles()
    sections = []
    for res in results:
        exp = registry.get(res.experiment)
        rows = [_row_context(r) for r in res.rows]
        verdicts = [r.verdict for r in res.rows]
        sens = res.extras.get("sensitivity") or []
        labels = list(sens[0]["stable"]) if sens else []
        sections.append({
            "name": res.experiment, "figure": exp.figure, "title": exp.title,
            "role": role[res.experiment],
            "counts": {v: verdicts.count(v) for v in ("agrees", "differs", "n/a")},
            "figures": [{"file": p.name, "caption": cap} for p, cap in fig_paths[res.experiment]],
            "rows": rows,
            "differs": [r for r in rows if r["verdict"] == "differs"],
            "sensitivity": {"labels": labels, "lines": [
                {"push": f"{s['push_duration_s']:g}", "speed": f"{s['press_speed_mm_per_s']:.1f}",
                 "verdicts": ["stable" if s["stable"][k] else "unstable" for k in labels]}
                for s in sens]} if sens else None,
        })
    return {"meta": meta, "sections": sections}


def _rendering_part(cfg, quick: bool, out: Path, progress) -> dict[str, Any]:
    """Run ``palpsim rendering-compare`` into ``out/rendering``; the section's context."""
    from .rendering import compare, write

    rdoc = compare(cfg, quick, progress)
    write(rdoc, out / "rendering")
    return beyond_context(rdoc)


def _depth_part(cfg, quick: bool, out: Path) -> dict[str, Any]:
    """Run ``palpsim depth-press`` (the z axis) into ``out/depth``; the section's context."""
    from . import depth

    ddoc = depth.compare(quick, cfg)
    depth.write(ddoc, out / "depth")
    return {"link": "depth/report.md", "mode": ddoc["mode"],
            "shows_deep_not_light": ddoc["shows_deep_not_light"],
            "inclusion": ddoc["inclusion"], "weber_fraction": ddoc["weber_fraction"],
            "lines": [{"level": r["level"], "indentation": f"{r['indentation_mm']:.1f}",
                       "contrast": f"{100 * r['stiffness_contrast']:+.0f}",
                       "law": f"{100 * r['law_stiffness_contrast']:+.0f}",
                       "shows": "yes" if r["perceptible"] else "no"} for r in ddoc["rows"]]}


def _breast_part(cfg, quick: bool, out: Path, progress) -> dict[str, Any]:
    """Run ``palpsim breast-model`` into ``out/breast_model``; the section's context."""
    from ..calibration import breast_model

    bdoc = breast_model.study(cfg, quick, progress)
    breast_model.write(bdoc, out / "breast_model")
    r = bdoc["refit"]
    return {"link": "breast_model/report.md", "mode": bdoc["mode"],
            "modulus_kpa": bdoc["silicone"]["youngs_modulus_pa"] / 1e3,
            "thickness_mm": 1e3 * bdoc["silicone"]["thickness_m"],
            "n_rows": len(bdoc["rows"]), "changed": bdoc["changed"], "free_key": bdoc["free_key"],
            "rigid_free_value": bdoc["rigid_free_value"],
            "refit_free_value": r["free_values"][bdoc["free_key"]],
            "fit_holds": r["fit_holds"], "n_fit": r["n_fit"], "predict_holds": r["predict_holds"],
            "n_predict": r["n_predict"], "failing": r["failing"],
            "n_grid": len(bdoc["grid"]),
            "grid_all_hold": [{"modulus_kpa": g["modulus_kpa"], "thickness_mm": g["thickness_mm"]}
                              for g in bdoc["grid_all_hold"]]}


def _beyond_parts(cfg, quick: bool, out: Path, progress, done: int, n_parts: int):
    """The parts beyond the paper, each in its own folder: the rendering comparison, the
    z axis' depth press, then the breast model in series (the last three parts of the
    progress)."""
    def part(i):
        return lambda f: progress is not None and progress((done + i + min(1.0, f)) / n_parts)

    beyond = _rendering_part(cfg, quick, out, part(0))
    depth = _depth_part(cfg, quick, out)
    part(1)(1.0)
    breast = _breast_part(cfg, quick, out, part(2))
    if progress is not None:
        progress(1.0)
    return beyond, depth, breast


def beyond_context(rdoc: dict) -> dict[str, Any]:
    """The "Beyond the paper" section: the rendering comparison's headline per method and
    rate (``rendering/report.md`` holds the whole comparison)."""
    lines = []
    for r in rdoc["rows"]:
        k = r["max_stable_stiffness_n_per_mm"]
        lines.append({"method": r["method"], "rate": f"{r['control_period_s'] * 1e3:g} ms",
                      "limit": (">= " if r["max_stable_is_lower_bound"] else "") + f"{k:.3g}"
                      + ("" if r["felt_ceiling_n_per_mm"] is None else
                         f" (felt at most {r['felt_ceiling_n_per_mm']:.3g})"),
                      "k": f"{r['evaluated_stiffness_n_per_mm']:g}",
                      "felt_err": "n/a (unstable)" if r["felt_stiffness_error_pct"] is None
                      else f"{r['felt_stiffness_error_pct']:+.1f}"})
    met = [v["method"] for v in rdoc["verdicts"] if v["all_met"]]
    return {"link": "rendering/report.md", "lines": lines, "met": met,
            "mode": rdoc["mode"]}


def render(template: str, context: dict[str, Any]) -> str:
    """Render one of the report templates (``reproduce.md.j2``, ``reproduce.html.j2``)."""
    return render_template("palpsim.report", template, **context)


def differences(result) -> str:
    """The generated sentence listing the rows of ``result`` that differ from the paper
    ("" if none): the same template the reports include."""
    rows = [_row_context(r) for r in result.rows if r.verdict == "differs"]
    if not rows:
        return ""
    return render_template("palpsim.report", "differs.j2", s={"differs": rows}).strip()


def write_markdown(path: Path, results, fig_paths, meta) -> None:
    path.write_text(render("reproduce.md.j2", report_context(results, fig_paths, meta)),
                    encoding="utf-8")


def write_html(path: Path, results, fig_paths, meta) -> None:
    path.write_text(render("reproduce.html.j2", report_context(results, fig_paths, meta)),
                    encoding="utf-8")


def reproduce(out_dir: str | Path, quick: bool = False, only: str | None = None,
              config: DeviceConfig | None = None, progress=None) -> dict[str, Any]:
    """Run the experiments (all, or ``only`` one) and write the report into ``out_dir``.

    Parameters
    ----------
    out_dir : output folder (created)
    quick : use each experiment's quick scenario (smoke check)
    only : the name of one experiment (ParameterError for an unknown name)
    config : the one configuration for every experiment (default: the paper preset)
    progress : called with the fraction done (0..1)

    Returns
    -------
    dict : the metrics.json content
    """
    names = [registry.get(only).name] if only else list(registry.EXPERIMENTS)
    cfg = preset() if config is None else config
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results, fig_paths = [], {}
    n_parts = len(names) + 3 * (only is None)  # the parts beyond the paper come last
    for i, name in enumerate(names):
        exp = registry.EXPERIMENTS[name]
        sc = exp.quick(cfg) if quick else exp.full(cfg)

        def sub(f, i=i):
            if progress is not None:
                progress((i + min(1.0, f) * 0.9) / n_parts)

        res = exp.run(sc, progress=sub)
        results.append(res)
        fig_paths[name] = make_figures(res, fig_dir)
        if progress is not None:
            progress((i + 1) / n_parts)
    beyond, depth, breast = (None, None, None) if only is not None else _beyond_parts(
        cfg, quick, out, progress, len(names), n_parts)
    meta = {"palpsim_version": __version__, "mode": "quick" if quick else "full",
            "elapsed_s": time.perf_counter() - t0, "beyond": beyond, "depth": depth,
            "breast": breast}
    (out / "config.toml").write_text(dumps_config(cfg), encoding="utf-8")
    doc = {"palpsim_version": __version__, "mode": meta["mode"],
           "beyond_the_paper": None if beyond is None else {"rendering": beyond["link"],
                                                            "depth": depth["link"],
                                                            "breast_model": breast["link"]},
           "experiments": names, "elapsed_s": round(meta["elapsed_s"], 3),
           "roles": {res.experiment: roles()[res.experiment] for res in results},
           "rows": [r.to_dict() for res in results for r in res.rows],
           "extras": {res.experiment: _jsonable(res.extras) for res in results if res.extras}}
    (out / "metrics.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    write_markdown(out / "report.md", results, fig_paths, meta)
    write_html(out / "index.html", results, fig_paths, meta)
    return doc


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if hasattr(x, "item"):
        return x.item()
    return x


def run_with_progress_bar(out_dir, quick=False, only=None, config=None) -> dict[str, Any]:
    """:func:`reproduce` with a tqdm bar on stderr."""
    with percent_bar("reproduce") as progress:
        return reproduce(out_dir, quick, only, config, progress)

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
import os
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


STUDIES = ("rendering", "depth", "breast_model")
"""The parts beyond the paper, each in its own folder of the report."""


def _rendering_study(cfg, quick, progress, executor):
    from .rendering import compare

    return compare(cfg, quick, progress, executor)


def _depth_study(cfg, quick, progress, executor):
    from . import depth

    doc = executor.submit(depth.compare, quick, cfg).result()
    progress(1.0)
    return doc


def _breast_study(cfg, quick, progress, executor):
    from ..calibration import breast_model

    return breast_model.study(cfg, quick, progress, executor)


def _write_study(name: str, doc: dict, out: Path) -> None:
    if name == "rendering":
        from .rendering import write
    elif name == "depth":
        from .depth import write
    else:
        from ..calibration.breast_model import write
    write(doc, out / name)


def study_key(name: str, cfg: DeviceConfig, quick: bool) -> str:
    """The content key of a study's result: the study, its configuration, the mode and
    the digest of palpsim's code (:func:`palpsim.code_digest`)."""
    import hashlib

    from .. import code_digest

    h = hashlib.sha256("\n".join([name, "quick" if quick else "full", code_digest(),
                                  dumps_config(cfg)]).encode())
    return h.hexdigest()[:24]


def study_cache_dir() -> Path:
    """Where the studies' results are kept by content (``palpsim reproduce`` reuses them):
    ``$PALPSIM_STUDY_CACHE`` if set (the test suite's own folder), else ``studies/`` in
    palpsim's cache folder."""
    from .. import cache_root

    env = os.environ.get("PALPSIM_STUDY_CACHE")
    return Path(env) if env else Path(cache_root()) / "studies"


def _cached(name: str, cfg, quick: bool) -> dict | None:
    p = study_cache_dir() / f"{name}-{study_key(name, cfg, quick)}.json"
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _keep(name: str, cfg, quick: bool, doc: dict) -> None:
    folder = study_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{name}-{study_key(name, cfg, quick)}.json"
    tmp = p.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(doc), encoding="utf-8")
    os.replace(tmp, p)  # whole or absent, also under a concurrent run


def run_studies(cfg, quick: bool, out: Path, progress=None, workers: int | None = None,
                use_cache: bool = True) -> tuple[dict[str, dict], dict[str, bool]]:
    """The parts beyond the paper (:data:`STUDIES`), each written into its folder of
    ``out``: a result cached for the same configuration, mode and code is reused;
    the others run side by side as tasks on the study engine's local workers
    (``workers``, default one per core; 1: in this process). Returns the documents and,
    per study, whether it came from the cache."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from ..sweep import Engine, InlineExecutor, default_workers

    runners = {"rendering": _rendering_study, "depth": _depth_study,
               "breast_model": _breast_study}
    docs = {n: (_cached(n, cfg, quick) if use_cache else None) for n in STUDIES}
    from_cache = {n: docs[n] is not None for n in STUDIES}
    todo = [n for n in STUDIES if docs[n] is None]
    frac = {n: 0.0 if n in todo else 1.0 for n in STUDIES}
    lock = threading.Lock()

    def part(name):
        def f(x):
            with lock:
                frac[name] = min(1.0, float(x))
                if progress is not None:
                    progress(sum(frac.values()) / len(STUDIES))
        return f

    n = workers if workers is not None else default_workers()
    if todo and n <= 1:  # in this process, one after the other
        ex = InlineExecutor()
        for name in todo:
            docs[name] = runners[name](cfg, quick, part(name), ex)
            _keep(name, cfg, quick, docs[name])
    elif todo:
        with Engine(workers=n) as engine:
            ex = engine.executor()
            # each study submits its tasks and waits for them in a thread of its own
            with ThreadPoolExecutor(len(todo)) as threads:
                futs = {name: threads.submit(runners[name], cfg, quick, part(name), ex)
                        for name in todo}
                for name in todo:
                    docs[name] = futs[name].result()
                    _keep(name, cfg, quick, docs[name])
    for name in STUDIES:
        _write_study(name, docs[name], out)
    if progress is not None:
        progress(1.0)
    return docs, from_cache


def _depth_context(ddoc: dict) -> dict[str, Any]:
    return {"link": "depth/report.md", "mode": ddoc["mode"],
            "shows_deep_not_light": ddoc["shows_deep_not_light"],
            "inclusion": ddoc["inclusion"], "weber_fraction": ddoc["weber_fraction"],
            "lines": [{"level": r["level"], "indentation": f"{r['indentation_mm']:.1f}",
                       "contrast": f"{100 * r['stiffness_contrast']:+.0f}",
                       "law": f"{100 * r['law_stiffness_contrast']:+.0f}",
                       "shows": "yes" if r["perceptible"] else "no"} for r in ddoc["rows"]]}


def _breast_context(bdoc: dict) -> dict[str, Any]:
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
              config: DeviceConfig | None = None, progress=None, paper_only: bool = False,
              workers: int | None = None, use_cache: bool = True) -> dict[str, Any]:
    """Run the experiments (all, or ``only`` one) and write the report into ``out_dir``;
    then the parts beyond the paper (:func:`run_studies`; not with ``only`` or
    ``paper_only``), and the report again with their sections.

    Parameters
    ----------
    out_dir : output folder (created)
    quick : use each experiment's quick scenario (smoke check)
    only : the name of one experiment (ParameterError for an unknown name)
    config : the one configuration for every experiment (default: the paper preset)
    progress : called with the fraction done (0..1)
    paper_only : the paper's experiments only
    workers : the study engine's local workers for the parts beyond the paper (default
        one per core)
    use_cache : reuse a part beyond the paper computed before for the same
        configuration, mode and code

    Returns
    -------
    dict : the metrics.json content
    """
    names = [registry.get(only).name] if only else list(registry.EXPERIMENTS)
    cfg = preset() if config is None else config
    beyond_too = only is None and not paper_only
    out = Path(out_dir)
    t0 = time.perf_counter()
    # the paper's experiments come first, the parts beyond it after (a third of the bar)
    paper_share = 2.0 / 3.0 if beyond_too else 1.0
    results, fig_paths = _run_paper(names, cfg, quick, out / "figures", None if progress is None
                                    else (lambda f: progress(paper_share * f)))
    paper_s = time.perf_counter() - t0
    doc = _write_report(out, cfg, quick, names, results, fig_paths, paper_s, None)
    if not beyond_too:
        return doc
    docs, from_cache = run_studies(
        cfg, quick, out, None if progress is None else
        (lambda f: progress(paper_share + (1.0 - paper_share) * f)), workers, use_cache)
    beyond = {"rendering": beyond_context(docs["rendering"]),
              "depth": _depth_context(docs["depth"]),
              "breast": _breast_context(docs["breast_model"]),
              "from_cache": [n for n in STUDIES if from_cache[n]]}
    return _write_report(out, cfg, quick, names, results, fig_paths, paper_s, beyond,
                         time.perf_counter() - t0)


def _run_paper(names, cfg, quick: bool, fig_dir: Path, progress):
    """The paper's experiments ``names`` and their figures: (results, figure paths)."""
    fig_dir.mkdir(parents=True, exist_ok=True)
    results, fig_paths = [], {}
    for i, name in enumerate(names):
        exp = registry.EXPERIMENTS[name]
        sc = exp.quick(cfg) if quick else exp.full(cfg)

        def sub(f, i=i):
            if progress is not None:
                progress((i + min(1.0, f) * 0.9) / len(names))

        res = exp.run(sc, progress=sub)
        results.append(res)
        fig_paths[name] = make_figures(res, fig_dir)
        if progress is not None:
            progress((i + 1) / len(names))
    return results, fig_paths


def _write_report(out: Path, cfg, quick: bool, names, results, fig_paths, paper_s: float,
                  beyond: dict | None, elapsed_s: float | None = None) -> dict[str, Any]:
    """``metrics.json``, ``report.md``, ``index.html`` and ``config.toml``: the paper's
    experiments, with the parts beyond it when ``beyond`` holds their contexts."""
    elapsed = paper_s if elapsed_s is None else elapsed_s
    meta = {"palpsim_version": __version__, "mode": "quick" if quick else "full",
            "elapsed_s": elapsed, "paper_s": paper_s,
            "beyond": None if beyond is None else beyond["rendering"],
            "depth": None if beyond is None else beyond["depth"],
            "breast": None if beyond is None else beyond["breast"],
            "from_cache": [] if beyond is None else beyond["from_cache"]}
    (out / "config.toml").write_text(dumps_config(cfg), encoding="utf-8")
    role = roles()
    doc = {"palpsim_version": __version__, "mode": meta["mode"],
           "beyond_the_paper": None if beyond is None else {
               "rendering": meta["beyond"]["link"], "depth": meta["depth"]["link"],
               "breast_model": meta["breast"]["link"], "from_cache": meta["from_cache"]},
           "experiments": names, "elapsed_s": round(elapsed, 3),
           "paper_elapsed_s": round(paper_s, 3),
           "roles": {res.experiment: role[res.experiment] for res in results},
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


def run_with_progress_bar(out_dir, quick=False, only=None, config=None,
                          paper_only: bool = False, workers: int | None = None,
                          use_cache: bool = True) -> dict[str, Any]:
    """:func:`reproduce` with a tqdm bar on stderr."""
    with percent_bar("reproduce") as progress:
        return reproduce(out_dir, quick, only, config, progress, paper_only, workers,
                         use_cache)

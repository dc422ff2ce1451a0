"""``palpsim reproduce``: run the paper's experiments and write the report.

Writes, into one folder: ``index.html`` and its Markdown twin ``report.md``
(per experiment: figures in the style of the paper and a table of each
metric next to the paper's value with a verdict and a note),
``metrics.json`` (``{"rows": [...], ...}``), ``figures/*.png`` and
``config.toml`` (the resolved configuration, the same for every experiment).
"""

from __future__ import annotations

import html
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from .. import __version__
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


def differences(result) -> str:
    """One generated sentence listing the rows of ``result`` that differ from the paper."""
    bad = [r for r in result.rows if r.verdict == "differs"]
    if not bad:
        return ""
    parts = [f"{r.setting} {r.axis} {r.metric} = {_fmt(r.value)} {r.unit} (paper "
             f"{_fmt(r.paper_value)})" for r in bad]
    return f"{len(bad)} row(s) differ from the paper: " + "; ".join(parts) + "."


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


def _sensitivity_md(result) -> list[str]:
    sens = result.extras.get("sensitivity") or []
    if not sens:
        return []
    labels = list(sens[0]["stable"])
    lines = ["", "Stability against the pressing speed (same parameters, same walls):", "",
             "| press in+out (s) | intended speed (mm/s) | " + " | ".join(labels) + " |",
             "|---|---|" + "---|" * len(labels)]
    for s in sens:
        lines.append(f"| {s['push_duration_s']:g} | {s['press_speed_mm_per_s']:.1f} | "
                     + " | ".join("stable" if s["stable"][k] else "unstable" for k in labels)
                     + " |")
    return lines


def _table_rows(result):
    return [r.to_dict() for r in result.rows]


def write_markdown(path: Path, results, fig_paths, meta) -> None:
    lines = ["# palpsim: reproduction of Takaiwa et al. 2014", "",
             f"palpsim {meta['palpsim_version']}; configuration `config.toml` "
             f"(one parameter set for every experiment); mode: {meta['mode']}; "
             f"run time {meta['elapsed_s']:.1f} s.", ""]
    if meta["mode"] == "quick":
        lines += ["**Quick mode**: shortened runs for a smoke check; the metrics are not "
                  "comparable with the paper.", ""]
    role = roles()
    lines += ["One calibrated parameter set (`palpsim calibrate`): *fitted* experiments "
              "calibrated its free design values, *predicted* ones were not used by the "
              "calibration.", "",
              "| experiment | role | agrees | differs | n/a |", "|---|---|---|---|---|"]
    for res in results:
        v = [r.verdict for r in res.rows]
        lines.append(f"| {res.experiment} | {role[res.experiment]} | {v.count('agrees')} | "
                     f"{v.count('differs')} | {v.count('n/a')} |")
    for res in results:
        exp = registry.get(res.experiment)
        lines += ["", f"## {res.experiment} ({exp.figure}): {exp.title} "
                  f"[{role[res.experiment]}]", ""]
        for p, cap in fig_paths[res.experiment]:
            lines += [f"![{cap}](figures/{p.name})", "", f"*{cap}*", ""]
        lines += ["| setting | axis | metric | value | unit | paper | verdict | note |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in res.rows:
            lines.append(f"| {r.setting} | {r.axis} | {r.metric} | {_fmt(r.value)} | {r.unit} | "
                         f"{_fmt(r.paper_value)} | {r.verdict} | {r.note} |")
        lines += _sensitivity_md(res)
        if any(r.verdict == "differs" for r in res.rows):
            lines += ["", f"**Differs:** {differences(res)}"]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_html(path: Path, results, fig_paths, meta) -> None:
    e = html.escape
    css = ("body{font-family:sans-serif;max-width:1150px;margin:auto;padding:1em}"
           "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;"
           "padding:3px 6px;font-size:13px}.agrees{background:#d9f2d9}.differs{background:"
           "#f8d7d7}.na{background:#eee}img{max-width:100%}figcaption{font-style:italic}")
    h = [f"<!doctype html><html><head><meta charset='utf-8'><title>palpsim reproduce</title>"
         f"<style>{css}</style></head><body>",
         "<h1>palpsim: reproduction of Takaiwa et al. 2014</h1>",
         f"<p>palpsim {e(meta['palpsim_version'])}; configuration "
         f"<a href='config.toml'>config.toml</a> (one parameter set for every experiment); "
         f"mode: {e(meta['mode'])}; run time {meta['elapsed_s']:.1f} s; "
         f"<a href='metrics.json'>metrics.json</a>, <a href='report.md'>report.md</a>.</p>"]
    if meta["mode"] == "quick":
        h.append("<p><b>Quick mode</b>: shortened runs for a smoke check; the metrics are not "
                 "comparable with the paper.</p>")
    role = roles()
    h.append("<p>One calibrated parameter set (<code>palpsim calibrate</code>): <i>fitted</i> "
             "experiments calibrated its free design values, <i>predicted</i> ones were not "
             "used by the calibration.</p>")
    h.append("<table><tr><th>experiment</th><th>role</th><th>agrees</th><th>differs</th>"
             "<th>n/a</th></tr>")
    for res in results:
        v = [r.verdict for r in res.rows]
        h.append(f"<tr><td><a href='#{res.experiment}'>{res.experiment}</a></td>"
                 f"<td>{role[res.experiment]}</td>"
                 f"<td>{v.count('agrees')}</td><td>{v.count('differs')}</td>"
                 f"<td>{v.count('n/a')}</td></tr>")
    h.append("</table>")
    for res in results:
        exp = registry.get(res.experiment)
        h.append(f"<h2 id='{res.experiment}'>{res.experiment} ({e(exp.figure)}): "
                 f"{e(exp.title)} [{role[res.experiment]}]</h2>")
        for p, cap in fig_paths[res.experiment]:
            h.append(f"<figure><img src='figures/{e(p.name)}' alt='{e(cap)}'>"
                     f"<figcaption>{e(cap)}</figcaption></figure>")
        h.append("<table><tr><th>setting</th><th>axis</th><th>metric</th><th>value</th>"
                 "<th>unit</th><th>paper</th><th>verdict</th><th>note</th></tr>")
        for r in res.rows:
            cls = "na" if r.verdict == "n/a" else r.verdict
            h.append(f"<tr><td>{e(r.setting)}</td><td>{e(r.axis)}</td><td>{e(r.metric)}</td>"
                     f"<td>{e(_fmt(r.value))}</td><td>{e(r.unit)}</td>"
                     f"<td>{e(_fmt(r.paper_value))}</td><td class='{cls}'>{r.verdict}</td>"
                     f"<td>{e(r.note)}</td></tr>")
        h.append("</table>")
        sens = res.extras.get("sensitivity") or []
        if sens:
            labels = list(sens[0]["stable"])
            h.append("<p>Stability against the pressing speed (same parameters, same walls):"
                     "</p><table><tr><th>press in+out (s)</th><th>intended speed (mm/s)</th>"
                     + "".join(f"<th>{e(k)}</th>" for k in labels) + "</tr>")
            for s in sens:
                h.append(f"<tr><td>{s['push_duration_s']:g}</td>"
                         f"<td>{s['press_speed_mm_per_s']:.1f}</td>"
                         + "".join(f"<td>{'stable' if s['stable'][k] else 'unstable'}</td>"
                                   for k in labels) + "</tr>")
            h.append("</table>")
        if any(r.verdict == "differs" for r in res.rows):
            h.append(f"<p><b>Differs:</b> {e(differences(res))}</p>")
    h.append("</body></html>")
    path.write_text("\n".join(h) + "\n", encoding="utf-8")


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
    meta = {"palpsim_version": __version__, "mode": "quick" if quick else "full",
            "elapsed_s": time.perf_counter() - t0}
    (out / "config.toml").write_text(dumps_config(cfg), encoding="utf-8")
    doc = {"palpsim_version": __version__, "mode": meta["mode"],
           "experiments": names, "elapsed_s": round(meta["elapsed_s"], 3),
           "roles": {res.experiment: roles()[res.experiment] for res in results},
           "rows": [row for res in results for row in _table_rows(res)],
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
    from tqdm import tqdm

    with tqdm(total=100, desc="reproduce", unit="%", file=sys.stderr,
              bar_format="{l_bar}{bar}| [{elapsed}<{remaining}]") as bar:
        def progress(f):
            bar.n = round(100 * f, 1)
            bar.refresh()

        return reproduce(out_dir, quick, only, config, progress)

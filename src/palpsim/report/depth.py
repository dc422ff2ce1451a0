"""``palpsim depth-press``: the depth press' table, figure and JSON (beyond the paper)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from .._templates import render as render_template
from ..experiments import depth as exp
from ..tissue.depth import MATERIALS


def compare(quick: bool = False, config=None) -> dict[str, Any]:
    """Run the depth press (quick: shorter ramps and holds) and return a JSON-ready doc."""
    t0 = time.perf_counter()
    scn = exp.Scenario(ramp_s=1.0, hold_s=0.5, config=config) if quick else \
        exp.Scenario(config=config)
    res = exp.run(scn)
    bed = res["bed"]
    inc = bed.inclusions[0]
    doc = {"mode": "quick" if quick else "full", "elapsed_s": time.perf_counter() - t0,
           "rows": res["rows"], "weber_fraction": res["weber_fraction"],
           "stiffness_fit": exp.STIFFNESS_FIT,
           "shows_deep_not_light": exp.shows_deep_not_light(res),
           "bed": bed.to_dict(), "level_bounds_mm": [1e3 * b for b in bed.level_bounds_m],
           "inclusion": {"diameter_mm": 2e3 * inc.semi_axes_m[0],
                         "depth_mm": -1e3 * inc.center_m[2], "material": inc.material},
           "materials": [{"name": k, "e5_kpa": v[0] / 1e3, "e20_kpa": v[1] / 1e3,
                          "source": v[2]} for k, v in MATERIALS.items()],
           "sensitivity": [{**r, "contrasts_pct": [100 * c for c in r["contrasts"]]}
                           for r in exp.assumption_sensitivity(scn)],
           "curves": [[{"indentation_mm": (1e3 * p.indentation_m).tolist(),
                        "force_n": p.force_n.tolist()} for p in presses]
                      for presses in res["presses"]]}
    return doc


def figure(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    lo, hi = doc["level_bounds_mm"]
    top = max(max(c["indentation_mm"]) for c in doc["curves"][0]) * 1.05
    for (a, b), name, shade in (((0, lo), "light", 0.96), ((lo, hi), "medium", 0.9),
                                ((hi, top), "deep", 0.84)):
        ax.axvspan(a, b, color=str(shade), zorder=0)
        ax.text((a + b) / 2, 0.98, name, ha="center", va="top",
                transform=ax.get_xaxis_transform())
    for j, (label, style) in enumerate((("over the inclusion", "-"),
                                        ("no inclusion", "--"))):
        for i, c in enumerate(doc["curves"][j]):
            ax.plot(c["indentation_mm"], c["force_n"], style, color=f"C{i}",
                    label=f"press {i + 1}, {label}")
    ax.set_xlabel("indentation (mm, encoder)")
    ax.set_ylabel("force on the finger (N)")
    inc = doc["inclusion"]
    ax.set_title(f"{inc['diameter_mm']:.0f} mm {inc['material']} at {inc['depth_mm']:.0f} mm:"
                 " loading curves, 3-axis closed loop")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 0.93))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(doc: dict, out_dir: str | Path) -> Path:
    """Write ``depth.json``, ``depth_press.png`` and ``report.md`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figure(doc, out / "depth_press.png")
    (out / "depth.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    (out / "report.md").write_text(render_template("palpsim.report", "depth.md.j2", doc=doc),
                                   encoding="utf-8")
    return out / "report.md"

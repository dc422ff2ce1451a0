"""The exam's feedback: the coverage map with the path, truth and markers, and the
scores as Markdown (``palpsim exam``; the trainer's feedback page draws the same)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .._templates import render as render_template
from .scoring import Area, coverage_map


def figure(position_m: np.ndarray, doc: dict, area: Area, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(6, 6))
    cov = coverage_map(np.asarray(position_m)[:, :2], area)
    h = 1e3 * area.half_m
    ax.imshow(cov, origin="lower", extent=(-h, h, -h, h), cmap="Greens", alpha=0.35,
              vmin=0, vmax=1.5)
    p = 1e3 * np.asarray(position_m)
    ax.plot(p[:, 0], p[:, 1], lw=0.6, color="0.3", label="finger path (encoder)")
    for t in doc["scores"]["truth"]:
        ax.add_patch(Circle((1e3 * t["x_m"], 1e3 * t["y_m"]), 1e3 * t["radius_m"], fill=False,
                            color="C3", lw=1.5))
    for m in doc["markers"]:
        ax.plot(1e3 * m["x_m"], 1e3 * m["y_m"], "x", color="C0", ms=9, mew=2)
        if m.get("radius_m"):
            ax.add_patch(Circle((1e3 * m["x_m"], 1e3 * m["y_m"]), 1e3 * m["radius_m"],
                                fill=False, color="C0", ls="--"))
    ax.plot([], [], color="C3", label="lumps (truth)")
    ax.plot([], [], "x", color="C0", label="markers")
    s = doc["scores"]
    ax.set_title(f"{doc['operator']}: {s['detected']}/{s['n_lumps']} found, "
                 f"{s['false_positives']} false, coverage {100 * s['coverage_fraction']:.0f} %")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_aspect("equal")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write(doc: dict, recording, area: Area, out_dir: str | Path) -> Path:
    """``scores.json``, ``exam.png``, ``recording.h5`` and ``report.md`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figure(recording["encoder_position_m"], doc, area, out / "exam.png")
    recording.save(out / "recording.h5")
    (out / "scores.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    (out / "report.md").write_text(render_template("palpsim.exam", "exam.md.j2", doc=doc),
                                   encoding="utf-8")
    return out / "report.md"


def progress_figure(exams: list[dict], path: Path) -> Path:
    """Per trainee, over their exams: the share of lumps found and the coverage. Drawn
    on a :class:`matplotlib.figure.Figure`, not through pyplot's global state: the
    trainer's server draws it in worker threads."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.6))
    a1, a2 = fig.subplots(1, 2)
    for i, name in enumerate(sorted({e["trainee"] for e in exams})):
        mine = [e["scores"] for e in exams if e["trainee"] == name]
        n = range(1, len(mine) + 1)
        found = [s["detected"] / s["n_lumps"] if s.get("n_lumps") else 1.0 for s in mine]
        a1.plot(n, found, "o-", color=f"C{i}", label=name)
        a2.plot(n, [100 * s.get("coverage_fraction", 0.0) for s in mine], "o-", color=f"C{i}")
    a1.set_title("lumps found")
    a1.set_xlabel("exam")
    a1.set_ylabel("found / present")
    a1.set_ylim(-0.05, 1.05)
    a2.set_title("coverage of the search area")
    a2.set_xlabel("exam")
    a2.set_ylabel("coverage (%)")
    a2.set_ylim(0, 105)
    from matplotlib.ticker import MaxNLocator

    most = max((sum(e["trainee"] == t for e in exams) for t in {e["trainee"] for e in exams}),
               default=1)
    for a in (a1, a2):  # whole exams, with room around the first and the last
        if most <= 12:
            a.set_xticks(range(1, most + 1))
        else:
            a.xaxis.set_major_locator(MaxNLocator(integer=True))
        a.set_xlim(0.5, most + 0.5)
    a1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path

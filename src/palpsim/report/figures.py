"""Figures in the style of the paper (matplotlib, Agg; never opens a window)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

AXIS_NAMES = ("x", "y", "z")


def draw_tissue(ax, tissue, n: int = 361) -> None:
    """Draw the lumps' outlines (x-y plane, mm) and soft regions dashed."""
    if tissue is None:
        return
    from ..tissue.geometry import HalfSpace, Sphere

    for i, lump in enumerate(tissue.lumps):
        sh = lump.shape
        if isinstance(sh, Sphere):
            c = np.asarray(sh.center_m, float) * 1e3
            r = sh.radius_m * 1e3
            th = np.linspace(0, 2 * np.pi, n)
            ax.plot(c[0] + r * np.cos(th), c[1] + r * np.sin(th), "k-", lw=1.2,
                    label="lump model" if i == 0 else None)
            for reg in lump.soft_regions:
                a = np.asarray(reg.axis, float)[:2]
                a0 = np.arctan2(a[1], a[0])
                th = np.linspace(a0 - reg.half_angle_rad, a0 + reg.half_angle_rad, 90)
                ax.plot(c[0] + 1.15 * r * np.cos(th), c[1] + 1.15 * r * np.sin(th), "r--",
                        lw=1.2, label="low stiffness")
        elif isinstance(sh, HalfSpace):
            p = np.asarray(sh.point_m, float) * 1e3
            nrm = np.asarray(sh.normal_vector, float)
            if abs(nrm[0]) > 0.5:
                ax.axvline(p[0], color="k", lw=1.2, label="wall")
            else:
                ax.axhline(p[1], color="k", lw=1.2, label="wall")


def _style(ax, xlabel: str | None, ylabel: str, title: str | None = None,
           legend: dict | None = None) -> None:
    """Labels, a light grid and a small legend: the look of every panel."""
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    if legend is not None:
        ax.legend(fontsize=8, **legend)


def _finish(fig, path: str | Path, title: str, dpi: int = 100) -> Path:
    """Suptitle (if any), save, close."""
    if title:
        fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_recording(rec, path: str | Path, tissue=None, title: str = "") -> Path:
    """Time plots of force and position per axis, and the x-y trace with the tissue."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t = rec.time_s
    n = rec.n_axes
    fig = plt.figure(figsize=(11, 6.5), constrained_layout=True)
    gs = fig.add_gridspec(2, 2, width_ratios=(1.6, 1))
    axf = fig.add_subplot(gs[0, 0])
    axp = fig.add_subplot(gs[1, 0], sharex=axf)
    for a in range(n):
        axf.plot(t, rec["generation_force_n"][:, a], label=f"{AXIS_NAMES[a]} axis: fg")
        axf.plot(t, rec["reference_force_n"][:, a], "--", lw=1, label=f"{AXIS_NAMES[a]}: fr")
        axp.plot(t, rec["position_m"][:, a] * 1e3, label=f"{AXIS_NAMES[a]} axis")
    _style(axf, None, "force [N]", legend={"ncol": 2})
    _style(axp, "t [s]", "displacement [mm]", legend={})
    axxy = fig.add_subplot(gs[:, 1])
    if n >= 2:
        draw_tissue(axxy, tissue)
        axxy.plot(rec["position_m"][:, 0] * 1e3, rec["position_m"][:, 1] * 1e3, "b-", lw=1,
                  label="trajectory")
        axxy.set_aspect("equal")
        _style(axxy, "x [mm]", "y [mm]", legend={})
    return _finish(fig, path, title, dpi=110)


# -- the paper's experiment figures (Fig. 7-11) -------------------------------------
def plot_force_time(recs: dict, path: str | Path, title: str = "",
                    channel: str = "measured_force_n", t_range_s=None) -> Path:
    """Fig. 7 / Fig. 8 style: reference and the generation force of each axis over
    time, one panel per setting (``recs``: label -> Recording)."""
    fig, axs = plt.subplots(1, len(recs), figsize=(5.2 * len(recs), 3.6),
                            constrained_layout=True, squeeze=False)
    for ax, (label, rec) in zip(axs[0], recs.items()):
        t = rec.time_s
        m = np.ones(len(t), bool) if t_range_s is None else \
            (t >= t_range_s[0]) & (t <= t_range_s[1])
        ax.plot(t[m], rec["reference_force_n"][m, 0], "k--", lw=1.2, label="reference")
        for a in range(rec.n_axes):
            ax.plot(t[m], rec[channel][m, a], lw=1.0, label=f"{AXIS_NAMES[a]} axis")
        _style(ax, "t [s]", "force [N]", label, legend={})
    return _finish(fig, path, title)


def plot_disturbance(recs: dict, path: str | Path, axis: int = 0, title: str = "",
                     t_range_s=None) -> Path:
    """Fig. 9 style: (a) residual force fg - fd for each Tq, (b) the platform displacement."""
    fig, (af, ap) = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True,
                                 constrained_layout=True)
    for label, rec in recs.items():
        t = rec.time_s
        m = np.ones(len(t), bool) if t_range_s is None else \
            (t >= t_range_s[0]) & (t <= t_range_s[1])
        res = rec["measured_force_n"][m, axis] - rec["force_demand_n"][m, axis]
        af.plot(t[m], res, lw=1.0, label=label)
        ap.plot(t[m], rec["encoder_position_m"][m, axis] * 1e3, lw=1.0, label=label)
    _style(af, None, "residual force fg - fd [N]", "(a) reaction force for moving finger",
           legend={})
    _style(ap, "t [s]", f"{AXIS_NAMES[axis]} displacement [mm]", "(b) displacement of finger")
    return _finish(fig, path, title)


def plot_force_displacement(recs: dict, path: str | Path, offset_m: float = 0.025,
                            wall_m: float | None = None, title: str = "") -> Path:
    """Fig. 10 style: force-sensor force against displacement (x + ``offset_m``, mm)
    per stiffness, with the target lines; a time panel shows any oscillation."""
    fig, (ad, at) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True,
                                 gridspec_kw={"width_ratios": (1.2, 1)})
    for label, rec in recs.items():
        d_mm = (rec["encoder_position_m"][:, 0] + offset_m) * 1e3
        f = rec["force_sensor_n"][:, 0]
        line, = ad.plot(d_mm, f, lw=0.9, label=label)
        if wall_m is not None:
            try:
                k = float(label.split("=")[1].split()[0])  # N/mm
            except (IndexError, ValueError):
                k = None
            if k is not None:
                w = (wall_m + offset_m) * 1e3
                d_end = min(d_mm.max(), w + 1.1 * max(f.max(), 1e-9) / k)  # stay in range
                dd = np.linspace(w, max(w, d_end), 20)
                ad.plot(dd, k * (dd - w), ":", color=line.get_color(), lw=1.2)
        at.plot(rec.time_s, f, lw=0.8, color=line.get_color(), label=label)
    _style(ad, "displacement [mm]", "force [N]", "force vs displacement (dotted: target K)",
           legend={})
    _style(at, "t [s]", "force sensor [N]", "force over time")
    return _finish(fig, path, title)


def plot_trace(rec, path: str | Path, tissue=None, title: str = "",
               channel: str = "encoder_position_m") -> Path:
    """Fig. 11 style: the x-y trajectory (mm) with the lump (and soft arc) drawn."""
    fig, ax = plt.subplots(figsize=(5.2, 5.0), constrained_layout=True)
    draw_tissue(ax, tissue)
    p = rec[channel]
    ax.plot(p[:, 0] * 1e3, p[:, 1] * 1e3, "b-", lw=0.9, label="trajectory")
    ax.set_aspect("equal")
    _style(ax, "x [mm]", "y [mm]", title or None, legend={"loc": "upper right"})
    return _finish(fig, path, "")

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
    axf.set_ylabel("force [N]")
    axf.legend(fontsize=8, ncol=2)
    axf.grid(alpha=0.3)
    axp.set_ylabel("displacement [mm]")
    axp.set_xlabel("t [s]")
    axp.legend(fontsize=8)
    axp.grid(alpha=0.3)
    axxy = fig.add_subplot(gs[:, 1])
    if n >= 2:
        draw_tissue(axxy, tissue)
        axxy.plot(rec["position_m"][:, 0] * 1e3, rec["position_m"][:, 1] * 1e3, "b-", lw=1,
                  label="trajectory")
        axxy.set_aspect("equal")
        axxy.set_xlabel("x [mm]")
        axxy.set_ylabel("y [mm]")
        axxy.legend(fontsize=8)
        axxy.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

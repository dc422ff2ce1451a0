"""Figures of ``palpsim analyze --plots DIR`` (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .stability import SWEEPS


def write_plots(res: dict, out_dir: str | Path) -> list[Path]:
    """Bode plot of fg/fd, the parameter sweeps and the Z-width map; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    bode = res["bode"]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
    a1.semilogx(bode["frequency_hz"], bode["magnitude_db"])
    a1.axhline(-3, ls=":", c="k")
    a1.axvline(res["force_bandwidth_hz"], ls="--", c="r",
               label=f"-3 dB at {res['force_bandwidth_hz']:.1f} Hz")
    a1.set_ylabel("|fg/fd| (dB)")
    a1.legend()
    a2.semilogx(bode["frequency_hz"], bode["phase_deg"])
    a2.set_ylabel("phase (deg)")
    a2.set_xlabel("frequency (Hz)")
    fig.suptitle("force loop (platform held)")
    p = out / "force_bode.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    if "sweeps" in res:
        fig, axs = plt.subplots(2, 3, figsize=(11, 6))
        for ax, (name, rows) in zip(axs.flat, res["sweeps"].items()):
            label, unit, scale = SWEEPS[name]
            x = np.array([r["value"] for r in rows]) * scale
            k = np.array([r["max_stable_stiffness_n_per_m"] for r in rows]) / 1e3
            ax.plot(x, k, "o-")
            ax.set_xlabel(f"{label} ({unit})")
            ax.set_ylabel("max stable K (N/mm)")
            ax.grid(True, alpha=0.3)
        fig.tight_layout()
        p = out / "stiffness_limit_sweeps.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    if "z_width" in res:
        z = res["z_width"]
        b = np.asarray(z["virtual_damping_n_s_per_m"])
        k = np.asarray(z["max_stable_stiffness_n_per_m"]) / 1e3
        fig, ax = plt.subplots(figsize=(6, 4.5))
        ax.fill_between(b, 0, k, alpha=0.3, label="stable")
        ax.plot(b, k, "k-")
        ax.set_xlabel("virtual damping B on the filtered velocity (N s/m)")
        ax.set_ylabel("virtual stiffness K (N/mm)")
        ax.set_title("Z-width (stable region below the curve)")
        ax.legend()
        p = out / "z_width.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths

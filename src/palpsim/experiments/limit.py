"""The stiffness limit of a configuration: on the nonlinear simulator and linearised.

One stability probe and one limit search, used by ``palpsim analyze``, ``palpsim
reproduce``, ``palpsim calibrate``, the Monte Carlo and the trainer's guard:

* **Probe.** The stiffness experiment's press (Fig. 10,
  :class:`palpsim.experiments.stiffness.Scenario`): the fingertip presses into a
  wall of stiffness K and back out, with a firm tap while in contact (friction can
  hold a smoothly pressed platform still, so a smooth ramp alone does not test
  stability); the verdict is :mod:`palpsim.experiments.detector`'s.
* **Nonlinear limit** (:func:`simulated_stiffness_limits`): scan-then-refine.
  Stability need not be monotonic in K, so a grid of K is scanned first (one
  batch-kernel call per K for all configurations) and the limit is the first
  unstable grid point, refined by bisection between it and the stable point below
  it. Every K below the returned limit on the grid was found stable.
* **Linear limit** (:func:`palpsim.analysis.stability.linear_stiffness_limit`,
  in the analysis layer above this one): the sampled-data loop
  (:mod:`palpsim.analysis.models`) linearised at the operating point the probe
  reaches in contact at that stiffness (generation force and piston position of
  the finger-wall equilibrium at the tap), found by a fixed-point iteration
  K -> operating point(K) -> limit. Friction is left out of the linear loop. It is
  not negligible in the simulator: with the 2 mm tap friction raises the limit by
  about a third against the frictionless simulator, while the large tap lowers the
  frictionless limit by about a fifth against a small perturbation; the two partly
  cancel (``palpsim calibrate`` reports the table, ``docs/calibration.md`` discusses it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..params import DeviceConfig
from . import detector
from .stiffness import Scenario, press_operator

K_GRID_N_PER_M = tuple(float(k) for k in np.arange(500.0, 5000.1, 250.0))
"""Stiffness grid (N/m) of the paper's law: 0.5-5 N/mm in 0.25 N/mm steps."""
WIDE_K_GRID_N_PER_M = tuple(float(k) for k in np.arange(500.0, 16000.1, 500.0))
"""Stiffness grid (N/m) of the other rendering methods, which reach lumps as hard as
carcinomas: 0.5-16 N/mm in 0.5 N/mm steps."""
N_REFINE = 5


def default_grid(cfg: DeviceConfig) -> tuple[float, ...]:
    """The grid of the limit search for ``cfg``'s rendering method."""
    return K_GRID_N_PER_M if cfg.rendering.method == "paper" else WIDE_K_GRID_N_PER_M


def _stable_many(cfgs: Sequence[DeviceConfig], ks: Sequence[float], sc: Scenario) -> np.ndarray:
    """Detector verdict of the probe for configuration ``cfgs[j]`` at stiffness ``ks[j]``."""
    from ..simulate.run import SETTLE_S, simulate_batch
    from ..tissue.presets import wall

    op = press_operator(cfgs[0], sc, sc.push_duration_s)
    same = all(k == ks[0] for k in ks)
    kw = ({"tissue": wall(sc.wall_position_m, 0, ks[0])} if same else
          {"tissues": [wall(sc.wall_position_m, 0, k) for k in ks]})
    rec = simulate_batch(list(cfgs), sc.duration_s, op, settle_s=SETTLE_S, seed=sc.seed, **kw)
    x = rec["encoder_position_m"][:, 0]
    f = rec["force_sensor_n"][:, 0]
    x, f = (x[:, None], f[:, None]) if x.ndim == 1 else (x, f)
    dt = float(rec.time_s[1] - rec.time_s[0])
    ok = np.array([v.stable for v in detector.detect_oscillation_many(x, dt)])
    from . import metrics

    slope = np.array([metrics.measured_stiffness_n_per_mm(x[:, j], f[:, j], sc.wall_position_m)
                      for j in range(x.shape[1])])
    return ok, slope


@dataclass(frozen=True)
class SimulatedLimits:
    """Nonlinear stiffness limits (N/m), one per configuration.

    ``limit_n_per_m[j]``: bisected boundary between ``stable_n_per_m[j]`` (stable)
    and ``unstable_n_per_m[j]`` (first unstable); ``inf`` when the whole grid was
    stable, 0 when its first point was already unstable.
    """

    limit_n_per_m: np.ndarray
    stable_n_per_m: np.ndarray
    unstable_n_per_m: np.ndarray
    grid_n_per_m: tuple[float, ...]
    grid_stable: np.ndarray  # (n_grid, n_cfg)
    grid_slope_n_per_mm: np.ndarray  # (n_grid, n_cfg) measured force-displacement slope


def simulated_stiffness_limits(cfgs: Sequence[DeviceConfig], scenario: Scenario | None = None,
                               grid_n_per_m: Sequence[float] | None = None,
                               n_refine: int = N_REFINE,
                               progress: Callable[[float], None] | None = None
                               ) -> SimulatedLimits:
    """Scan-then-refine stiffness limit of each configuration (see the module doc); the
    grid defaults to the one of the first configuration's rendering method
    (:func:`default_grid`)."""
    sc = Scenario() if scenario is None else scenario
    cfgs = list(cfgs)
    if grid_n_per_m is None:
        grid_n_per_m = default_grid(cfgs[0])
    n = len(cfgs)
    grid = tuple(float(k) for k in grid_n_per_m)
    steps = len(grid) + n_refine
    ok = np.zeros((len(grid), n), bool)
    slope = np.zeros((len(grid), n))
    for i, k in enumerate(grid):
        ok[i], slope[i] = _stable_many(cfgs, [k] * n, sc)
        if progress is not None:
            progress((i + 1) / steps)
    first_bad = np.array([int(np.argmax(~ok[:, j])) if (~ok[:, j]).any() else -1
                          for j in range(n)])
    lo = np.array([0.0 if i <= 0 else grid[i - 1] for i in first_bad])
    hi = np.array([np.inf if i < 0 else grid[i] for i in first_bad])
    todo = np.nonzero(first_bad > 0)[0]
    for r in range(n_refine):
        if len(todo):
            # brackets start on grid points, so midpoints are shared by many
            # configurations: one batch (one shared wall) per distinct midpoint
            mid = 0.5 * (lo[todo] + hi[todo])
            st = np.zeros(len(todo), bool)
            for k in np.unique(mid):
                sel = np.nonzero(mid == k)[0]
                st[sel], _ = _stable_many([cfgs[todo[i]] for i in sel], [float(k)] * len(sel),
                                          sc)
            lo[todo] = np.where(st, mid, lo[todo])
            hi[todo] = np.where(st, hi[todo], mid)
        if progress is not None:
            progress((len(grid) + r + 1) / steps)
    lim = np.where(first_bad < 0, np.inf, np.where(first_bad == 0, 0.0, 0.5 * (lo + hi)))
    return SimulatedLimits(lim, lo, hi, grid, ok, slope)


def simulated_stiffness_limit(cfg: DeviceConfig, scenario: Scenario | None = None,
                              progress=None) -> SimulatedLimits:
    """:func:`simulated_stiffness_limits` of one configuration."""
    return simulated_stiffness_limits([cfg], scenario, progress=progress)

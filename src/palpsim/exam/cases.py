"""Exam cases: a seeded generator from literature distributions, and the validation that
keeps every valid case from faulting the haptic loop.

Lumps are circles in the x-y plane (the paper's 2-axis device). Diameters span the
range over which clinical breast examination finds lumps, about 5 to 30 mm (its
sensitivity rises with size: Barton, Harris & Fletcher 1999, JAMA 282:1270); within a
difficulty's range they are drawn log-uniformly (assumed: no published distribution
fits a 50 mm workspace). Stiffness: suspicious (carcinoma-like) lumps are rendered
near the device's stable maximum, benign (fibroadenoma-like) ones softer: the order of
Krouskop et al. 1998 (carcinoma several times stiffer than fibroglandular tissue and
fibroadenoma) compressed into what the device renders stably (at most the stiffness
guard; the paper: 2 N/mm). Every range is in :data:`DIFFICULTIES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import ParameterError
from ..tissue import Lump, Tissue
from ..tissue.geometry import Sphere

EDGE_GAP_M = 5e-3
"""A lump's edge stays at least this far inside the supervisor's soft limit: the lump
pushes the platform outward, and a finger pressed between a lump and the stroke limit
drove it past the limit (issue 17: edges within 3 mm of the 23 mm limit faulted)."""
START_CLEARANCE_M = 3e-3
"""The loop's start (restart) point keeps this clearance from every lump's edge."""
MIN_SEPARATION_M = 4e-3
"""Edges of two lumps of one case keep at least this distance (the finger fits between)."""

DIFFICULTIES = {
    # name: (diameter range m, n lumps range, Kn range suspicious, Kn range benign, p suspicious)
    "easy": ((0.015, 0.025), (1, 1), (1600.0, 2000.0), (1000.0, 1400.0), 0.7),
    "medium": ((0.010, 0.020), (0, 2), (1200.0, 2000.0), (600.0, 1000.0), 0.5),
    "hard": ((0.005, 0.012), (0, 3), (1000.0, 1600.0), (300.0, 700.0), 0.4),
}


@dataclass(frozen=True)
class Workspace:
    """Where lumps of a case may lie: the supervisor's soft limit (m) and the loop's
    start point (m, x-y)."""

    soft_limit_m: float = 0.023
    start_m: tuple[float, float] = (0.0, -0.018)

    @property
    def lump_limit_m(self) -> float:
        return self.soft_limit_m - EDGE_GAP_M


def validate_case(tissue: Tissue, ws: Workspace) -> None:
    """Raise ParameterError unless every lump keeps inside ``ws`` (see the constants): no
    lump covers the start point; a round lump's edge keeps its gap to the soft limit."""
    lim = ws.lump_limit_m + 1e-9  # an edge exactly at the limit (mm input, float sums)
    sx, sy = ws.start_m
    for i, lump in enumerate(tissue.lumps):
        sh = lump.shape
        name = lump.name or f"lumps[{i}]"
        if sh.signed_distance_m((sx, sy, 0.0)) < START_CLEARANCE_M:
            raise ParameterError(
                f"{name}: covers or touches the loop's start point ({sx * 1e3:g}, "
                f"{sy * 1e3:g}) mm (clearance {START_CLEARANCE_M * 1e3:g} mm): a restart "
                "would begin inside it")
        if not hasattr(sh, "radius_m"):  # walls and meshes: the start point only
            continue
        lo, hi = _bounds(sh)
        if hi[0] > lim or hi[1] > lim or lo[0] < -lim or lo[1] < -lim:
            raise ParameterError(
                f"{name}: its edge must stay {EDGE_GAP_M * 1e3:g} mm inside the stroke's soft "
                f"limit (|x|, |y| <= {lim * 1e3:g} mm for the edge; it reaches "
                f"{1e3 * max(abs(lo[0]), abs(lo[1]), hi[0], hi[1]):.1f} mm)")


def _bounds(sh) -> tuple[np.ndarray, np.ndarray]:
    r = float(sh.radius_m)
    if hasattr(sh, "center_m"):
        c = np.asarray(sh.center_m, float)[:2]
        return c - r, c + r
    a, b = np.asarray(sh.start_m, float)[:2], np.asarray(sh.end_m, float)[:2]
    return np.minimum(a, b) - r, np.maximum(a, b) + r


def generate_case(seed: int, difficulty: str = "medium", ws: Workspace | None = None,
                  stiffness_limit_n_per_m: float | None = None) -> Tissue:
    """A seeded case of ``difficulty`` (``easy``, ``medium``, ``hard``), valid for ``ws``.

    ``stiffness_limit_n_per_m`` caps every Kn (the trainer's guard); default: the ranges
    as tabled (at most the paper's 2 N/mm)."""
    if difficulty not in DIFFICULTIES:
        raise ParameterError(f"difficulty: one of {', '.join(DIFFICULTIES)}, got "
                             f"{difficulty!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"seed: an integer >= 0, got {seed!r}")
    ws = ws or Workspace()
    (dmin, dmax), (nmin, nmax), k_sus, k_ben, p_sus = DIFFICULTIES[difficulty]
    rng = np.random.default_rng(seed)
    n = int(rng.integers(nmin, nmax + 1))
    lumps: list[Lump] = []
    for _ in range(n):
        for _attempt in range(200):
            d = math.exp(rng.uniform(math.log(dmin), math.log(dmax)))
            r = d / 2
            lim = ws.lump_limit_m - r
            c = rng.uniform(-lim, lim, size=2)
            if math.hypot(c[0] - ws.start_m[0], c[1] - ws.start_m[1]) < r + START_CLEARANCE_M:
                continue
            if any(math.hypot(c[0] - o.shape.center_m[0], c[1] - o.shape.center_m[1])
                   < r + o.shape.radius_m + MIN_SEPARATION_M for o in lumps):
                continue
            suspicious = bool(rng.random() < p_sus)
            k = float(rng.uniform(*(k_sus if suspicious else k_ben)))
            if stiffness_limit_n_per_m is not None:
                k = min(k, 0.95 * float(stiffness_limit_n_per_m))
            lumps.append(Lump(Sphere((round(float(c[0]), 4), round(float(c[1]), 4)),
                                     round(r, 4)), round(k, 0),
                              name=f"{'suspicious' if suspicious else 'benign'} "
                                   f"{len(lumps) + 1}"))
            break
    t = Tissue(lumps=tuple(lumps), description=f"generated: {difficulty}, seed {seed}, "
                                                f"{len(lumps)} lump(s)")
    validate_case(t, ws)
    return t


def generate_set(name: str, seed: int, n: int, difficulty: str,
                 ws: Workspace | None = None) -> dict[str, Tissue]:
    """A named set of ``n`` cases (``{name}-{i:02d}`` -> case), seeds ``seed + i``."""
    if not (isinstance(n, int) and 1 <= n <= 200):
        raise ParameterError(f"n: 1..200 cases, got {n!r}")
    return {f"{name}-{i + 1:02d}": generate_case(seed + i, difficulty, ws) for i in range(n)}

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

With depth (the 3-axis device, ``generate_case(..., depth=True)``) the same draws place
inclusions in the layered breast bed (:func:`palpsim.tissue.depth.breast_bed`): a
suspicious lump is a carcinoma, a benign one a fibroadenoma (the materials' moduli,
Krouskop et al. 1998), its centre at a depth under the skin drawn uniformly from the
difficulty's range in :data:`DEPTHS_M` (assumed: shallow for easy, down towards the
chest wall for hard, so that the three pressing levels of clinical breast
examination, Saslow et al. 2004, matter), the whole inclusion below the skin and
above the chest wall by :data:`BED_MARGIN_M`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import ParameterError
from ..tissue import Lump, Tissue
from ..tissue.depth import Inclusion, breast_bed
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

DEPTHS_M = {"easy": (0.008, 0.012), "medium": (0.010, 0.020), "hard": (0.015, 0.025)}
"""Depth range of an inclusion's centre under the skin (m), per difficulty (assumed)."""
BED_MARGIN_M = 2e-3
"""An inclusion keeps this far below the skin and above the chest wall."""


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
    bed = getattr(tissue, "bed", None)
    for i, inc in enumerate(bed.inclusions if bed is not None else ()):
        _validate_inclusion(inc, i, bed, ws, lim)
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


def _validate_inclusion(inc, i: int, bed, ws: Workspace, lim: float) -> None:
    """An inclusion seen from above is an ellipse (its x and y semi-axes): its edge keeps
    the gap to the soft limit, it keeps clear of the start point, and it lies in the bed."""
    name = inc.name or f"bed.inclusions[{i}]"
    (cx, cy, cz), (ax, ay, az) = inc.center_m, inc.semi_axes_m
    reach = max(abs(cx) + ax, abs(cy) + ay)
    if reach > lim:
        raise ParameterError(
            f"{name}: its edge must stay {EDGE_GAP_M * 1e3:g} mm inside the stroke's soft "
            f"limit (|x|, |y| <= {lim * 1e3:g} mm for the edge; it reaches "
            f"{reach * 1e3:.1f} mm)")
    sx, sy = ws.start_m
    if math.hypot(sx - cx, sy - cy) < max(ax, ay) + START_CLEARANCE_M:
        raise ParameterError(
            f"{name}: covers or touches the loop's start point ({sx * 1e3:g}, {sy * 1e3:g}) "
            f"mm (clearance {START_CLEARANCE_M * 1e3:g} mm): a restart would begin over it")
    top = bed.surface_z_m - (cz + az)
    bottom = bed.surface_z_m - bed.thickness_m
    if top < BED_MARGIN_M - 1e-9 or (cz - az) - bottom < BED_MARGIN_M - 1e-9:
        raise ParameterError(
            f"{name}: must lie {BED_MARGIN_M * 1e3:g} mm below the skin and above the "
            f"chest wall (its top is {top * 1e3:.1f} mm under the skin, its bottom "
            f"{((cz - az) - bottom) * 1e3:.1f} mm above the chest wall)")


def _bounds(sh) -> tuple[np.ndarray, np.ndarray]:
    r = float(sh.radius_m)
    if hasattr(sh, "center_m"):
        c = np.asarray(sh.center_m, float)[:2]
        return c - r, c + r
    a, b = np.asarray(sh.start_m, float)[:2], np.asarray(sh.end_m, float)[:2]
    return np.minimum(a, b) - r, np.maximum(a, b) + r


def generate_case(seed: int, difficulty: str = "medium", ws: Workspace | None = None,
                  stiffness_limit_n_per_m: float | None = None, depth: bool = False) -> Tissue:
    """A seeded case of ``difficulty`` (``easy``, ``medium``, ``hard``), valid for ``ws``.

    ``stiffness_limit_n_per_m`` caps every Kn (the trainer's guard); default: the ranges
    as tabled (at most the paper's 2 N/mm). ``depth``: the lumps become inclusions of
    the layered breast bed at depths of :data:`DEPTHS_M` (the 3-axis device)."""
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
    if depth:
        t = _with_depth(lumps, difficulty, rng, f"generated with depth: {difficulty}, seed "
                                                f"{seed}, {len(lumps)} inclusion(s)",
                        stiffness_limit_n_per_m)
    else:
        t = Tissue(lumps=tuple(lumps), description=f"generated: {difficulty}, seed {seed}, "
                                                    f"{len(lumps)} lump(s)")
    validate_case(t, ws)
    return t


def _with_depth(lumps: list[Lump], difficulty: str, rng, description: str,
                stiffness_limit_n_per_m: float | None) -> Tissue:
    """The drawn lumps as inclusions of the breast bed (same x, y, radius and kind).

    With ``stiffness_limit_n_per_m`` (the trainer's guard, which checks the bed's normal
    stiffness at a 20 mm press) an inclusion too stiff where it was drawn moves down in
    1 mm steps until the bed keeps within 95 % of the limit (a large shallow carcinoma
    is stiffer under the finger than the device renders stably); at the chest wall the
    case goes to the validation as it is, which refuses it by name."""
    from ..tissue.model import BED_GUARD_DEPTH_M

    bed = breast_bed()
    lo, hi = DEPTHS_M[difficulty]
    incl: list[Inclusion] = []
    for lump in lumps:
        (x, y), r = lump.shape.center_m[:2], lump.shape.radius_m
        d_min = max(lo, r + BED_MARGIN_M)
        d_bottom = bed.thickness_m - r - BED_MARGIN_M
        d_max = max(d_min, min(hi, d_bottom))
        d = round(float(rng.uniform(d_min, d_max)), 4)
        material = "carcinoma" if lump.name.startswith("suspicious") else "fibroadenoma"
        while True:
            inc = Inclusion((x, y, bed.surface_z_m - d), (r, r, r), material, name=lump.name)
            if stiffness_limit_n_per_m is None or d + 1e-3 > d_bottom + 1e-9 or \
                    breast_bed((*incl, inc)).normal_stiffness_n_per_m(BED_GUARD_DEPTH_M) \
                    <= 0.95 * float(stiffness_limit_n_per_m):
                break
            d = round(d + 1e-3, 4)
        incl.append(inc)
    return Tissue(bed=breast_bed(tuple(incl)), description=description)


def generate_set(name: str, seed: int, n: int, difficulty: str,
                 ws: Workspace | None = None, *, depth: bool = False,
                 stiffness_limit_n_per_m: float | None = None) -> dict[str, Tissue]:
    """A named set of ``n`` cases (``{name}-{i:02d}`` -> case), seeds ``seed + i``
    (``depth`` and ``stiffness_limit_n_per_m`` as in :func:`generate_case`)."""
    if not (isinstance(n, int) and 1 <= n <= 200):
        raise ParameterError(f"n: 1..200 cases, got {n!r}")
    return {f"{name}-{i + 1:02d}": generate_case(seed + i, difficulty, ws,
                                                 stiffness_limit_n_per_m, depth=depth)
            for i in range(n)}

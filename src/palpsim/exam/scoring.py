"""Scores of one palpation exam, from the finger's trajectory, the trainee's markers and
the truth. Pure: no clock, no I/O; the trainer's feedback page, ``palpsim exam`` and
the offline check of a recording call the same :func:`score_exam`.

Definitions (docs/exam.md):

- **Matching.** Markers are assigned to lumps by the optimal assignment of their
  centre distances (Hungarian algorithm, ``scipy.optimize.linear_sum_assignment``); a
  pair counts only if the marker lies within the lump's radius plus
  ``MATCH_MARGIN_M`` of its centre. Lumps without a marker are missed, markers without
  a lump are false positives.
- **Localisation / size error.** Mean centre distance (mm) from the marker (where the
  trainee aimed) to the lump's centre, and mean absolute *diameter* error (mm, the size
  a trainee enters and a clinician reports) over the matched pairs (size only where the
  marker has a size).
- **Coverage.** The search area is cut into ``COVERAGE_CELL_M`` cells; a cell is
  covered when the fingertip's pad (radius ``FINGER_PAD_RADIUS_M``) passed over its
  centre. With 3 axes the coverage is also given per pressing level.
- **Vertical-strip adherence.** The clinical breast examination's vertical strip
  pattern (Saslow et al. 2004): up and down strips, side by side, overlapping. The
  path is cut at its vertical turning points into strips; ``vertical_fraction`` is
  the share of the path's length travelled vertically (L1), ``strip_order`` the share
  of successive strips that step sideways in the search's direction by at least 1 mm
  and by no more than the pad's width (so that they overlap); the adherence is their
  product.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..params import ParameterError

MATCH_MARGIN_M = 5e-3
"""A marker matches a lump when it lies within the lump's radius plus this (m)."""
FINGER_PAD_RADIUS_M = 5e-3
"""Radius of the fingertip pad that covers the skin under it (m)."""
COVERAGE_CELL_M = 1e-3
"""Side of a coverage cell (m)."""
CONTACT_FORCE_N = 0.3
"""Felt force above which a tick counts as in contact with a lump (force profile)."""


@dataclass(frozen=True)
class Marker:
    """A suspected lump: centre (m), estimated radius (m, None: not given) and
    hardness (``"soft"``, ``"firm"``, ``"hard"`` or None)."""

    x_m: float
    y_m: float
    radius_m: float | None = None
    hardness: str | None = None

    def __post_init__(self) -> None:
        for k in ("x_m", "y_m"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"marker.{k}: expected a finite number, got {v!r}")
        r = self.radius_m
        if r is not None and (isinstance(r, bool) or not isinstance(r, (int, float))
                              or not math.isfinite(r) or not 0.0 < r <= 0.05):
            raise ParameterError(f"marker.radius_m: expected 0 < r <= 0.05 m or none, got {r!r}")
        if self.hardness not in (None, "soft", "firm", "hard"):
            raise ParameterError(f"marker.hardness: one of soft, firm, hard or none, got "
                                 f"{self.hardness!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Area:
    """The square search area |x|, |y| <= half_m (m) around (0, 0)."""

    half_m: float

    def grid(self, cell_m: float = COVERAGE_CELL_M) -> tuple[np.ndarray, np.ndarray]:
        n = max(1, int(round(2 * self.half_m / cell_m)))
        c = -self.half_m + (np.arange(n) + 0.5) * (2 * self.half_m / n)
        return np.meshgrid(c, c, indexing="xy")


def truth_of(tissue) -> list[tuple[float, float, float, str]]:
    """(x, y, radius, name) of each round lump of a :class:`palpsim.tissue.Tissue`, then
    of each inclusion of its bed (seen from above: the x semi-axis as the radius)."""
    out = []
    for i, lump in enumerate(tissue.lumps):
        sh = lump.shape
        if not hasattr(sh, "radius_m"):
            raise ParameterError(f"lumps[{i}]: only round lumps (sphere, capsule) are "
                                 f"scored, got {sh.name}")
        c = (np.asarray(sh.center_m, float) if hasattr(sh, "center_m") else
             (np.asarray(sh.start_m, float) + np.asarray(sh.end_m, float)) / 2)
        out.append((float(c[0]), float(c[1]), float(sh.radius_m), lump.name or f"lump {i}"))
    bed = getattr(tissue, "bed", None)
    for i, inc in enumerate(bed.inclusions if bed is not None else ()):
        out.append((float(inc.center_m[0]), float(inc.center_m[1]), float(inc.semi_axes_m[0]),
                    inc.name or f"inclusion {i}"))
    return out


def match(markers: Sequence[Marker], truth: Sequence[tuple]) -> list[tuple[int, int, float]]:
    """(marker index, lump index, distance m) of the optimal assignment within reach."""
    if not markers or not truth:
        return []
    d = np.array([[math.hypot(m.x_m - t[0], m.y_m - t[1]) for t in truth] for m in markers])
    reach = np.array([t[2] + MATCH_MARGIN_M for t in truth])[None, :]
    cost = np.where(d <= reach, d, 1e3 + d)  # out of reach: assigned only if unavoidable
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j), float(d[i, j])) for i, j in zip(rows, cols, strict=True)
            if d[i, j] <= reach[0, j]]


def coverage_map(xy_m: np.ndarray, area: Area, cell_m: float = COVERAGE_CELL_M,
                 pad_m: float = FINGER_PAD_RADIUS_M) -> np.ndarray:
    """Boolean (n, n) map of the cells the pad passed over (rows: y, columns: x)."""
    gx, gy = area.grid(cell_m)
    covered = np.zeros(gx.shape, bool)
    if len(xy_m) == 0:
        return covered
    pts = _resample(np.asarray(xy_m, float), cell_m / 2)
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    d, _ = tree.query(np.column_stack([gx.ravel(), gy.ravel()]), distance_upper_bound=pad_m)
    covered.ravel()[:] = np.isfinite(d)
    return covered


def _resample(xy: np.ndarray, step_m: float) -> np.ndarray:
    """The path with points at most ``step_m`` apart (a fast stroke between two ticks
    still covers what it crossed)."""
    seg = np.diff(xy, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step_m).astype(int))
    parts = [xy[:1]]
    for p0, s, k in zip(xy[:-1], seg, n, strict=True):
        parts.append(p0 + s * (np.arange(1, k + 1)[:, None] / k))
    return np.concatenate(parts)


def _decimate(xy: np.ndarray, step_m: float) -> np.ndarray:
    """The path's points at least ``step_m`` apart (sensor jitter is not motion)."""
    keep = [xy[0]]
    for p in xy[1:]:
        if math.hypot(p[0] - keep[-1][0], p[1] - keep[-1][1]) >= step_m:
            keep.append(p)
    return np.array(keep)


def strip_pattern(xy_m: np.ndarray, pad_m: float = FINGER_PAD_RADIUS_M,
                  min_strip_m: float = 5e-3, step_m: float = 1e-3) -> dict[str, float]:
    """Vertical-strip adherence of a path (see the module doc); the path is taken at
    points ``step_m`` apart."""
    xy = np.asarray(xy_m, float)
    xy = _decimate(xy, step_m) if len(xy) else xy
    if len(xy) < 3:
        return {"vertical_fraction": 0.0, "strip_order": 0.0, "strip_adherence": 0.0,
                "n_strips": 0}
    d = np.diff(xy, axis=0)
    total = float(np.sum(np.abs(d)))
    vertical = float(np.sum(np.abs(d[:, 1]))) / total if total > 0 else 0.0
    # strips: runs of one vertical direction (a pause keeps the direction), each at
    # least min_strip_m long; a strip's place is its mean x
    sgn = np.sign(d[:, 1])
    for i in range(1, len(sgn)):
        if sgn[i] == 0:
            sgn[i] = sgn[i - 1]
    bounds = [0, *(np.flatnonzero(np.diff(sgn) != 0) + 1).tolist(), len(sgn)]
    strips = [float(np.mean(xy[a:b + 1, 0])) for a, b in zip(bounds[:-1], bounds[1:],
                                                              strict=True)
              if np.sum(np.abs(d[a:b, 1])) >= min_strip_m]
    steps = np.diff(strips)
    if len(steps) == 0:
        order = 0.0
    else:
        direction = np.sign(np.sum(steps)) or 1.0
        # each strip steps sideways in the search's direction (by at least step_m: going
        # up and down one line is not a strip pattern) and overlaps the last
        ok = (steps * direction >= step_m) & (np.abs(steps) <= 2 * pad_m)
        order = float(np.mean(ok))
    return {"vertical_fraction": vertical, "strip_order": order,
            "strip_adherence": vertical * order, "n_strips": len(strips)}


def score_exam(time_s: np.ndarray, position_m: np.ndarray, felt_force_n: np.ndarray,
               markers: Sequence[Marker], tissue, area: Area,
               levels: np.ndarray | None = None) -> dict:
    """Every score of one exam (JSON-ready).

    Parameters
    ----------
    time_s : (n,) tick times of the exam (s)
    position_m : (n, 2 or 3) the finger's (platform's) position (m)
    felt_force_n : (n, 2 or 3) the force on the finger (N): for the force profile
    markers : the trainee's markers
    tissue : the case (its round lumps are the truth)
    area : the search area
    levels : (n,) pressing level per tick ("light", "medium", "deep"; 3 axes) or None
    """
    t = np.asarray(time_s, float)
    pos = np.asarray(position_m, float)
    f = np.linalg.norm(np.asarray(felt_force_n, float), axis=1) if len(t) else np.zeros(0)
    truth = truth_of(tissue)
    pairs = match(markers, truth)
    hit = {j for _, j, _ in pairs}
    used = {i for i, _, _ in pairs}
    diameters = [2.0 * abs(markers[i].radius_m - truth[j][2]) for i, j, _ in pairs
                 if markers[i].radius_m is not None]
    cov = coverage_map(pos[:, :2], area)
    by_level = {}
    if levels is not None:
        lv = np.asarray(levels)
        for name in ("light", "medium", "deep"):
            sel = lv == name
            by_level[name] = float(coverage_map(pos[sel, :2], area).mean()) if sel.any() else 0.0
    pattern = strip_pattern(pos[:, :2])
    contact = f > CONTACT_FORCE_N
    dt = np.diff(t, append=t[-1] if len(t) else 0.0)
    return {
        "detected": len(hit), "missed": len(truth) - len(hit),
        "false_positives": len(markers) - len(used), "n_lumps": len(truth),
        "n_markers": len(markers),
        "localisation_error_mm": (1e3 * float(np.mean([p[2] for p in pairs]))
                                  if pairs else None),
        "diameter_error_mm": 1e3 * float(np.mean(diameters)) if diameters else None,
        "coverage_fraction": float(cov.mean()), "coverage_by_level": by_level,
        **pattern,
        "duration_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        "force": {"max_n": float(f.max()) if len(f) else 0.0,
                  "mean_in_contact_n": float(f[contact].mean()) if contact.any() else 0.0,
                  "contact_time_s": float(np.sum(dt[contact]))},
        "matches": [{"marker": i, "lump": truth[j][3], "lump_index": j,
                     "distance_mm": 1e3 * dist} for i, j, dist in pairs],
        "truth": [{"x_m": x, "y_m": y, "radius_m": r, "name": n} for x, y, r, n in truth],
    }

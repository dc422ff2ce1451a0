"""Simulated trainees: a scripted search on the simulated device, a detection model from
the felt force, and the exam's scores (``palpsim exam``).

Search patterns over the square search area (the finger's intended path, at a constant
speed, ``spacing_m`` between passes):

- ``raster``: horizontal lines, back and forth, bottom to top;
- ``strip``: vertical strips, up and down, left to right (the clinical pattern);
- ``spiral``: an Archimedean spiral from the edge to the centre.

Detection model: the trainee feels the force at the fingertip (the force sensor between
finger and platform, ``force_sensor_n``, negated: the device's output with its lag,
friction and inertia, not the controller's reference). A tick is a contact when that
force exceeds ``detection_force_n`` (0.5 N, assumed: near the largest free-space force
of the scripted searches, 0.61 N at 20 mm/s at the turns) while the finger hardly moves
along it (``held_speed_m_per_s``: a lump holds the finger, which slides round it; a
finger snapping free of a lump moves fast along the force; docs/exam.md).

Contact points (the platform's position, which rests on the lump's surface) closer than
``link_m`` form one find; a find of at least ``min_contact_s`` becomes a marker. A round
lump pushes the finger straight out from its centre, so the marker's centre lies behind
the contact points against the felt force, at the distance that makes them agree
(:func:`_fit`), and its radius is the contact points' distance from there; finds whose
centres agree (two arcs of one lump) are merged. The simulated trainee does not
estimate hardness (its markers have none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import DeviceConfig, ParameterError
from .scoring import Area, Marker, score_exam

OPERATORS = ("raster", "strip", "spiral")


@dataclass(frozen=True)
class Search:
    """A scripted search: ``pattern``, pass spacing (m), speed (m/s), area half side (m)."""

    pattern: str = "strip"
    spacing_m: float = 0.008
    speed_m_per_s: float = 0.02
    half_m: float = 0.019
    start_m: tuple[float, float] = (0.0, -0.018)

    def __post_init__(self) -> None:
        if self.pattern not in OPERATORS:
            raise ParameterError(f"operator: one of {', '.join(OPERATORS)}, got "
                                 f"{self.pattern!r}")
        for k, lo, hi in (("spacing_m", 1e-3, 0.02), ("speed_m_per_s", 1e-3, 0.1),
                          ("half_m", 5e-3, 0.021)):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise ParameterError(f"{k}: {lo:g}..{hi:g}, got {v!r}")

    def waypoints(self) -> np.ndarray:
        """The intended path's corners (m), from the start point."""
        h, s = self.half_m, self.spacing_m
        lines = np.arange(-h, h + 1e-9, s)
        pts = []
        if self.pattern == "raster":
            for i, y in enumerate(lines):
                xs = (-h, h) if i % 2 == 0 else (h, -h)
                pts += [(xs[0], y), (xs[1], y)]
        elif self.pattern == "strip":
            for i, x in enumerate(lines):
                ys = (-h, h) if i % 2 == 0 else (h, -h)
                pts += [(x, ys[0]), (x, ys[1])]
        else:
            turns = h / s
            th = np.linspace(0.0, 2 * math.pi * turns, int(200 * turns) + 2)
            r = h * (1.0 - th / th[-1])
            pts = list(zip(r * np.cos(th - math.pi / 2), r * np.sin(th - math.pi / 2),
                           strict=True))
        return np.array([self.start_m, *pts], float)

    def path(self) -> tuple[np.ndarray, float]:
        """``(waypoints, duration_s)``: the path at constant speed."""
        w = self.waypoints()
        length = float(np.sum(np.hypot(*np.diff(w, axis=0).T)))
        return w, length / self.speed_m_per_s

    def behaviour(self):
        """The operator (``palpsim.operator.FollowPath``) following the path."""
        from ..operator import FollowPath

        w, _ = self.path()
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(w, axis=0).T))])
        v = self.speed_m_per_s

        def path(t):
            d = np.clip(np.asarray(t, float) * v, 0.0, s[-1])
            return np.column_stack([np.interp(d, s, w[:, 0]), np.interp(d, s, w[:, 1])])

        return FollowPath(path=path)


@dataclass(frozen=True)
class Detector:
    """The simulated trainee's detection model (see the module doc)."""

    detection_force_n: float = 0.5
    held_speed_m_per_s: float = 0.008
    merge_m: float = 3e-3
    link_m: float = 2e-3
    min_contact_s: float = 0.1

    def markers(self, time_s, position_m, felt_force_n) -> list[Marker]:
        t = np.asarray(time_s, float)
        p = np.asarray(position_m, float)[:, :2]
        f = np.asarray(felt_force_n, float)[:, :2]
        fn = np.linalg.norm(f, axis=1)
        # a lump holds the finger: little motion along the force (the finger slides round
        # it); a finger snapping free of a lump moves fast along the force
        v = np.gradient(p, t, axis=0) if len(t) > 1 else np.zeros_like(p)
        along = np.abs(np.sum(v * f, axis=1)) / np.maximum(fn, 1e-12)
        on = np.flatnonzero((fn > self.detection_force_n) & (along < self.held_speed_m_per_s))
        if len(on) == 0:
            return []
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
        finds = [on[idx] for idx in _clusters(p[on], self.link_m)
                 if len(idx) >= 3 and len(idx) * dt >= self.min_contact_s]
        fits = [_fit(p[sel], f[sel] / fn[sel, None]) for sel in finds]
        # arcs of one lump touched apart (the finger slid round it) are one find: two
        # finds merge when their centres agree (within merge_m, and half the smaller radius)
        merged = True
        while merged:
            merged = False
            for i in range(len(finds)):
                for j in range(i + 1, len(finds)):
                    (ci, ri), (cj, rj) = fits[i], fits[j]
                    if math.hypot(*(ci - cj)) < min(self.merge_m, 0.5 * min(ri, rj)):
                        finds[i] = np.concatenate([finds[i], finds.pop(j)])
                        fits.pop(j)
                        sel = finds[i]
                        fits[i] = _fit(p[sel], f[sel] / fn[sel, None])
                        merged = True
                        break
                if merged:
                    break
        return [Marker(float(c[0]), float(c[1]), float(min(r, 0.05))) for c, r in fits]


def _fit(pts: np.ndarray, out_dir: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and radius (m) of the lump behind contact points ``pts`` whose felt force
    points along ``out_dir`` (unit vectors). A round lump pushes straight out from its
    centre, so each point predicts the centre a distance rho behind it against the
    force; rho is the one that makes the predictions agree best (least squares, in
    closed form; within 2-20 mm, which also holds it on a nearly straight arc), the
    centre their mean, the radius the 95th percentile of the points' distances from it
    (the least pressed points lie nearest the surface)."""
    dp = pts - pts.mean(axis=0)
    dn = out_dir - out_dir.mean(axis=0)
    den = float(np.sum(dn * dn))
    rho = float(np.sum(dp * dn)) / den if den > 1e-12 else 5e-3
    rho = min(max(rho, 2e-3), 2e-2)
    c = np.mean(pts - rho * out_dir, axis=0)
    return c, float(np.percentile(np.hypot(*(pts - c).T), 95))


def _clusters(pts: np.ndarray, link_m: float) -> list[np.ndarray]:
    """Single-linkage groups of ``pts`` within ``link_m`` (index arrays)."""
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(pts).query_pairs(link_m, output_type="ndarray")
    from scipy.sparse import coo_matrix

    n = len(pts)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) \
        if len(pairs) else coo_matrix((n, n))
    _, labels = connected_components(g, directed=False)
    return [np.flatnonzero(labels == k) for k in np.unique(labels)]


def run_exam(cfg: DeviceConfig, tissue, search: Search,
             detector: Detector | None = None, seed: int | None = None) -> dict:
    """Run the scripted search on the simulated device over ``tissue``; the scores, the
    markers and the recording (JSON-ready except ``recording``)."""
    from ..simulate.run import simulate

    det = detector or Detector()
    _, duration = search.path()
    rec = simulate(cfg, duration + 0.5, search.behaviour(), tissue, seed=seed,
                   settle_s=0.0)
    t = rec.time_s
    pos, felt = rec["encoder_position_m"], -rec["force_sensor_n"]
    marks = det.markers(t, pos, felt)
    area = Area(search.half_m + 2e-3)
    scores = score_exam(t, pos, felt, marks, tissue, area)
    return {"operator": search.pattern, "scores": scores,
            "markers": [m.to_dict() for m in marks], "recording": rec,
            "search": {"spacing_m": search.spacing_m, "speed_m_per_s": search.speed_m_per_s,
                       "half_m": search.half_m}, "detector": vars(det)}

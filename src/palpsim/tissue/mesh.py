"""Mesh lumps: a closed triangle mesh (STL, OBJ, PLY via trimesh, or an irregular lump
generated from a seed) rendered through a precomputed signed-distance grid.

The 1 kHz tick cannot search thousands of triangles, so the mesh's signed distance is
sampled once on a regular grid around it (trimesh's exact point-triangle distance, its
sign from the mesh's inside test) and the tick interpolates it trilinearly: the
signed distance, its gradient (the outward normal) and the nearest point p - sd n, in a
constant time of a few hundred nanoseconds whatever the triangle count. The grid's
spacing bounds the error (a fraction of a millimetre for the default 32 points across a
15-30 mm lump; ``tests/tissue/test_mesh.py`` measures it against trimesh's exact
distance). Grids are cached on disk by the mesh's content (``PALPSIM_CACHE`` or
``~/.cache/palpsim``), so a case loads at once the second time.

In the packed table (:mod:`palpsim.tissue.kernel`, ``KIND_GRID``): L_CX..L_CZ the grid's
lowest corner, L_AX its spacing, L_AY the points per axis, L_AZ the first row of its
values in the region table (six values a row, x fastest).
"""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..params import ParameterError
from . import _checks
from .geometry import Shape, _point_box_distance
from .kernel import KIND_GRID, L_AX, L_AY, L_AZ, L_CX, L_CY, L_CZ, L_KIND, L_RADIUS, NR

GRID_POINTS = 32
"""Grid points per axis (32^3 = 32768 distances, 256 kB)."""
MARGIN_CELLS = 2
"""Grid cells between the mesh's bounding box and the grid's edge."""
GENERATED = ("lobulated", "spiculated")


def _trimesh():
    try:
        import trimesh
    except ImportError as exc:  # a dependency of palpsim: a broken install, say so
        raise ParameterError(f"mesh lumps need trimesh ({exc}); reinstall palpsim") from None
    return trimesh


def generate_lump(kind: str, radius_m: float, seed: int):
    """An irregular closed lump of about ``radius_m``: ``lobulated`` (a few broad lobes,
    like a fibroadenoma) or ``spiculated`` (narrow spikes, like an invasive carcinoma),
    from ``seed``; an icosphere of 5120 triangles with its vertices moved radially."""
    tm = _trimesh()
    if kind not in GENERATED:
        raise ParameterError(f"generate: unknown kind {kind!r} (known: {', '.join(GENERATED)})")
    rng = np.random.default_rng(seed)
    mesh = tm.creation.icosphere(subdivisions=4, radius=1.0)
    n = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    dirs = rng.normal(size=(6 if kind == "lobulated" else 12, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    cos = n @ dirs.T
    if kind == "lobulated":  # broad bumps: 0.15-0.35 R, a quarter of the sphere wide
        r = 1.0 + (rng.uniform(0.15, 0.35, len(dirs)) * np.exp(-(1 - cos) / 0.15)).sum(1)
    else:  # spikes 0.4-0.9 R long, narrow cones
        c0 = math.cos(math.radians(14.0))
        spike = np.clip((cos - c0) / (1 - c0), 0.0, 1.0) ** 2
        r = 1.0 + (rng.uniform(0.4, 0.9, len(dirs)) * spike).max(1)
    mesh = tm.Trimesh(vertices=n * r[:, None] * radius_m, faces=mesh.faces, process=True)
    if not mesh.is_watertight:
        raise ParameterError(f"generate: the {kind} mesh of seed {seed} is not closed")
    return mesh


def load_mesh(path: str | Path, scale: float = 1.0):
    """A closed mesh from a file (STL, OBJ, PLY, ...), its coordinates times ``scale``
    (STL files are often in millimetres: scale = 0.001)."""
    tm = _trimesh()
    p = Path(path)
    if not p.is_file():
        raise ParameterError(f"mesh: no such file {str(p)!r}")
    try:
        mesh = tm.load_mesh(p, force="mesh")
    except Exception as exc:  # trimesh raises many kinds on a bad file
        raise ParameterError(f"mesh: cannot read {str(p)!r}: {exc}") from None
    if len(mesh.faces) == 0 or not mesh.is_watertight:
        raise ParameterError(f"mesh: {str(p)!r} is not a closed surface (a lump needs an "
                             "inside)")
    mesh.apply_scale(scale)
    return mesh


def _cache_dir() -> Path:
    return Path(os.environ.get("PALPSIM_CACHE", Path.home() / ".cache" / "palpsim")) / "sdf"


def sdf_grid(mesh, points: int = GRID_POINTS) -> tuple[np.ndarray, float, np.ndarray]:
    """(lowest corner (3,), spacing, values (points, points, points) indexed [ix, iy, iz])
    of the mesh's signed distance (m, negative inside), cached by content."""
    lo, hi = mesh.bounds
    span = float(np.max(hi - lo))
    h = span / (points - 1 - 2 * MARGIN_CELLS)
    corner = (lo + hi) / 2 - h * (points - 1) / 2
    key = hashlib.sha256(np.ascontiguousarray(mesh.vertices).tobytes()
                         + np.ascontiguousarray(mesh.faces).tobytes()
                         + np.array([points, h]).tobytes()).hexdigest()[:24]
    path = _cache_dir() / f"{key}.npy"
    if path.is_file():
        return corner, h, np.load(path)
    tm = _trimesh()
    g = corner[:, None] + h * np.arange(points)[None, :]
    pts = np.stack(np.meshgrid(g[0], g[1], g[2], indexing="ij"), -1).reshape(-1, 3)
    values = -tm.proximity.signed_distance(mesh, pts).reshape(points, points, points)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")
    np.save(tmp, values)
    tmp.replace(path)
    return corner, h, values


class MeshLump(Shape):
    """A lump of any closed shape: a mesh file or a generated irregular lump, placed with
    its bounding-box centre at ``center_m`` (see the module doc).

    Exactly one of ``file`` (with ``scale``) or ``generate`` (``lobulated`` or
    ``spiculated``, with ``radius_m`` and ``seed``) is given.
    """

    __slots__ = ("center_m", "file", "scale", "generate", "radius_m", "seed", "mesh",
                 "_corner", "_h", "_values", "_interp")
    name = "mesh"
    kind = KIND_GRID
    keys = ("center_m", "file", "scale", "generate", "radius_m", "seed")

    def __init__(self, center_m: Any, file: str | None = None, scale: float = 1.0,
                 generate: str | None = None, radius_m: float = 0.0075, seed: int = 0) -> None:
        self.center_m = _checks.vector("center_m", center_m)
        if (file is None) == (generate is None):
            raise ParameterError("mesh: give either file or generate")
        self.file, self.generate = file, generate
        self.scale = _checks.number("scale", scale, gt=0.0, le=1e3)
        self.radius_m = _checks.number("radius_m", radius_m, gt=0.0, le=0.05)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ParameterError(f"seed: an integer >= 0, got {seed!r}")
        self.seed = seed
        mesh = load_mesh(file, self.scale) if file is not None else \
            generate_lump(generate, self.radius_m, seed)
        lo, hi = mesh.bounds
        mesh.apply_translation(_checks.pad3(self.center_m) - (lo + hi) / 2)
        self.mesh = mesh
        self._corner, self._h, self._values = sdf_grid(mesh)
        self._interp = None

    def __repr__(self) -> str:
        what = f"file={self.file!r}" if self.file else \
            f"generate={self.generate!r}, seed={self.seed}"
        return f"MeshLump(center_m={list(self.center_m)!r}, {what})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, MeshLump) and self.params() == other.params()

    __hash__ = None  # type: ignore[assignment]

    @property
    def dim(self) -> int:
        return len(self.center_m)

    @property
    def n_triangles(self) -> int:
        return len(self.mesh.faces)

    def closest(self, p: Any):
        """Reference path: SciPy's trilinear interpolation of the same grid, the gradient
        by central differences of it (the compiled path differentiates the trilinear
        cell exactly; both agree within the grid's resolution)."""
        from scipy.interpolate import RegularGridInterpolator

        q = _checks.point(p)
        if self._interp is None:
            axes = [self._corner[i] + self._h * np.arange(self._values.shape[i])
                    for i in range(3)]
            self._interp = RegularGridInterpolator(axes, self._values, bounds_error=False,
                                                   fill_value=np.inf)
        sd = float(self._interp(q)[0])
        if not math.isfinite(sd):
            return math.inf, q.copy(), np.array([1.0, 0.0, 0.0])
        e = 1e-3 * self._h
        g = np.array([(self._interp(q + e * u)[0] - self._interp(q - e * u)[0]) / (2 * e)
                      for u in np.eye(3)])
        n = g / np.linalg.norm(g)
        return sd, q - sd * n, n

    def grid_rows(self) -> np.ndarray:
        """The grid values as region-table rows (NR values a row, x fastest)."""
        flat = np.ascontiguousarray(self._values.transpose(2, 1, 0)).reshape(-1)
        rows = np.zeros((-(-len(flat) // NR), NR))
        rows.reshape(-1)[:len(flat)] = flat
        return rows

    def pack_into(self, row: np.ndarray) -> None:
        row[L_KIND] = self.kind
        row[L_CX], row[L_CY], row[L_CZ] = self._corner
        row[L_AX] = self._h
        row[L_AY] = self._values.shape[0]
        row[L_AZ] = 0.0  # the values' first row: set by Tissue.pack
        row[L_RADIUS] = 0.0

    def params(self) -> dict[str, Any]:
        d: dict[str, Any] = {"center_m": list(self.center_m)}
        if self.file is not None:
            d.update(file=self.file, scale=self.scale)
        else:
            d.update(generate=self.generate, radius_m=self.radius_m, seed=self.seed)
        return d

    @classmethod
    def from_params(cls, d: dict[str, Any], where: str) -> MeshLump:
        kw = {k: v for k, v in d.items() if v is not None}
        return cls(**kw)

    def intersects_box(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        blo, bhi = self.mesh.bounds
        return bool(np.all(blo < hi) and np.all(bhi > lo)) or \
            _point_box_distance(self.mesh.centroid, lo, hi) == 0.0

"""Lumps, soft regions and the tissue of one case (Takaiwa 2014, Eq. 4-5, Fig. 11).

Plain-Python reference path of the stiffness law. It mirrors the compiled
path of :mod:`palpsim.tissue.kernel` operation by operation; tests hold the
two bit-for-bit equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ..params import ParameterError
from ..params.schema import validate
from . import _checks
from . import mesh as _mesh  # noqa: F401  (registers the "mesh" shape)
from .depth import Bed, bed_from_schema
from .geometry import SHAPES, Shape
from .kernel import (
    L_AZ,
    L_KN,
    L_KT,
    L_MU,
    L_PROXY,
    L_REGION_COUNT,
    L_REGION_START,
    NL,
    NR,
    R_AX,
    R_AY,
    R_AZ,
    R_COS_HALF_ANGLE,
    R_KN,
    R_LUMP,
)
from .schema import CaseSchema, LumpSchema

DEFAULT_HALF_RANGE_M = 0.025
"""Half of the 50 mm stroke: x = 0 at mid-stroke, the workspace is |x|, |y| <= 25 mm."""


def stiffness_law_n(normal: Any, dl_m: Any, normal_stiffness_n_per_m: float,
                    tangential_stiffness_n_per_m: float) -> np.ndarray:
    """Reaction force fr = R^T diag(Kn, Kt, Kt) R dl (N), Takaiwa 2014 Eq. (5).

    Parameters
    ----------
    normal : array_like, 2 or 3 components
        Outward unit normal n of the object frame.
    dl_m : array_like, 2 or 3 components
        Displacement dl = lr - l (m) from the finger to the frame origin.
    normal_stiffness_n_per_m, tangential_stiffness_n_per_m : float
        Kn and Kt (N/m).

    Returns
    -------
    ndarray, shape (3,)
        fr = Kn n (n . dl) + Kt (dl - n (n . dl)) (N).
    """
    n = _checks.point(normal)
    dl = _checks.point(dl_m)
    dn = n[0] * dl[0] + n[1] * dl[1] + n[2] * dl[2]
    return (normal_stiffness_n_per_m * n * dn
            + tangential_stiffness_n_per_m * (dl - n * dn))


@dataclass(frozen=True, slots=True)
class SoftRegion:
    """A part of a lump surface with its own normal stiffness (the "collapse" feel, Fig. 11b).

    Parameters
    ----------
    axis : sequence of 2 or 3 floats
        Direction of the region's centre as seen from the lump (nonzero; stored
        as a unit vector).
    half_angle_rad : float
        The region holds surface points whose outward normal is within this
        angle of ``axis``; in (0, pi] (pi: the whole surface).
    normal_stiffness_n_per_m : float
        Kn in the region (N/m), >= 0; replaces the lump's Kn there.
    """

    axis: tuple[float, ...]
    half_angle_rad: float
    normal_stiffness_n_per_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "axis", _checks.unit("axis", self.axis))
        h = _checks.number("half_angle_rad", self.half_angle_rad)
        if not 0.0 < h <= math.pi:
            raise ParameterError(f"half_angle_rad: must be in (0, pi], got {h!r}")
        object.__setattr__(self, "half_angle_rad", h)
        object.__setattr__(self, "normal_stiffness_n_per_m", _checks.number(
            "normal_stiffness_n_per_m", self.normal_stiffness_n_per_m, ge=0.0))

    @property
    def cos_half_angle(self) -> float:
        return math.cos(self.half_angle_rad)

    def contains(self, normal: Any) -> bool:
        """True if a surface point of outward normal ``normal`` lies in the region."""
        n = _checks.point(normal)
        a = _checks.pad3(self.axis)
        return bool(a[0] * n[0] + a[1] * n[1] + a[2] * n[2] >= self.cos_half_angle)

    def to_dict(self) -> dict[str, Any]:
        return {"axis": list(self.axis), "half_angle_rad": self.half_angle_rad,
                "normal_stiffness_n_per_m": self.normal_stiffness_n_per_m}


@dataclass(frozen=True, slots=True)
class Lump:
    """One virtual lump: a shape, its stiffness and optional soft regions.

    Parameters
    ----------
    shape : Shape
        Geometry (:class:`Sphere`, :class:`HalfSpace`, :class:`Capsule`, ...).
    normal_stiffness_n_per_m : float
        Kn (N/m), >= 0. The paper's lump: 2000 N/m.
    tangential_stiffness_n_per_m : float
        Kt (N/m), >= 0. The paper's lump: 0.
    soft_regions : sequence of SoftRegion
        Surface regions with their own Kn; the first matching one wins.
    name : str
        Optional label used in messages and files.
    friction_coefficient : float
        mu >= 0 of the lump's friction proxy.
    proxy : bool
        Render with a god-object proxy even when Kt = mu = 0 (thin features do not pop
        through).

    Notes
    -----
    With lr the nearest surface point (the paper's law), dl = lr - l is along n, so Kt
    only acts through rounding. A lump with Kt > 0, mu > 0 or ``proxy`` is rendered by
    the controller against a god-object proxy that follows the finger on the surface
    with friction (:mod:`palpsim.tissue.proxy`): there Kt is felt. The stateless
    :meth:`force_n` and ``kernel.reaction_force`` stay the nearest-point law.
    """

    shape: Shape
    normal_stiffness_n_per_m: float
    tangential_stiffness_n_per_m: float = 0.0
    soft_regions: tuple[SoftRegion, ...] = ()
    name: str = ""
    friction_coefficient: float = 0.0
    proxy: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.shape, Shape):
            raise ParameterError(f"shape: expected a Shape, got {type(self.shape).__name__}")
        for key in ("normal_stiffness_n_per_m", "tangential_stiffness_n_per_m"):
            object.__setattr__(self, key, _checks.number(key, getattr(self, key), ge=0.0))
        object.__setattr__(self, "friction_coefficient", _checks.number(
            "friction_coefficient", self.friction_coefficient, ge=0.0, le=5.0))
        if not isinstance(self.proxy, bool):
            raise ParameterError(f"proxy: expected true or false, got {self.proxy!r}")
        regions = tuple(self.soft_regions)
        for j, r in enumerate(regions):
            if not isinstance(r, SoftRegion):
                raise ParameterError(
                    f"soft_regions[{j}]: expected a SoftRegion, got {type(r).__name__}")
        object.__setattr__(self, "soft_regions", regions)
        if not isinstance(self.name, str):
            raise ParameterError(f"name: expected a string, got {self.name!r}")

    @property
    def uses_proxy(self) -> bool:
        """Whether the controller renders this lump with its god-object proxy."""
        return bool(self.proxy or self.tangential_stiffness_n_per_m > 0.0
                    or self.friction_coefficient > 0.0)

    def normal_stiffness_at_n_per_m(self, normal: Any) -> float:
        """Kn (N/m) at a surface point of outward normal ``normal`` (soft regions applied)."""
        for r in self.soft_regions:
            if r.contains(normal):
                return r.normal_stiffness_n_per_m
        return self.normal_stiffness_n_per_m

    def force_n(self, p: Any) -> np.ndarray:
        """Reaction force (N, 3-vector) of this lump on the finger at ``p`` (m); 0 outside."""
        q = _checks.point(p)
        sd, lr, n = self.shape.closest(q)
        if not sd < 0.0:
            return np.zeros(3)
        return stiffness_law_n(n, lr - q, self.normal_stiffness_at_n_per_m(n),
                               self.tangential_stiffness_n_per_m)

    def penetration_depth_m(self, p: Any) -> float:
        """Depth (m) of ``p`` inside the lump, 0 outside."""
        return max(0.0, -self.shape.signed_distance_m(p))

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"shape": self.shape.name}
        if self.name:
            d["name"] = self.name
        d.update(self.shape.params())
        d["normal_stiffness_n_per_m"] = self.normal_stiffness_n_per_m
        d["tangential_stiffness_n_per_m"] = self.tangential_stiffness_n_per_m
        if self.soft_regions:
            d["soft_regions"] = [r.to_dict() for r in self.soft_regions]
        if self.friction_coefficient:
            d["friction_coefficient"] = self.friction_coefficient
        if self.proxy:
            d["proxy"] = True
        return d


def _label(i: int, lump: Any) -> str:
    if i < 0:  # the bed (tissue with depth): not a lump
        return lump.name
    return f"lumps[{i}]" + (f" ({lump.name!r})" if lump.name else "")


@dataclass(frozen=True, slots=True)
class _BedEntry:
    name: str = "bed"


BED_GUARD_DEPTH_M = 0.020
"""The bed's normal stiffness is guarded at this indentation (its stiffest point within
reach: the z stroke's lower half is 25 mm)."""


@dataclass(frozen=True, slots=True)
class Tissue:
    """The virtual tissue of one case: several lumps whose forces add up.

    Parameters
    ----------
    lumps : sequence of Lump
        The lumps; may be empty (no force anywhere).
    allow_overlap : bool
        Intersecting lumps are an error unless True (their forces then add
        in the intersection).
    description : str
        Free text kept in case files.
    """

    lumps: tuple[Lump, ...] = ()
    allow_overlap: bool = False
    description: str = ""
    bed: Bed | None = None

    def __post_init__(self) -> None:
        if self.bed is not None and not isinstance(self.bed, Bed):
            raise ParameterError(f"bed: expected a Bed, got {type(self.bed).__name__}")
        lumps = tuple(self.lumps)
        for i, lump in enumerate(lumps):
            if not isinstance(lump, Lump):
                raise ParameterError(f"lumps[{i}]: expected a Lump, got {type(lump).__name__}")
        object.__setattr__(self, "lumps", lumps)
        if not isinstance(self.allow_overlap, bool):
            raise ParameterError(f"allow_overlap: expected true or false, got "
                                 f"{self.allow_overlap!r}")
        if not isinstance(self.description, str):
            raise ParameterError(f"description: expected a string, got {self.description!r}")
        if not self.allow_overlap:
            for i in range(len(lumps)):
                for j in range(i + 1, len(lumps)):
                    if lumps[i].shape.overlaps(lumps[j].shape):
                        raise ParameterError(
                            f"{_label(j, lumps[j])}: overlaps {_label(i, lumps[i])}; "
                            "move it or pass allow_overlap=True")

    # -- the stiffness law, reference path ----------------------------------
    def force_n(self, p: Any) -> np.ndarray:
        """Reaction force fr (N, 3-vector) at the finger point ``p`` (m, 2 or 3 components).

        Notes
        -----
        Takaiwa 2014, Eq. (4)-(5), summed over lumps. Same result as
        ``kernel.reaction_force(*self.pack(), x, y, z, out)``.
        """
        q = _checks.point(p)
        f = np.zeros(3)
        for lump in self.lumps:
            f += lump.force_n(q)
        if self.bed is not None:  # the normal force, the proxy under the finger
            f[2] += self.bed.normal_force_n(q[0], q[1], self.bed.surface_z_m - q[2])
        return f

    def penetration_depth_m(self, p: Any) -> float:
        """Deepest penetration (m) of ``p`` into any lump, 0 outside all of them."""
        q = _checks.point(p)
        return max((lump.penetration_depth_m(q) for lump in self.lumps), default=0.0)

    # -- compiled path -------------------------------------------------------
    def pack(self, min_lumps: int = 0, min_regions: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Tables for :func:`palpsim.tissue.kernel.reaction_force`.

        Parameters
        ----------
        min_lumps, min_regions : int
            Pad the tables with ignored rows (``KIND_NONE``, zeros) to at
            least this many rows, so variants with different lump counts can
            share one array shape.

        Returns
        -------
        lumps : ndarray, float64, shape (max(n_lumps, min_lumps), NL)
        regions : ndarray, float64, shape (max(n_regions, min_regions), NR)
            Column layout: see :mod:`palpsim.tissue.kernel`.
        """
        bed_rows = self.bed.n_rows if self.bed is not None else 0
        bed_regions = len(self.bed.layers) if self.bed is not None else 0
        n_regions = bed_regions + sum(len(lump.soft_regions) for lump in self.lumps)
        grids = [getattr(lump.shape, "grid_rows", None) for lump in self.lumps]
        grids = [g() if g is not None else None for g in grids]  # mesh lumps' values
        n_grid = sum(len(g) for g in grids if g is not None)
        L = np.zeros((max(bed_rows + len(self.lumps), min_lumps), NL))
        R = np.zeros((max(n_regions + n_grid, min_regions), NR))
        g0 = n_regions
        if self.bed is not None:  # row 0 and the rows after it (tissue.kernel)
            self.bed.pack_into(L, R, 0, 0)
        j = bed_regions
        for i0, lump in enumerate(self.lumps):
            i = bed_rows + i0
            lump.shape.pack_into(L[i])
            if grids[i0] is not None:
                L[i, L_AZ] = g0
                R[g0:g0 + len(grids[i0])] = grids[i0]
                g0 += len(grids[i0])
            L[i, L_KN] = lump.normal_stiffness_n_per_m
            L[i, L_KT] = lump.tangential_stiffness_n_per_m
            L[i, L_MU] = lump.friction_coefficient
            L[i, L_PROXY] = 1.0 if lump.uses_proxy else 0.0
            L[i, L_REGION_START] = j
            L[i, L_REGION_COUNT] = len(lump.soft_regions)
            for r in lump.soft_regions:
                R[j, R_AX], R[j, R_AY], R[j, R_AZ] = _checks.pad3(r.axis)
                R[j, R_COS_HALF_ANGLE] = r.cos_half_angle
                R[j, R_KN] = r.normal_stiffness_n_per_m
                R[j, R_LUMP] = i
                j += 1
        return L, R

    # -- validation ----------------------------------------------------------
    def validate_workspace(self, half_range_m: float = DEFAULT_HALF_RANGE_M,
                           n_axes: int = 2) -> None:
        """Raise ParameterError unless every lump meets the device workspace.

        Parameters
        ----------
        half_range_m : float
            Half of the stroke (m); x = 0 at mid-stroke. Default 0.025 (50 mm stroke).
        n_axes : int
            2: the square |x|, |y| <= half_range_m in the plane z = 0;
            3: the cube |x|, |y|, |z| <= half_range_m.
        """
        h = _checks.number("half_range_m", half_range_m, gt=0.0)
        if n_axes not in (2, 3):
            raise ParameterError(f"n_axes: must be 2 or 3, got {n_axes!r}")
        if self.bed is not None and n_axes != 3:
            raise ParameterError("bed: a tissue with depth needs the z axis (n_axes = 3; "
                                 "palpsim serve --axes 3, or n_axes = 3 in the configuration)")
        hz = h if n_axes == 3 else 0.0
        lo, hi = np.array([-h, -h, -hz]), np.array([h, h, hz])
        for i, lump in enumerate(self.lumps):
            if not lump.shape.intersects_box(lo, hi):
                where = "square" if n_axes == 2 else "cube"
                raise ParameterError(
                    f"{_label(i, lump)}: {lump.shape!r} lies outside the workspace "
                    f"({where} of half range {h:g} m)")

    def stiffnesses(self) -> list[tuple[int, Lump, str, str, float]]:
        """Every rendered stiffness: (lump index, lump, key, short name, value N/m) for each
        lump's Kn, Kt and each soft region's Kn. The guards iterate over this one list."""
        out = []
        for i, lump in enumerate(self.lumps):
            out += [(i, lump, "normal_stiffness_n_per_m", "Kn", lump.normal_stiffness_n_per_m),
                    (i, lump, "tangential_stiffness_n_per_m", "Kt",
                     lump.tangential_stiffness_n_per_m)]
            out += [(i, lump, f"soft_regions[{j}].normal_stiffness_n_per_m",
                     f"soft region {j} Kn", r.normal_stiffness_n_per_m)
                    for j, r in enumerate(lump.soft_regions)]
        if self.bed is not None:  # index -1: the bed, not a lump
            out += [(-1, _BedEntry(), "tangential_stiffness_n_per_m", "Kt",
                     self.bed.tangential_stiffness_n_per_m),
                    (-1, _BedEntry(), "normal stiffness at 20 mm", "normal stiffness at 20 mm",
                     self.bed.normal_stiffness_n_per_m(BED_GUARD_DEPTH_M))]
        return out

    def check_stiffness(self, max_stiffness_n_per_m: float,
                        override: bool = False) -> list[str]:
        """Stability guard: raise ParameterError if any Kn or Kt exceeds the limit.

        Parameters
        ----------
        max_stiffness_n_per_m : float
            Largest stiffness (N/m) the closed loop renders stably
            (``ControllerParams.max_stiffness_n_per_m``; the paper's rig goes
            unstable at 3000 N/m).
        override : bool
            If True, do not raise; the offending values are still returned.

        Returns
        -------
        list of str
            One line per stiffness above the limit (empty if none).
        """
        k_max = _checks.number("max_stiffness_n_per_m", max_stiffness_n_per_m, gt=0.0)
        problems = [f"{_label(i, lump)}.{key}: {k:g} N/m exceeds the stability limit "
                    f"{k_max:g} N/m" for i, lump, key, _, k in self.stiffnesses() if k > k_max]
        if problems and not override:
            raise ParameterError(problems[0] + " (pass override=True to render it anyway)")
        return problems

    # -- dict / TOML ---------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping (``from_dict`` gives back an equal tissue)."""
        d: dict[str, Any] = {}
        if self.description:
            d["description"] = self.description
        if self.allow_overlap:
            d["allow_overlap"] = True
        d["lumps"] = [lump.to_dict() for lump in self.lumps]
        if self.bed is not None:
            d["bed"] = self.bed.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Any) -> Tissue:
        """Build a tissue from a mapping (a parsed TOML case, a trainer upload).

        The structure is checked against :class:`palpsim.tissue.schema.CaseSchema`
        (unknown or missing keys, wrong types, non-finite numbers), then the
        ranges and the geometry by the classes built from it; every error is a
        ParameterError naming the key path.
        """
        return cls.from_schema(validate(CaseSchema, d))

    @classmethod
    def from_schema(cls, case: CaseSchema) -> Tissue:
        """Build a tissue from a validated :class:`~palpsim.tissue.schema.CaseSchema`."""
        lumps = [_lump_from_schema(lump, f"lumps[{i}]") for i, lump in enumerate(case.lumps)]
        bed = None if case.bed is None else _prefixed("bed", bed_from_schema, case.bed)
        return cls(lumps=lumps, allow_overlap=case.allow_overlap, description=case.description,
                   bed=bed)


def _prefixed(where: str, build, *args, **kwargs):
    """Call ``build`` and prefix any ParameterError with the table path."""
    try:
        return build(*args, **kwargs)
    except ParameterError as exc:
        raise ParameterError(f"{where}.{exc}") from None


def _lump_from_schema(d: LumpSchema, where: str) -> Lump:
    params = d.model_dump(include=set(SHAPES[d.shape].keys))
    shape = _prefixed(where, SHAPES[d.shape].from_params, params, where)
    regions = tuple(_prefixed(f"{where}.soft_regions[{j}]", SoftRegion, r.axis,
                              r.half_angle_rad, r.normal_stiffness_n_per_m)
                    for j, r in enumerate(d.soft_regions))
    return _prefixed(where, Lump, shape, d.normal_stiffness_n_per_m,
                     d.tangential_stiffness_n_per_m, regions, d.name, d.friction_coefficient,
                     d.proxy)


def load_tissue(path: str | Path) -> Tissue:
    """Read a tissue case from a TOML file (strict keys; see ``Tissue.from_dict``)."""
    from ..params.io import read_toml

    d = read_toml(path, "tissue case")
    for lump in d.get("lumps", []) if isinstance(d.get("lumps"), list) else []:
        f = lump.get("file") if isinstance(lump, dict) else None
        if isinstance(f, str) and not Path(f).is_absolute():  # relative to the case file
            lump["file"] = str(Path(path).parent / f)
    return Tissue.from_dict(d)


def dumps_tissue(tissue: Tissue) -> str:
    """The TOML text of a tissue case."""
    return tomli_w.dumps(tissue.to_dict())


def save_tissue(tissue: Tissue, path: str | Path) -> None:
    """Write a tissue case as TOML."""
    Path(path).write_text(dumps_tissue(tissue))


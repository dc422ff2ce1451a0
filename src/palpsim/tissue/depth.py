"""Tissue with depth: skin, fat and glandular layers over the chest wall, with
inclusions at a depth (3 axes; docs/depth.md).

The finger, a sphere of radius R, indents the skin surface by d. The normal force is
Hertz's with the effective modulus of the column under the contact, corrected for the
finite thickness H over the rigid chest wall (Dimitriadis et al. 2002):

    F = 16/9 E_eff sqrt(R) d^1.5 (1 + 1.133 chi + 1.283 chi^2 + 0.769 chi^3 + 0.0975 chi^4),
    chi = sqrt(R d) / H,

    1 / E_eff = sum over the column of (share of the on-axis Hertz stress) / E,

the share of a depth interval [z1, z2] being (atan(z2/a) - atan(z1/a)) / atan(H/a) with
a = sqrt(R d) (the on-axis stress of a Hertz contact, p0 / (1 + z^2/a^2), Johnson
1985). An inclusion replaces the material its vertical chord under the finger crosses.
The moduli stiffen with strain: log-linear between a tissue's modulus at 5 % and 20 %
precompression, at Tabor's representative strain 0.2 a / R. So a light press (small a)
feels mostly the layers near the skin, a deep one (a of the order of the depth) the
inclusion as well, and every curve stiffens as it goes deeper.

:class:`Bed` is the validated description; it packs into the lump table
(:mod:`palpsim.tissue.kernel`, ``KIND_BED``) and the compiled tick renders it with a
friction proxy (:func:`palpsim.tissue.kernel.bed_contact`). :meth:`Bed.normal_force_n`
is an independent reference: it integrates the column numerically (SciPy ``quad``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..params import ParameterError
from . import _checks
from .kernel import (
    DIMITRIADIS,
    KIND_BED,
    KIND_INCLUSION,
    L_AX,
    L_AY,
    L_AZ,
    L_CX,
    L_CY,
    L_CZ,
    L_KIND,
    L_KN,
    L_KT,
    L_RADIUS,
    L_REGION_COUNT,
    L_REGION_START,
    R_AX,
    R_AY,
    R_AZ,
    STRAIN_HI,
    STRAIN_LO,
    TABOR_STRAIN,
)

MATERIALS: dict[str, tuple[float, float, str]] = {
    # name: (modulus at 5 % strain Pa, at 20 % Pa, source)
    "skin": (420e3, 420e3, "Agache et al. 1980 (in vivo torsion, under 30 years); "
                           "no stiffening assumed"),
    "fat": (3.25e3, 3.25e3 * 20 / 19, "Samani et al. 2007 (fat 3.25 kPa); stiffening "
                                      "20/19 from Krouskop et al. 1998 (1 Hz, 20 % vs 5 %)"),
    "glandular": (3.24e3, 3.24e3 * 57 / 33, "Samani et al. 2007 (fibroglandular 3.24 kPa); "
                                            "stiffening 57/33, Krouskop et al. 1998"),
    "fibroadenoma": (6.41e3, 6.41e3 * 233 / 107, "Samani et al. 2007 (fibroadenoma 6.41 kPa);"
                                                 " stiffening of fibrous tissue 233/107, "
                                                 "Krouskop et al. 1998"),
    "carcinoma": (10.4e3, 10.4e3 * 490 / 93, "Samani et al. 2007 (low-grade IDC 10.4 kPa); "
                                             "stiffening of IDC 490/93, Krouskop et al. 1998"),
    "carcinoma_high_grade": (42.5e3, 42.5e3 * 490 / 93, "Samani et al. 2007 (high-grade IDC "
                                                        "42.5 kPa); stiffening 490/93, "
                                                        "Krouskop et al. 1998"),
}
"""Tissue moduli from the literature with their sources (docs/depth.md)."""

PRESSURE_LEVELS = ("light", "medium", "deep")
DEFAULT_LEVEL_BOUNDS_M = (0.005, 0.010)
"""Indentation (m) at which a press turns from light to medium and from medium to deep.
Palpation teaching names three levels (Saslow et al. 2004: light for the tissue under
the skin, medium for the middle, deep down to the chest wall); the millimetres are our
assumption for a 40 mm thick, supine breast (an eighth and a quarter of it)."""


def pressure_level(depth_m: float, bounds_m: tuple[float, float] = DEFAULT_LEVEL_BOUNDS_M
                   ) -> str:
    """"none" out of contact, else the level ("light", "medium", "deep") of an indentation."""
    if not depth_m > 0.0:
        return "none"
    return PRESSURE_LEVELS[int(depth_m >= bounds_m[0]) + int(depth_m >= bounds_m[1])]


def _moduli(where: str, material: str | None, e5: float | None, e20: float | None
            ) -> tuple[float, float]:
    if material is not None:
        if material not in MATERIALS:
            raise ParameterError(f"{where}.material: unknown material {material!r} (known: "
                                 f"{', '.join(MATERIALS)})")
        if e5 is not None or e20 is not None:
            raise ParameterError(f"{where}: give a material or moduli, not both")
        return MATERIALS[material][:2]
    if e5 is None:
        raise ParameterError(f"{where}: give a material or modulus_5_pa (and modulus_20_pa)")
    m5 = _checks.number(f"{where}.modulus_5_pa", e5, gt=0.0, le=1e9)
    m20 = _checks.number(f"{where}.modulus_20_pa", m5 if e20 is None else e20, gt=0.0, le=1e9)
    return m5, m20


def _set_moduli(obj: Any, where: str) -> None:
    """Resolve a layer's or inclusion's material or explicit moduli (frozen dataclass)."""
    e5, e20 = _moduli(where, obj.material, obj.modulus_5_pa, obj.modulus_20_pa)
    object.__setattr__(obj, "modulus_5_pa", e5)
    object.__setattr__(obj, "modulus_20_pa", e20)


def _material_fields(obj: Any) -> dict[str, Any]:
    """The TOML keys of a layer's or inclusion's name and material (or moduli)."""
    d: dict[str, Any] = {"name": obj.name} if obj.name else {}
    if obj.material is not None:
        d["material"] = obj.material
    else:
        d.update(modulus_5_pa=obj.modulus_5_pa, modulus_20_pa=obj.modulus_20_pa)
    return d


@dataclass(frozen=True, slots=True)
class Layer:
    """One layer of the bed, top first: a thickness and a strain-stiffening modulus."""

    thickness_m: float
    material: str | None = None
    modulus_5_pa: float | None = None
    modulus_20_pa: float | None = None
    name: str = ""

    def __post_init__(self) -> None:
        where = f"layer {self.name!r}" if self.name else "layer"
        object.__setattr__(self, "thickness_m", _checks.number(
            f"{where}.thickness_m", self.thickness_m, gt=0.0, le=0.2))
        _set_moduli(self, where)

    def modulus_pa(self, strain: float) -> float:
        return _strain_modulus(self.modulus_5_pa, self.modulus_20_pa, strain)

    def to_dict(self) -> dict[str, Any]:
        return {"thickness_m": self.thickness_m, **_material_fields(self)}


@dataclass(frozen=True, slots=True)
class Inclusion:
    """An axis-aligned ellipsoid inclusion (a sphere with equal semi-axes).

    ``tether_compliance_m_per_n`` > 0 makes it mobile (a fibroadenoma slides away from
    the finger by that much per newton of press); 0 keeps it fixed (a carcinoma).
    """

    center_m: tuple[float, float, float]
    semi_axes_m: tuple[float, float, float]
    material: str | None = None
    modulus_5_pa: float | None = None
    modulus_20_pa: float | None = None
    tether_compliance_m_per_n: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        where = f"inclusion {self.name!r}" if self.name else "inclusion"
        c = _checks.vector(f"{where}.center_m", self.center_m)
        s = _checks.vector(f"{where}.semi_axes_m", self.semi_axes_m)
        if len(c) != 3 or len(s) != 3:
            raise ParameterError(f"{where}: center_m and semi_axes_m need 3 components")
        for i, v in enumerate(s):
            _checks.number(f"{where}.semi_axes_m[{i}]", v, gt=0.0, le=0.1)
        object.__setattr__(self, "center_m", c)
        object.__setattr__(self, "semi_axes_m", s)
        _set_moduli(self, where)
        object.__setattr__(self, "tether_compliance_m_per_n", _checks.number(
            f"{where}.tether_compliance_m_per_n", self.tether_compliance_m_per_n,
            ge=0.0, le=0.1))

    def chord_depths_m(self, x: float, y: float, surface_z_m: float) -> tuple[float, float]:
        """Depths below the surface where the vertical line at (x, y) crosses it."""
        (cx, cy, cz), (ax, ay, az) = self.center_m, self.semi_axes_m
        q = ((x - cx) / ax) ** 2 + ((y - cy) / ay) ** 2
        if q >= 1.0:
            return 0.0, 0.0
        half = az * math.sqrt(1.0 - q)
        return surface_z_m - (cz + half), surface_z_m - (cz - half)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"center_m": list(self.center_m),
                             "semi_axes_m": list(self.semi_axes_m), **_material_fields(self)}
        if self.tether_compliance_m_per_n:
            d["tether_compliance_m_per_n"] = self.tether_compliance_m_per_n
        return d


def _strain_modulus(e5: float, e20: float, strain: float) -> float:
    t = min(max((strain - STRAIN_LO) / (STRAIN_HI - STRAIN_LO), 0.0), 1.0)
    return e5 * (e20 / e5) ** t


@dataclass(frozen=True, slots=True)
class Bed:
    """Layered tissue over a rigid chest wall, with inclusions (see the module doc).

    Parameters
    ----------
    layers : Layer, top first (the bottom of the last one is the chest wall)
    inclusions : Inclusion
    surface_z_m : height of the skin surface (m); z is up, the finger presses down
    fingertip_radius_m : radius of the finger pad (m), assumed 8 mm
    tangential_stiffness_n_per_m : Kt of the friction proxy (N/m)
    friction_coefficient : mu of finger on skin (Coulomb; the proxy slides past it)
    level_bounds_m : indentations where light turns medium and medium turns deep (m)
    """

    layers: tuple[Layer, ...]
    inclusions: tuple[Inclusion, ...] = ()
    surface_z_m: float = 0.0
    fingertip_radius_m: float = 0.008
    tangential_stiffness_n_per_m: float = 500.0
    friction_coefficient: float = 0.4
    level_bounds_m: tuple[float, float] = DEFAULT_LEVEL_BOUNDS_M

    def __post_init__(self) -> None:
        layers, incl = tuple(self.layers), tuple(self.inclusions)
        if not layers:
            raise ParameterError("bed.layers: at least one layer")
        for i, v in enumerate(layers):
            if not isinstance(v, Layer):
                raise ParameterError(f"bed.layers[{i}]: expected a Layer")
        for i, v in enumerate(incl):
            if not isinstance(v, Inclusion):
                raise ParameterError(f"bed.inclusions[{i}]: expected an Inclusion")
        object.__setattr__(self, "layers", layers)
        object.__setattr__(self, "inclusions", incl)
        for key, lo, hi in (("surface_z_m", -0.025, 0.025), ("fingertip_radius_m", 1e-3, 0.05),
                            ("tangential_stiffness_n_per_m", 0.0, 1e5),
                            ("friction_coefficient", 0.0, 5.0)):
            v = _checks.number(f"bed.{key}", getattr(self, key), ge=lo, le=hi)
            object.__setattr__(self, key, v)
        b = tuple(_checks.number(f"bed.level_bounds_m[{i}]", v, gt=0.0, le=0.1)
                  for i, v in enumerate(self.level_bounds_m))
        if len(b) != 2 or not b[0] < b[1]:
            raise ParameterError(f"bed.level_bounds_m: two increasing depths, got {b!r}")
        object.__setattr__(self, "level_bounds_m", b)

    @property
    def thickness_m(self) -> float:
        return sum(v.thickness_m for v in self.layers)

    def without_inclusions(self) -> Bed:
        return Bed(self.layers, (), self.surface_z_m, self.fingertip_radius_m,
                   self.tangential_stiffness_n_per_m, self.friction_coefficient,
                   self.level_bounds_m)

    def level(self, depth_m: float) -> str:
        return pressure_level(depth_m, self.level_bounds_m)

    # -- reference path (independent of the compiled one: numerical integration)
    def _modulus_at_pa(self, depth_m: float, x: float, y: float, strain: float) -> float:
        for inc in self.inclusions:
            d1, d2 = inc.chord_depths_m(x, y, self.surface_z_m)
            if d1 < depth_m < d2:
                return _strain_modulus(inc.modulus_5_pa, inc.modulus_20_pa, strain)
        top = 0.0
        for layer in self.layers:
            if depth_m < top + layer.thickness_m:
                return layer.modulus_pa(strain)
            top += layer.thickness_m
        return self.layers[-1].modulus_pa(strain)

    def normal_force_n(self, x: float, y: float, depth_m: float) -> float:
        """Normal force (N) at indentation ``depth_m`` (m) at (x, y), fixed inclusions,
        by numerical integration of the column (tests compare it with the kernel)."""
        from scipy.integrate import quad

        if not depth_m > 0.0:
            return 0.0
        r, h = self.fingertip_radius_m, self.thickness_m
        a = math.sqrt(r * depth_m)
        strain = TABOR_STRAIN * a / r
        breaks = sorted({0.0, h, *np.cumsum([v.thickness_m for v in self.layers]),
                         *[min(max(d, 0.0), h) for inc in self.inclusions
                           for d in inc.chord_depths_m(x, y, self.surface_z_m)]})
        comp = sum(quad(lambda z: 1.0 / ((1.0 + (z / a) ** 2)
                                         * self._modulus_at_pa(z, x, y, strain)),
                        lo, hi, epsabs=0.0, epsrel=1e-11)[0]
                   for lo, hi in zip(breaks[:-1], breaks[1:]) if hi > lo)
        weight = quad(lambda z: 1.0 / (1.0 + (z / a) ** 2), 0.0, h, epsrel=1e-12)[0]
        chi = a / h
        corr = 1.0 + sum(c * chi ** (i + 1) for i, c in enumerate(DIMITRIADIS))
        return 16.0 / 9.0 * (weight / comp) * math.sqrt(r) * depth_m ** 1.5 * corr

    def normal_stiffness_n_per_m(self, depth_m: float) -> float:
        """dF/dd (N/m) at ``depth_m`` over the stiffest point of the surface (the bed's
        deepest inclusion column, or anywhere without inclusions): a central difference
        of the compiled law, for the stiffness guard."""
        from .kernel import bed_normal_force
        from .model import Tissue

        lumps, regions = Tissue(bed=self).pack()
        spots = [(c.center_m[0], c.center_m[1]) for c in self.inclusions] or [(0.0, 0.0)]
        h = 0.01 * depth_m
        return max((bed_normal_force(lumps, regions, x, y, depth_m + h)
                    - bed_normal_force(lumps, regions, x, y, depth_m - h)) / (2 * h)
                   for x, y in spots)

    # -- compiled path ------------------------------------------------------
    def pack_into(self, lumps: np.ndarray, regions: np.ndarray, row0: int, region0: int
                  ) -> tuple[int, int]:
        """Write the bed into ``lumps[row0]`` (must be row 0), its inclusions after it and
        its layers into ``regions[region0:]``; returns the next free (row, region)."""
        b = lumps[row0]
        b[L_KIND] = KIND_BED
        b[L_CZ] = self.surface_z_m
        b[L_AX] = self.friction_coefficient
        b[L_AY] = self.thickness_m
        b[L_RADIUS] = self.fingertip_radius_m
        b[L_KT] = self.tangential_stiffness_n_per_m
        b[L_REGION_START] = region0
        b[L_REGION_COUNT] = len(self.layers)
        for j, layer in enumerate(self.layers):
            regions[region0 + j, R_AX] = layer.thickness_m
            regions[region0 + j, R_AY] = layer.modulus_5_pa
            regions[region0 + j, R_AZ] = layer.modulus_20_pa
        for k, inc in enumerate(self.inclusions):
            r = lumps[row0 + 1 + k]
            r[L_KIND] = KIND_INCLUSION
            r[L_CX], r[L_CY], r[L_CZ] = inc.center_m
            r[L_AX], r[L_AY], r[L_AZ] = inc.semi_axes_m
            r[L_RADIUS] = inc.tether_compliance_m_per_n
            r[L_KN] = inc.modulus_5_pa
            r[L_KT] = inc.modulus_20_pa
        return row0 + 1 + len(self.inclusions), region0 + len(self.layers)

    @property
    def n_rows(self) -> int:
        return 1 + len(self.inclusions)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"surface_z_m": self.surface_z_m,
                             "fingertip_radius_m": self.fingertip_radius_m,
                             "tangential_stiffness_n_per_m": self.tangential_stiffness_n_per_m,
                             "friction_coefficient": self.friction_coefficient,
                             "level_bounds_m": list(self.level_bounds_m),
                             "layers": [v.to_dict() for v in self.layers]}
        if self.inclusions:
            d["inclusions"] = [v.to_dict() for v in self.inclusions]
        return d


def breast_bed(inclusions: tuple[Inclusion, ...] = (), **kw: Any) -> Bed:
    """A supine breast 40 mm thick: skin 1.5 mm (Willson et al. 1982 give 0.8-3 mm), fat
    8 mm, glandular tissue to the chest wall (thicknesses assumed)."""
    layers = (Layer(0.0015, "skin", name="skin"), Layer(0.008, "fat", name="fat"),
              Layer(0.0305, "glandular", name="glandular"))
    return Bed(layers, tuple(inclusions), **kw)


def deep_carcinoma(diameter_m: float = 0.015, depth_m: float = 0.020) -> Inclusion:
    """A fixed carcinoma of ``diameter_m`` with its centre ``depth_m`` under the skin at
    (0, 0) (the surface at z = 0)."""
    r = diameter_m / 2.0
    return Inclusion((0.0, 0.0, -depth_m), (r, r, r), "carcinoma", name="carcinoma")


def bed_from_schema(b: Any) -> Bed:
    """A :class:`Bed` from a validated ``tissue.schema.BedSchema``."""
    layers = tuple(Layer(v.thickness_m, v.material, v.modulus_5_pa, v.modulus_20_pa, v.name)
                   for v in b.layers)
    incl = tuple(Inclusion(tuple(v.center_m), tuple(v.semi_axes_m), v.material,
                           v.modulus_5_pa, v.modulus_20_pa, v.tether_compliance_m_per_n,
                           v.name) for v in b.inclusions)
    return Bed(layers, incl, b.surface_z_m, b.fingertip_radius_m,
               b.tangential_stiffness_n_per_m, b.friction_coefficient,
               tuple(b.level_bounds_m))

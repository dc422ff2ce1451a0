"""Lump geometry: signed distance, nearest surface point and outward normal.

Every shape answers three questions about a query point ``p`` (2 or 3
components; a 2-D point means z = 0) and returns 3-vectors:

- ``signed_distance_m(p)``: < 0 inside, 0 on the surface, > 0 outside;
- ``nearest_point_m(p)``: the nearest surface point, the origin of the
  paper's object frame (Fig. 4);
- ``normal(p)``: the outward unit normal at that point (the frame's n axis).

A shape also packs its geometry into one row of the compiled tissue table
(see :mod:`palpsim.tissue.kernel`), converts to and from a TOML table and
answers the validation questions (workspace, overlap). The controller never
sees shapes: it calls the compiled ``reaction_force`` only. A new shape is a
subclass of :class:`Shape` here plus one branch in ``kernel._closest``
(docs/tissue.md, "Adding a shape").

Vector arithmetic is written component by component in the same order as in
the compiled kernel so that both paths give bit-identical results.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from palpsim.params import ParameterError

from . import _checks
from .kernel import (
    KIND_CAPSULE,
    KIND_HALFSPACE,
    KIND_SPHERE,
    L_AX,
    L_AY,
    L_AZ,
    L_CX,
    L_CY,
    L_CZ,
    L_KIND,
    L_RADIUS,
)

SHAPES: dict[str, type[Shape]] = {}
"""Shape classes by their TOML name (``shape = "sphere"``)."""


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _closest_round(c: np.ndarray, r: float, p: np.ndarray):
    """Nearest point on the sphere of centre ``c``, radius ``r`` (mirrors the kernel)."""
    d = p - c
    dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if dist > 0.0:
        n = d / dist
    else:
        # At the centre every direction is nearest: +x by convention (as the kernel).
        n = np.array([1.0, 0.0, 0.0])
    return dist - r, c + r * n, n


def _point_box_distance(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    return float(np.linalg.norm(q - np.clip(q, lo, hi)))


def _point_segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    L2 = float(ab @ ab)
    t = 0.0 if L2 == 0.0 else min(1.0, max(0.0, float((q - a) @ ab) / L2))
    return float(np.linalg.norm(q - (a + t * ab)))


def _minimise_convex(f, lo: float = 0.0, hi: float = 1.0, iters: int = 100) -> float:
    """Minimum of a convex function on [lo, hi] by golden-section search."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return min(fc, fd, f(lo), f(hi))


class Shape(ABC):
    """Geometry of one lump.

    Subclasses set ``name`` (the TOML ``shape`` value), ``keys`` (its other
    TOML keys), ``kind`` (the integer in the packed table's ``L_KIND``
    column) and implement
    :meth:`closest`, :meth:`pack_into`, :meth:`params`, :meth:`from_params`
    and :meth:`intersects_box`.
    """

    __slots__ = ()
    name: ClassVar[str]
    kind: ClassVar[int]
    keys: ClassVar[tuple[str, ...]]  # the shape's keys of a TOML lump table, in order

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if "name" in cls.__dict__:
            SHAPES[cls.name] = cls

    # -- geometry -----------------------------------------------------------
    @abstractmethod
    def closest(self, p: Any) -> tuple[float, np.ndarray, np.ndarray]:
        """``(signed_distance_m, nearest_point_m, normal)`` of the point ``p`` in one go."""

    def signed_distance_m(self, p: Any) -> float:
        """Signed distance from ``p`` to the surface (m): negative inside."""
        return float(self.closest(p)[0])

    def nearest_point_m(self, p: Any) -> np.ndarray:
        """Nearest surface point to ``p`` (m), a 3-vector."""
        return self.closest(p)[1]

    def normal(self, p: Any) -> np.ndarray:
        """Outward unit normal at the surface point nearest to ``p``, a 3-vector."""
        return self.closest(p)[2]

    @property
    @abstractmethod
    def dim(self) -> int:
        """2 if the shape was given with 2-D coordinates, else 3."""

    # -- packing, I/O, validation ------------------------------------------
    @abstractmethod
    def pack_into(self, row: np.ndarray) -> None:
        """Write ``L_KIND`` and the geometry columns of one packed lump row."""

    @abstractmethod
    def params(self) -> dict[str, Any]:
        """The shape's keys of a TOML lump table (without ``shape``)."""

    @classmethod
    @abstractmethod
    def from_params(cls, d: dict[str, Any], where: str) -> Shape:
        """Build from the shape's keys of a lump table (already checked to be known)."""

    @abstractmethod
    def intersects_box(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        """True if the inside of the shape meets the axis-aligned box [lo, hi] (3-vectors)."""

    def overlaps(self, other: Shape) -> bool:
        """True if the insides of two shapes intersect (touching is not overlap)."""
        raise ParameterError(
            f"cannot check overlap between {self.name} and {other.name}; "
            "pass allow_overlap=True")


class _Round(Shape):
    """Shapes that are the set of points within ``radius_m`` of a segment (sphere, capsule)."""

    __slots__ = ()

    @abstractmethod
    def core_m(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(a, b, radius)``: the core segment (a == b for a sphere) and the radius."""

    def intersects_box(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        a, b, r = self.core_m()
        dmin = _minimise_convex(lambda t: _point_box_distance(a + t * (b - a), lo, hi))
        return dmin < r

    def overlaps(self, other: Shape) -> bool:
        if isinstance(other, _Round):
            a1, b1, r1 = self.core_m()
            a2, b2, r2 = other.core_m()
            dmin = _minimise_convex(
                lambda t: _point_segment_distance(a1 + t * (b1 - a1), a2, b2))
            return dmin < r1 + r2
        if isinstance(other, HalfSpace):
            return other.overlaps(self)
        return super().overlaps(other)


class Sphere(_Round):
    """A sphere; with a 2-D centre (or z = 0 and two axes) it is the paper's circle.

    Parameters
    ----------
    center_m : sequence of 2 or 3 floats
        Centre (m); 2 components mean z = 0.
    radius_m : float
        Radius (m), > 0. The paper's lump is 2.0 cm in diameter: 0.010 m.
    """

    __slots__ = ("center_m", "radius_m", "_c")
    name = "sphere"
    kind = KIND_SPHERE
    keys = ("center_m", "radius_m")

    def __init__(self, center_m: Any, radius_m: float) -> None:
        self.center_m = _checks.vector("center_m", center_m)
        self.radius_m = _checks.number("radius_m", radius_m, gt=0.0)
        self._c = _checks.pad3(self.center_m)

    def __repr__(self) -> str:
        return f"Sphere(center_m={list(self.center_m)!r}, radius_m={self.radius_m!r})"

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Sphere) and self.center_m == other.center_m
                and self.radius_m == other.radius_m)

    __hash__ = None  # type: ignore[assignment]

    @property
    def dim(self) -> int:
        return len(self.center_m)

    def closest(self, p: Any):
        return _closest_round(self._c, self.radius_m, _checks.point(p))

    def core_m(self):
        return self._c, self._c, self.radius_m

    def pack_into(self, row: np.ndarray) -> None:
        row[L_KIND] = self.kind
        row[L_CX], row[L_CY], row[L_CZ] = self._c
        row[L_AX] = row[L_AY] = row[L_AZ] = 0.0
        row[L_RADIUS] = self.radius_m

    def params(self) -> dict[str, Any]:
        return {"center_m": list(self.center_m), "radius_m": self.radius_m}

    @classmethod
    def from_params(cls, d: dict[str, Any], where: str) -> Sphere:
        return cls(d["center_m"], d["radius_m"])


class HalfSpace(Shape):
    """A flat wall: the inside is where ``(p - point_m) . normal < 0``.

    Used for the one-axis stiffness experiment (Fig. 10): see :func:`wall`.

    Parameters
    ----------
    point_m : sequence of 2 or 3 floats
        Any point of the wall surface (m).
    normal : sequence of 2 or 3 floats
        Outward normal (pointing out of the wall, toward free space); any
        nonzero length, stored scaled to unit length.
    """

    __slots__ = ("point_m", "normal_vector", "_p", "_n")
    name = "halfspace"
    kind = KIND_HALFSPACE
    keys = ("point_m", "normal")

    def __init__(self, point_m: Any, normal: Any) -> None:
        self.point_m = _checks.vector("point_m", point_m)
        self.normal_vector = _checks.unit("normal", normal)
        self._p = _checks.pad3(self.point_m)
        self._n = _checks.pad3(self.normal_vector)

    def __repr__(self) -> str:
        return f"HalfSpace(point_m={list(self.point_m)!r}, normal={list(self.normal_vector)!r})"

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, HalfSpace) and self.point_m == other.point_m
                and self.normal_vector == other.normal_vector)

    __hash__ = None  # type: ignore[assignment]

    @property
    def dim(self) -> int:
        return max(len(self.point_m), len(self.normal_vector))

    def closest(self, p: Any):
        q = _checks.point(p)
        n = self._n
        d = q - self._p
        s = _dot(d, n)
        return s, q - s * n, n.copy()

    def pack_into(self, row: np.ndarray) -> None:
        row[L_KIND] = self.kind
        row[L_CX], row[L_CY], row[L_CZ] = self._p
        row[L_AX], row[L_AY], row[L_AZ] = self._n
        row[L_RADIUS] = 0.0

    def params(self) -> dict[str, Any]:
        return {"point_m": list(self.point_m), "normal": list(self.normal_vector)}

    @classmethod
    def from_params(cls, d: dict[str, Any], where: str) -> HalfSpace:
        return cls(d["point_m"], d["normal"])

    def intersects_box(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        return bool(np.min((corners - self._p) @ self._n) < 0.0)

    def overlaps(self, other: Shape) -> bool:
        if isinstance(other, _Round):
            a, b, r = other.core_m()
            return min(_dot(a - self._p, self._n), _dot(b - self._p, self._n)) < r
        if isinstance(other, HalfSpace):
            if _dot(self._n, other._n) > -1.0 + 1e-12:
                return True  # non-parallel (or same-facing) walls always intersect
            return _dot(other._p - self._p, self._n) < 0.0
        return super().overlaps(other)


class Capsule(_Round):
    """Points within ``radius_m`` of the segment from ``start_m`` to ``end_m`` (an
    elongated lump; in 2-D a stadium).

    Parameters
    ----------
    start_m, end_m : sequence of 2 or 3 floats
        Ends of the core segment (m); must differ (use :class:`Sphere` otherwise).
    radius_m : float
        Radius (m), > 0.
    """

    __slots__ = ("start_m", "end_m", "radius_m", "_a", "_b", "_c", "_h")
    name = "capsule"
    kind = KIND_CAPSULE
    keys = ("start_m", "end_m", "radius_m")

    def __init__(self, start_m: Any, end_m: Any, radius_m: float) -> None:
        self.start_m = _checks.vector("start_m", start_m)
        self.end_m = _checks.vector("end_m", end_m)
        self.radius_m = _checks.number("radius_m", radius_m, gt=0.0)
        self._a = _checks.pad3(self.start_m)
        self._b = _checks.pad3(self.end_m)
        if np.array_equal(self._a, self._b):
            raise ParameterError(
                f"end_m: must differ from start_m, got {list(self.end_m)!r} (use a sphere)")
        # Packed as midpoint c and half-axis h: the segment is c + t h, t in [-1, 1].
        self._c = 0.5 * (self._a + self._b)
        self._h = 0.5 * (self._b - self._a)

    def __repr__(self) -> str:
        return (f"Capsule(start_m={list(self.start_m)!r}, end_m={list(self.end_m)!r}, "
                f"radius_m={self.radius_m!r})")

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Capsule) and self.start_m == other.start_m
                and self.end_m == other.end_m and self.radius_m == other.radius_m)

    __hash__ = None  # type: ignore[assignment]

    @property
    def dim(self) -> int:
        return max(len(self.start_m), len(self.end_m))

    def closest(self, p: Any):
        q = _checks.point(p)
        c, h = self._c, self._h
        t = _dot(q - c, h) / _dot(h, h)
        t = min(1.0, max(-1.0, t))
        return _closest_round(c + t * h, self.radius_m, q)

    def core_m(self):
        return self._a, self._b, self.radius_m

    def pack_into(self, row: np.ndarray) -> None:
        row[L_KIND] = self.kind
        row[L_CX], row[L_CY], row[L_CZ] = self._c
        row[L_AX], row[L_AY], row[L_AZ] = self._h
        row[L_RADIUS] = self.radius_m

    def params(self) -> dict[str, Any]:
        return {"start_m": list(self.start_m), "end_m": list(self.end_m),
                "radius_m": self.radius_m}

    @classmethod
    def from_params(cls, d: dict[str, Any], where: str) -> Capsule:
        return cls(d["start_m"], d["end_m"], d["radius_m"])

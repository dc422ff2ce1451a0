"""The schema of a tissue case (TOML file, trainer upload): structure and types only.

Keys, types, array lengths and finiteness are checked here, by pydantic
(:class:`palpsim.params.schema.StrictModel`: strict, extra keys forbidden); the
ranges and the geometry (radius > 0, a unit axis, overlap, the workspace) by the
domain classes built from it (:meth:`palpsim.tissue.Tissue.from_dict`).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from ..params.schema import StrictModel

__all__ = ["BedSchema", "CaseSchema", "InclusionSchema", "LayerSchema", "LumpSchema",
           "MAX_LUMPS", "MAX_SOFT_REGIONS", "SoftRegionSchema"]

MAX_LUMPS = 16
MAX_SOFT_REGIONS = 8

MAX_EXTENT_M = 1.0
"""Largest coordinate or radius of a case (m): the workspace is 50 mm, a metre is
beyond any case, and a bound keeps absurd values (1e300) out of the geometry."""
MAX_STIFFNESS_N_PER_M = 1e7
"""Largest stiffness a case may name (N/m), far above anything renderable; the
stability guard refuses much less."""

Point = Annotated[list[Annotated[float, Field(ge=-MAX_EXTENT_M, le=MAX_EXTENT_M)]],
                  Field(min_length=2, max_length=3)]
"""A point (m): 2 components mean z = 0."""
Direction = Annotated[list[Annotated[float, Field(ge=-1e6, le=1e6)]],
                      Field(min_length=2, max_length=3)]
"""A direction (any nonzero length): 2 components mean z = 0."""
Radius = Annotated[float, Field(le=MAX_EXTENT_M)]
Stiffness = Annotated[float, Field(le=MAX_STIFFNESS_N_PER_M)]


class SoftRegionSchema(StrictModel):
    axis: Direction
    half_angle_rad: float
    normal_stiffness_n_per_m: Stiffness


class _LumpBase(StrictModel):
    normal_stiffness_n_per_m: Stiffness
    tangential_stiffness_n_per_m: Stiffness = 0.0
    soft_regions: Annotated[list[SoftRegionSchema], Field(max_length=MAX_SOFT_REGIONS)] = []
    name: Annotated[str, Field(max_length=64)] = ""
    friction_coefficient: Annotated[float, Field(le=100.0)] = 0.0
    proxy: bool = False


class SphereLump(_LumpBase):
    shape: Literal["sphere"]
    center_m: Point
    radius_m: Radius


class HalfSpaceLump(_LumpBase):
    shape: Literal["halfspace"]
    point_m: Point
    normal: Direction


class CapsuleLump(_LumpBase):
    shape: Literal["capsule"]
    start_m: Point
    end_m: Point
    radius_m: Radius


class MeshLumpSchema(_LumpBase):
    """A closed mesh from a file, or an irregular lump generated from a seed."""

    shape: Literal["mesh"]
    center_m: Point
    file: Annotated[str, Field(max_length=4096)] | None = None
    scale: Annotated[float, Field(gt=0.0, le=1e3)] = 1.0
    generate: Literal["lobulated", "spiculated"] | None = None
    radius_m: Annotated[float, Field(gt=0.0, le=0.05)] = 0.0075
    seed: Annotated[int, Field(ge=0, le=2**31)] = 0


LumpSchema = Annotated[SphereLump | HalfSpaceLump | CapsuleLump | MeshLumpSchema,
                       Field(discriminator="shape")]


MAX_LAYERS = 8
MAX_INCLUSIONS = 8
Vector3 = Annotated[list[Annotated[float, Field(ge=-MAX_EXTENT_M, le=MAX_EXTENT_M)]],
                    Field(min_length=3, max_length=3)]
Modulus = Annotated[float, Field(le=1e9)]


class LayerSchema(StrictModel):
    thickness_m: Radius
    material: str | None = None
    modulus_5_pa: Modulus | None = None
    modulus_20_pa: Modulus | None = None
    name: Annotated[str, Field(max_length=64)] = ""


class InclusionSchema(StrictModel):
    center_m: Vector3
    semi_axes_m: Vector3
    material: str | None = None
    modulus_5_pa: Modulus | None = None
    modulus_20_pa: Modulus | None = None
    tether_compliance_m_per_n: Annotated[float, Field(le=1.0)] = 0.0
    name: Annotated[str, Field(max_length=64)] = ""


class BedSchema(StrictModel):
    """Tissue with depth (palpsim.tissue.depth): layers top first, inclusions."""

    layers: Annotated[list[LayerSchema], Field(min_length=1, max_length=MAX_LAYERS)]
    inclusions: Annotated[list[InclusionSchema], Field(max_length=MAX_INCLUSIONS)] = []
    surface_z_m: Radius = 0.0
    fingertip_radius_m: Radius = 0.008
    tangential_stiffness_n_per_m: Stiffness = 500.0
    friction_coefficient: Annotated[float, Field(le=100.0)] = 0.4
    level_bounds_m: Annotated[list[Radius], Field(min_length=2, max_length=2)] = [0.005, 0.010]


class CaseSchema(StrictModel):
    """A tissue case: ``description``, ``allow_overlap``, up to 16 ``lumps`` and an
    optional ``bed`` (tissue with depth, 3 axes)."""

    description: Annotated[str, Field(max_length=1000)] = ""
    allow_overlap: bool = False
    lumps: Annotated[list[LumpSchema], Field(max_length=MAX_LUMPS)] = []
    bed: BedSchema | None = None

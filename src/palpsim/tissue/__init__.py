"""Virtual lumps and tissue: geometry, nearest point, stiffness law (Takaiwa 2014, Eq. 4-5).

Reference path: ``Tissue.force_n(p)``. Compiled path for the closed-loop
kernel: ``lumps, regions = tissue.pack()`` then
``reaction_force(lumps, regions, x_m, y_m, z_m, out)``. See docs/tissue.md.
"""

from . import kernel
from .geometry import SHAPES, Capsule, HalfSpace, Shape, Sphere
from .kernel import penetration_depth, reaction_force
from .model import (
    DEFAULT_HALF_RANGE_M,
    Lump,
    SoftRegion,
    Tissue,
    dumps_tissue,
    load_tissue,
    save_tissue,
    stiffness_law_n,
)
from .presets import depth_case, paper_collapse, paper_lump, wall

__all__ = [
    "DEFAULT_HALF_RANGE_M", "SHAPES", "depth_case", "Capsule", "HalfSpace", "Lump", "Shape",
    "SoftRegion",
    "Sphere", "Tissue", "dumps_tissue", "kernel", "load_tissue", "paper_collapse",
    "paper_lump", "penetration_depth", "reaction_force", "save_tissue", "stiffness_law_n",
    "wall",
]

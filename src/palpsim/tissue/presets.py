"""Tissue cases of the paper's experiments (Takaiwa 2014, Fig. 10 and 11)."""

from __future__ import annotations

import math

from palpsim.params import ParameterError

from . import _checks
from .geometry import HalfSpace, Sphere
from .model import Lump, SoftRegion, Tissue

PAPER_LUMP_RADIUS_M = 0.010  # circle of 2.0 cm diameter (Fig. 11)
PAPER_LUMP_KN_N_PER_M = 2000.0  # Kn = 2 N/mm, Kt = 0 (Fig. 11a)
PAPER_COLLAPSE_KN_N_PER_M = 1000.0  # Kn = 1 N/mm in one area (Fig. 11b)


def paper_lump(center_m: tuple[float, float] = (0.0, 0.0),
               normal_stiffness_n_per_m: float = PAPER_LUMP_KN_N_PER_M) -> Tissue:
    """The lump-trace case, Fig. 11a: a 2.0 cm circle, Kn = 2000 N/m, Kt = 0.

    Parameters
    ----------
    center_m : (float, float)
        Centre (m); default mid-stroke on both axes, so that the circle sits
        well inside the 50 mm x 50 mm workspace.
    normal_stiffness_n_per_m : float
        Kn (N/m); the paper's 2000 N/m by default (the rendering comparison traces
        the same circle at other stiffnesses).
    """
    k = float(normal_stiffness_n_per_m)
    return Tissue(lumps=(Lump(Sphere(center_m, PAPER_LUMP_RADIUS_M), k, 0.0,
                              name="paper lump"),),
                  description=f"Takaiwa 2014 Fig. 11a: 2.0 cm circle, Kn = {k / 1e3:g} N/mm, "
                              "Kt = 0")


def paper_collapse(center_m: tuple[float, float] = (0.0, 0.0),
                   axis: tuple[float, float] = (0.0, 1.0),
                   half_angle_rad: float = math.pi / 4.0) -> Tissue:
    """The collapse case, Fig. 11b: as :func:`paper_lump` with Kn = 1000 N/m over one arc.

    Parameters
    ----------
    center_m : (float, float)
        Centre (m).
    axis : (float, float)
        Direction of the soft arc's middle (default +y, the side away from
        the operator's wrist; the paper does not say which area).
    half_angle_rad : float
        Half-width of the arc (rad); default pi/4, a quarter of the circle
        (assumed: the paper shows "one area").
    """
    soft = SoftRegion(axis, half_angle_rad, PAPER_COLLAPSE_KN_N_PER_M)
    return Tissue(lumps=(Lump(Sphere(center_m, PAPER_LUMP_RADIUS_M), PAPER_LUMP_KN_N_PER_M,
                              0.0, (soft,), name="paper collapse"),),
                  description="Takaiwa 2014 Fig. 11b: as Fig. 11a with Kn = 1 N/mm on one arc")


def wall(position_m: float = 0.0, axis: int = 0,
         stiffness_n_per_m: float = 1000.0) -> Tissue:
    """A flat wall for the one-axis stiffness experiment (Fig. 10).

    Parameters
    ----------
    position_m : float
        Wall surface coordinate (m) on ``axis``; the inside is ``p[axis] > position_m``
        and the force there is ``-stiffness_n_per_m * (p[axis] - position_m)``.
    axis : int
        0 (x), 1 (y) or 2 (z).
    stiffness_n_per_m : float
        K (N/m): the paper uses 1000 and 2000 N/m (3000 N/m was unstable).
    """
    if axis not in (0, 1, 2):
        raise ParameterError(f"axis: must be 0, 1 or 2, got {axis!r}")
    pos = _checks.number("position_m", position_m)
    dim = max(2, axis + 1)
    point = [0.0] * dim
    normal = [0.0] * dim
    point[axis] = pos
    normal[axis] = -1.0  # outward normal points to free space, p[axis] < position
    return Tissue(lumps=(Lump(HalfSpace(point, normal), stiffness_n_per_m, 0.0,
                              name="wall"),),
                  description=f"Takaiwa 2014 Fig. 10: wall on axis {axis} at {pos:g} m, "
                              f"K = {stiffness_n_per_m:g} N/m")


def depth_case():
    """The 3-axis default case: a fixed carcinoma 15 mm across, its centre 20 mm deep, in a
    40 mm layered breast (:func:`palpsim.tissue.depth.breast_bed`)."""
    from .depth import breast_bed, deep_carcinoma
    from .model import Tissue

    return Tissue(bed=breast_bed((deep_carcinoma(),)),
                  description="a 15 mm carcinoma 20 mm deep in a 40 mm breast (3 axes)")

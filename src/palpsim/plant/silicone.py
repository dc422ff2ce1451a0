"""The silicone breast model between finger and platform, as a linear contact.

The paper's operator feels the platform through a silicone breast model mounted on
it (Fig. 1b). With ``breast_model.contact = "silicone"`` the fingertip is a mass of
its own (``operator.finger_mass_kg``), held by the hand's impedance (k_h, b_h) and
resting on the silicone, which joins it to the platform:

    m_h xf'' = f_free - k_h xf - b_h xf' - f_s,     f_s = k_s (xf - x) + b_s (xf' - x')
    m   x''  = fg + f_s - b x' + friction + end stops

The silicone's stiffness k_s is that of the fingertip's contact at the resting
preload F0, linearised there (the finger sticks; slip is not modelled):

- normal (the z axis): a rigid sphere of the fingertip's radius R indenting a layer
  of thickness h bonded to the platform, Hertz with Dimitriadis et al. (2002)'s
  finite-thickness factor for a bonded, nearly incompressible layer,
  F = (4/3) E* sqrt(R) d^1.5 (1 + 1.133 c + 1.283 c^2 + 0.769 c^3 + 0.0975 c^4),
  E* = E / (1 - nu^2), c = sqrt(R d) / h; k_n = dF/dd at F0;
- tangential (x, y): Mindlin (1949; Johnson 1985, Contact Mechanics, Sec. 7.2)
  for a stuck circular contact of radius a on a half-space, 8 G a / (2 - nu), plus
  the simple shear of the layer under the contact, G pi a^2 / h: the sum is exact
  in both limits (a << h: the half-space; a >> h: the thin layer) and an
  assumption between them (docs/breast_model.md).

The damping is viscous, b_s = eta k_s / (2 pi f_ref), matching the silicone's loss
factor eta at the reference frequency f_ref.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from scipy.optimize import brentq

from ..params import ParameterError
from ..params.sets import BreastModelParams

# Dimitriadis et al. (2002), Biophys. J. 82, eq. 12: bonded sample, nu = 0.5
_BONDED = (1.0, 1.133, 1.283, 0.769, 0.0975)


@dataclass(frozen=True)
class SiliconeContact:
    """The linear contact of the fingertip on the silicone at the preload."""

    indentation_m: float
    contact_radius_m: float
    normal_stiffness_n_per_m: float
    tangential_stiffness_n_per_m: float
    normal_damping_n_s_per_m: float
    tangential_damping_n_s_per_m: float


def hertz_layer_force_n(bm: BreastModelParams, indentation_m: float) -> float:
    """Normal force (N) of the fingertip at ``indentation_m`` into the bonded layer."""
    d = max(indentation_m, 0.0)
    r = bm.fingertip_radius_m
    e_star = bm.youngs_modulus_pa / (1.0 - bm.poisson_ratio ** 2)
    chi = math.sqrt(r * d) / bm.thickness_m
    factor = sum(c * chi ** i for i, c in enumerate(_BONDED))
    return 4.0 / 3.0 * e_star * math.sqrt(r) * d ** 1.5 * factor


@functools.lru_cache(maxsize=64)
def silicone_contact(bm: BreastModelParams) -> SiliconeContact:
    """Stiffness and damping of the fingertip on the silicone at ``bm.preload_force_n``."""
    f0, r, h = bm.preload_force_n, bm.fingertip_radius_m, bm.thickness_m
    if hertz_layer_force_n(bm, h) < f0:
        raise ParameterError(
            f"breast_model: the {f0:g} N preload (preload_force_n) would press the fingertip "
            f"through the whole {h * 1e3:g} mm silicone (thickness_m) of "
            f"{bm.youngs_modulus_pa / 1e3:g} kPa (youngs_modulus_pa): a stiffer or thicker "
            "silicone, or a lighter preload")
    d0 = brentq(lambda d: hertz_layer_force_n(bm, d) - f0, 1e-12, h, xtol=1e-15, rtol=1e-12)
    step = 1e-4 * d0
    k_n = (hertz_layer_force_n(bm, d0 + step) - hertz_layer_force_n(bm, d0 - step)) / (2 * step)
    a = math.sqrt(r * d0)
    g = bm.youngs_modulus_pa / (2.0 * (1.0 + bm.poisson_ratio))
    k_t = 8.0 * g * a / (2.0 - bm.poisson_ratio) + g * math.pi * a * a / h
    to_damping = bm.loss_factor / (2.0 * math.pi * bm.loss_reference_hz)
    return SiliconeContact(d0, a, k_n, k_t, k_n * to_damping, k_t * to_damping)

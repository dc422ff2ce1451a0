"""Linear side of the rendering methods: the design rule and the Z-width per method.

The rendering methods (:data:`palpsim.params.RENDERING_METHODS`) are linear laws except
the passivity controller; :func:`palpsim.analysis.stability.rendering_law` says what
stiffness and damping each puts into the sampled-data loop, and
:func:`palpsim.analysis.stability.linear_stiffness_limit` (the trainer's guard) uses it.

**Design rule** (:func:`design_rendering`), one rule for every controller rate, applied
by ``palpsim rendering-compare`` at each rate it compares and written into the preset
for the paper's 5 ms:

* ``damped``: the contact damper B_c is the damping at the peak of the linear Z-width
  (the largest linear stiffness limit over B on :data:`DAMPING_GRID_N_S_PER_M`). The
  cylinder's own velocity damping Kv (about 103 N s/m at mid-stroke) is what the
  observer and the viscous compensation cancel; keeping all of it in contact is past
  the peak at 5 ms (the damper acts through the same lagging force loop), so the rule
  keeps the part of it that helps;
* ``coupling``: the device side of the coupling is the same point, bc = B_c and kc the
  linear limit there: the stiffest spring the device renders with that damper;
* ``paper``, ``passivity``: nothing to choose (the passivity damper's cap stays as
  configured).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..params import RENDERING_METHODS, DeviceConfig, ParameterError, RenderingParams
from .stability import linear_stiffness_limit

DAMPING_GRID_N_S_PER_M = tuple(float(b) for b in np.arange(0.0, 300.1, 5.0))
"""Contact damping values the design rule and the linear Z-width scan (N s/m)."""

Z_WIDTH_PARAMETER = {
    "paper": None,
    "damped": "contact_damping_n_s_per_m",
    "coupling": "coupling_damping_n_s_per_m",
    "passivity": "passivity_max_damping_n_s_per_m",
}
"""The damping parameter each method's Z-width map varies (``paper`` has none: it is
the B = 0 edge of the ``damped`` map)."""


def with_method(cfg: DeviceConfig, method: str, **rendering) -> DeviceConfig:
    """``cfg`` rendering with ``method`` (and any other ``[rendering]`` values)."""
    if method not in RENDERING_METHODS:
        raise ParameterError(f"rendering.method: {method!r} is not one of "
                             f"{', '.join(RENDERING_METHODS)}")
    return cfg.replace(rendering=cfg.rendering.replace(method=method, **rendering))


def at_period(cfg: DeviceConfig, period_s: float) -> DeviceConfig:
    """``cfg`` with the controller period ``period_s`` (every other value as it is)."""
    return cfg.replace(controller=cfg.controller.replace(control_period_s=float(period_s)))


def damped_z_width(cfg: DeviceConfig,
                   damping_n_s_per_m: Sequence[float] = DAMPING_GRID_N_S_PER_M) -> np.ndarray:
    """Linear stiffness limit (N/m) of the ``damped`` law at each contact damping."""
    return linear_z_width(cfg, "damped", damping_n_s_per_m)


def design_rendering(cfg: DeviceConfig) -> RenderingParams:
    """The rendering values the design rule (module doc) gives at ``cfg``'s rate: the
    peak of the linear Z-width on :data:`DAMPING_GRID_N_S_PER_M`, found on every fourth
    grid value and then on the grid values around the best of those."""
    grid = np.asarray(DAMPING_GRID_N_S_PER_M)
    coarse = np.arange(0, len(grid), 4)
    lim = damped_z_width(cfg, grid[coarse])
    i = int(coarse[int(np.argmax(lim))])
    fine = np.arange(max(0, i - 3), min(len(grid), i + 4))
    lim = damped_z_width(cfg, grid[fine])
    i = int(fine[int(np.argmax(lim))])
    b, k = float(grid[i]), float(np.max(lim))
    return cfg.rendering.replace(contact_damping_n_s_per_m=b, coupling_damping_n_s_per_m=b,
                                 coupling_stiffness_n_per_m=k)


def designed(cfg: DeviceConfig) -> DeviceConfig:
    """``cfg`` with :func:`design_rendering`'s values (the method as configured)."""
    rd = design_rendering(cfg)
    return cfg.replace(rendering=rd)


def linear_z_width(cfg: DeviceConfig, method: str,
                   damping_n_s_per_m: Sequence[float]) -> np.ndarray | None:
    """Linear stiffness limit (N/m) of ``method`` at each value of its Z-width parameter
    (:data:`Z_WIDTH_PARAMETER`); None for ``passivity``, which is not linear, and a
    single value for ``paper``."""
    key = Z_WIDTH_PARAMETER[method]
    if method == "passivity":
        return None
    if key is None:
        return np.array([linear_stiffness_limit(with_method(cfg, method))])
    return np.array([linear_stiffness_limit(with_method(cfg, method, **{key: float(b)}))
                     for b in damping_n_s_per_m])

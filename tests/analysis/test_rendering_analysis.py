"""The linear side of the rendering methods: each law in the loop, the design rule and
the preset's values (issue 15)."""

from __future__ import annotations

import numpy as np
import pytest

from palpsim.analysis.models import build_loop
from palpsim.analysis.rendering import (
    DAMPING_GRID_N_S_PER_M,
    at_period,
    damped_z_width,
    design_rendering,
    linear_z_width,
    with_method,
)
from palpsim.analysis.stability import (
    contact_operating_point,
    linear_stiffness_limit,
    max_stable_stiffness,
    rendering_law,
)
from palpsim.params import preset


def test_each_law_is_what_the_loop_sees():
    cfg = preset()
    rd = cfg.rendering
    assert rendering_law(with_method(cfg, "paper"))(3000.0) == (3000.0, 0.0)
    assert rendering_law(with_method(cfg, "passivity"))(3000.0) == (3000.0, 0.0)
    assert rendering_law(with_method(cfg, "damped"))(3000.0) == \
        (3000.0, rd.contact_damping_n_s_per_m)
    k, b = rendering_law(with_method(cfg, "coupling"))(3000.0)
    kc, bc = rd.coupling_stiffness_n_per_m, rd.coupling_damping_n_s_per_m
    assert k == pytest.approx(3000.0 * kc / (3000.0 + kc))
    assert b == pytest.approx(bc * 3000.0 / (3000.0 + kc))


def test_the_damped_limit_is_the_loops_with_that_damper():
    """linear_stiffness_limit of 'damped' is max_stable_stiffness with the damper, at the
    probe's contact point: an independent path through the loop's matrices."""
    cfg = with_method(preset(), "damped", contact_damping_n_s_per_m=40.0)
    lim = linear_stiffness_limit(cfg)
    f, x = contact_operating_point(cfg, lim)
    loop = build_loop(cfg, force_n=f, position_m=x)
    assert lim == pytest.approx(max_stable_stiffness(loop, 40.0), rel=2e-2)
    assert loop.spectral_radius(0.98 * lim, 40.0) < 1.0 < loop.spectral_radius(1.05 * lim, 40.0)


def test_the_design_rule_takes_the_peak_of_the_linear_z_width():
    for period in (0.005, 0.001):
        cfg = at_period(preset(), period)
        rd = design_rendering(cfg)
        grid = np.asarray(DAMPING_GRID_N_S_PER_M)
        lim = damped_z_width(cfg, grid)
        assert rd.contact_damping_n_s_per_m == grid[int(np.argmax(lim))]
        assert rd.coupling_damping_n_s_per_m == rd.contact_damping_n_s_per_m
        assert rd.coupling_stiffness_n_per_m == pytest.approx(lim.max(), rel=1e-9)
        # a peak, not an edge: damping raises the limit, too much lowers it again
        assert lim[0] < lim.max() and lim[-1] < lim.max()


def test_the_preset_carries_the_design_rules_values_at_5_ms():
    cfg = preset()
    rd = design_rendering(cfg)
    assert cfg.rendering.method == "paper"  # the paper's law stays the default
    assert cfg.rendering.contact_damping_n_s_per_m == rd.contact_damping_n_s_per_m
    assert cfg.rendering.coupling_damping_n_s_per_m == rd.coupling_damping_n_s_per_m
    assert cfg.rendering.coupling_stiffness_n_per_m == pytest.approx(
        rd.coupling_stiffness_n_per_m, abs=1.0)


def test_z_width_per_method():
    cfg = preset()
    b = (0.0, 55.0)
    damped = linear_z_width(cfg, "damped", b)
    assert damped[1] > 1.5 * damped[0]  # the damper widens the stable region
    assert linear_z_width(cfg, "paper", b)[0] == pytest.approx(damped[0])
    assert linear_z_width(cfg, "passivity", b) is None  # nonlinear: the simulator's
    coupling = linear_z_width(cfg, "coupling", b)
    assert coupling.shape == (2,)

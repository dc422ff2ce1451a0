"""The rendering methods on the nonlinear simulator (issue 15): a method that reaches the
targets, one known to be unstable detected as such, the measurements' physics."""

from __future__ import annotations

import numpy as np
import pytest

from palpsim.analysis.rendering import at_period, designed, with_method
from palpsim.experiments import lump_trace
from palpsim.experiments import rendering as er
from palpsim.params import preset

pytestmark = pytest.mark.slow  # simulates the rendering methods


def _pair(period_s):
    d = designed(at_period(preset(), period_s))
    return [with_method(d, "damped"), with_method(d, "paper")]


def test_damped_renders_6_n_per_mm_at_1_khz_and_the_paper_law_does_not():
    cfgs = _pair(0.001)
    felt, ok = er.felt_stiffness_n_per_mm(cfgs, 6000.0)
    assert ok[0] and not ok[1]  # the paper's law at 6 N/mm oscillates: detected
    assert felt[0] == pytest.approx(6.0, rel=0.10)
    tr = er.trace(cfgs, 6000.0, lump_trace.Scenario(laps=0.75))
    assert tr.stable[0] and not tr.stable[1]
    assert tr.radius_error_mm[0] <= 0.5
    # a passive display puts no energy out; the oscillating one does
    assert tr.energy_out_j[0] < 0.0 < tr.energy_out_j[1]


def test_damped_limit_at_5_ms_is_at_least_4_n_per_mm_and_twice_the_papers():
    lim = er.stiffness_limits(_pair(0.005), er.QUICK_K_GRID_N_PER_M, n_refine=2)
    damped, paper = lim.limit_n_per_m
    assert damped >= 4000.0
    assert 1500.0 < paper < 3000.0  # the paper: 2 N/mm rendered, 3 N/mm unstable
    assert damped > 1.8 * paper


def test_felt_stiffness_leaves_out_the_force_clamp():
    """Past the controller's force clamp the cylinder pushes no harder and the wall gives,
    whatever the method: the felt-stiffness fit stops at the clamp. With the clamp at 5 N
    a 6 N/mm wall saturates at about 0.8 mm of the press's 1.5 mm."""
    from palpsim.experiments.stiffness import Scenario, press_operator
    from palpsim.simulate.run import SETTLE_S, simulate_batch
    from palpsim.tissue import wall

    cfg = _pair(0.001)[0]
    cfg = cfg.replace(controller=cfg.controller.replace(force_limit_n=5.0))
    lo, hi = er.demand_clamp_n(cfg)
    assert (lo, hi) == (-5.0, 5.0)
    felt, ok = er.felt_stiffness_n_per_mm([cfg], 6000.0)
    assert ok[0]
    assert felt[0] == pytest.approx(6.0, rel=0.10)
    # the same press fitted over every sample deeper than 0.2 mm feels much softer
    sc = Scenario()
    rec = simulate_batch([cfg], sc.duration_s, press_operator(cfg, sc, sc.push_duration_s),
                         wall(sc.wall_position_m, 0, 6000.0), settle_s=SETTLE_S)
    x, f = rec["encoder_position_m"][:, 0], rec["force_sensor_n"][:, 0]
    deep = x > sc.wall_position_m + er.FELT_MIN_DEPTH_M
    assert np.min(rec["force_demand_n"][:, 0]) == pytest.approx(lo)  # it saturated
    assert np.polyfit(x[deep], f[deep], 1)[0] / 1e3 < 0.8 * felt[0]


def test_free_space_resistance_sees_a_damper_and_no_method_thickens_it():
    """The resistance measure finds 10 N s/m of uncompensated damping as about 0.5 N at
    50 mm/s; the methods, identical out of contact, measure alike."""
    d = designed(at_period(preset(), 0.005))
    thick = d.replace(mechanics=d.mechanics.replace(
        viscous_damping_n_s_per_m=d.mechanics.viscous_damping_n_s_per_m + 10.0))
    cfgs = [with_method(d, m) for m in ("paper", "damped", "passivity", "coupling")]
    fs = er.free_space(cfgs + [thick])
    res = fs.resistance_n
    assert np.ptp(res[:4]) < 0.02
    assert res[4] - res[0] == pytest.approx(10.0 * 0.05, rel=0.25)


def test_buzz_and_energy_on_known_signals():
    dt = 1e-3
    t = np.arange(2000) * dt
    slow = np.stack([np.sin(2 * np.pi * 1.0 * t), np.zeros_like(t)], axis=1)
    fast = 0.01 * np.stack([np.sin(2 * np.pi * 120.0 * t), np.zeros_like(t)], axis=1)
    # a 1 Hz motion leaks (pi f / cutoff)^2 / 6 of itself through the moving-average
    # high-pass (0.2 % here)
    assert er.buzz_rms_n(slow, dt) < 0.003
    assert er.buzz_rms_n(slow + fast, dt) == pytest.approx(0.01 / np.sqrt(2), rel=0.05)
    # a spring pressed and released at rest puts out nothing; a force along the motion
    # (the device pushing the finger) is energy out
    v = np.stack([np.cos(t), np.zeros_like(t)], axis=1)
    assert er.energy_out_j(-v, v, dt) == pytest.approx(np.sum(v[:, 0] ** 2) * dt)

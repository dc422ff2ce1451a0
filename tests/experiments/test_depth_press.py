"""The z axis in the closed loop: it holds its own weight, Kt is felt through the
friction proxy, and pressing to three depths shows a deep inclusion at the deep level
and not at the light one (issue 16's done-when, the full press)."""

from __future__ import annotations

import numpy as np
import pytest

from palpsim.experiments import depth as exp
from palpsim.layout import GRAVITY_M_PER_S2
from palpsim.operator import Hold, Press
from palpsim.params import ParameterError, preset, three_axis
from palpsim.simulate.run import simulate, simulate_batch
from palpsim.targets.verdicts import STIFFNESS_WEBER_FRACTION
from palpsim.tissue import Tissue
from palpsim.tissue.depth import breast_bed

pytestmark = pytest.mark.slow  # runs the depth press


def test_three_axis_holds_its_weight_and_x_y_carry_the_z_stage():
    cfg = three_axis()
    assert cfg.n_axes == 3
    assert cfg.controller.mass_compensation_kg == pytest.approx(
        preset().controller.mass_compensation_kg + cfg.mechanics.z_stage_mass_kg)
    r = simulate(cfg, 1.5, operator=Hold(position_m=(0.0, 0.0, 0.0), grip=False), seed=2)
    z = r.channels["position_m"][:, 2]
    assert np.max(np.abs(z)) < 2e-4  # no sag: the weight is compensated
    fg = r.channels["generation_force_n"][-50:, 2].mean()
    assert fg == pytest.approx(cfg.mechanics.moving_mass_kg * GRAVITY_M_PER_S2, abs=0.05)
    # without the weight compensation the finger (stiffness k) carries the weight:
    # the platform sinks by m g / k
    ct = cfg.controller.replace(z_mass_compensation_kg=0.0)
    r0 = simulate(cfg.replace(controller=ct), 1.5,
                  operator=Hold(position_m=(0.0, 0.0, 0.0), grip=False), seed=2)
    sag = cfg.mechanics.moving_mass_kg * GRAVITY_M_PER_S2 / cfg.operator.finger_stiffness_n_per_m
    assert r0.channels["position_m"][-100:, 2].mean() == pytest.approx(-sag, rel=0.05)


def test_press_needs_three_axes():
    with pytest.raises(ParameterError, match="n_axes = 3"):
        simulate(preset(), 0.1, operator=Press())


def test_kt_changes_the_tangential_force_in_the_loop():
    """A stroke of 5 mm along x while pressed 7.5 mm: with Kt = 0 the device renders no x
    force; with Kt > 0 the proxy sticks then slides, so the x force reaches mu Fn."""
    op = Press(depths_m=(0.0075,), ramp_s=1.0, hold_s=1.0, slide_m=0.005)
    cfg = three_axis()
    t0 = Tissue(bed=breast_bed(tangential_stiffness_n_per_m=0.0))
    t1 = Tissue(bed=breast_bed(tangential_stiffness_n_per_m=800.0, friction_coefficient=0.4))
    rec = simulate_batch([cfg, cfg], op.duration_s, operator=op, tissue=t0,
                         tissues=[t0, t1], seed=4)
    t = rec.time_s
    sliding = (t > op.ramp_s + 0.5) & (t < op.ramp_s + op.hold_s)
    fr = rec.channels["reference_force_n"]
    assert np.all(fr[:, 0, 0] == 0.0)
    fx, fz = fr[sliding, 0, 1], fr[sliding, 2, 1]
    assert np.all(fx < 0.0)  # against the stroke (+x)
    np.testing.assert_allclose(-fx, 0.4 * fz, rtol=0.02)  # on the friction cone


def test_the_deep_inclusion_shows_at_the_deep_level_not_the_light_one():
    res = exp.run()
    levels = [r["level"] for r in res["rows"]]
    assert levels == ["light", "medium", "deep"]
    light, deep = res["rows"][0], res["rows"][2]
    assert deep["stiffness_contrast"] >= STIFFNESS_WEBER_FRACTION > light["stiffness_contrast"]
    assert exp.shows_deep_not_light(res)
    # the device's curves agree with the rendered law's verdict at both ends
    assert deep["law_perceptible"] and not light["law_perceptible"]
    for r in res["rows"]:
        assert r["force_n"] > r["reference_force_n"] > 0.0


def test_the_third_axis_values_do_not_touch_a_two_axis_run():
    """The z stage's mass and the z weight compensation are read by 3-axis runs only: a
    2-axis recording is bit-identical whatever they are (the paper's results unchanged)."""
    from palpsim.simulate.scenario import default_scenario

    base = preset()
    other = base.replace(
        mechanics=base.mechanics.replace(z_stage_mass_kg=7.0),
        controller=base.controller.replace(z_mass_compensation_kg=3.0))
    sc = default_scenario()
    a, b = (simulate(c, 1.5, operator=sc.operator, tissue=sc.tissue, seed=5).channels
            for c in (base, other))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_the_verdict_holds_across_the_assumed_values():
    """The tissue law shows the deep carcinoma at the deep press and not at the light one
    with each assumed value (fingertip radius, fat and breast thickness, skin modulus) at
    either end of its range."""
    rows = exp.assumption_sensitivity()
    assert len(rows) == 2 * len(exp.ASSUMED)
    assert all(r["deep_not_light"] for r in rows), rows
    radius = [r["contrasts"][2] for r in rows if r["assumption"].startswith("fingertip")]
    assert radius[0] < radius[1]  # a broader finger reaches deeper


def test_the_linear_model_of_a_three_axis_x_axis_carries_the_z_stage():
    from palpsim.analysis.models import PlantModel

    two, three = PlantModel.from_config(preset()), PlantModel.from_config(three_axis())
    assert three.mass_kg == pytest.approx(two.mass_kg + three_axis().mechanics.z_stage_mass_kg)

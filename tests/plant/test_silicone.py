"""The silicone breast model in series (palpsim.plant.silicone): its contact against
closed forms, its place in the plant constants, and what it refuses.

The closed-loop dynamics with the silicone are checked against an independent SciPy
integration in tests/plant/test_plant_vs_textbook.py, and the linear model against the
simulated stiffness limit in tests/analysis/test_silicone_analysis.py.
"""

import math

import numpy as np
import pytest

from palpsim.layout import (
    PC_FINGER_MASS,
    PC_INV_FINGER_MASS,
    PC_INV_MASS,
    PC_INV_MASS_XY3,
    PC_K_SIL,
    PC_K_SIL_Z,
)
from palpsim.params import ParameterError, in_series, preset, three_axis
from palpsim.plant.hifi import axis_plant_consts, plant_consts
from palpsim.plant.silicone import hertz_layer_force_n, silicone_contact


def test_contact_sits_at_the_preload_with_the_hertz_derivative():
    bm = preset().breast_model
    c = silicone_contact(bm)
    assert hertz_layer_force_n(bm, c.indentation_m) == pytest.approx(bm.preload_force_n,
                                                                      rel=1e-9)
    assert c.contact_radius_m == pytest.approx(math.sqrt(bm.fingertip_radius_m
                                                         * c.indentation_m))
    # dF/dd of F = 4/3 E* sqrt(R) d^1.5 f(chi), chi = sqrt(R d) / h, written out
    e_star = bm.youngs_modulus_pa / (1 - bm.poisson_ratio ** 2)
    r, h, d = bm.fingertip_radius_m, bm.thickness_m, c.indentation_m
    chi = math.sqrt(r * d) / h
    coef = (1.0, 1.133, 1.283, 0.769, 0.0975)
    f = sum(k * chi ** i for i, k in enumerate(coef))
    df = sum(i * k * chi ** (i - 1) for i, k in enumerate(coef) if i)
    k_n = 2 * e_star * c.contact_radius_m * f + \
        4 / 3 * e_star * math.sqrt(r) * d ** 1.5 * df * chi / (2 * d)
    assert c.normal_stiffness_n_per_m == pytest.approx(k_n, rel=1e-6)


def test_thick_layer_gives_hertz_and_mindlins_ratio():
    """A layer much thicker than the contact is a half-space: Hertz's force, and
    Mindlin's tangential over normal stiffness 2 (1 - nu) / (2 - nu) (Johnson 1985)."""
    bm = preset().breast_model.replace(thickness_m=0.2, preload_force_n=0.5)
    e_star = bm.youngs_modulus_pa / (1 - bm.poisson_ratio ** 2)
    d = 1e-3
    hertz = 4 / 3 * e_star * math.sqrt(bm.fingertip_radius_m) * d ** 1.5
    assert hertz_layer_force_n(bm, d) == pytest.approx(hertz, rel=0.02)
    c = silicone_contact(bm)
    nu = bm.poisson_ratio
    assert c.tangential_stiffness_n_per_m / c.normal_stiffness_n_per_m == pytest.approx(
        2 * (1 - nu) / (2 - nu), rel=0.04)
    # the loss factor at the reference frequency: b w / k = eta
    w = 2 * math.pi * bm.loss_reference_hz
    assert c.tangential_damping_n_s_per_m * w / c.tangential_stiffness_n_per_m == \
        pytest.approx(bm.loss_factor)


def test_softer_silicone_is_softer_and_a_thin_layer_stiffer_in_compression():
    bm = preset().breast_model
    c = silicone_contact(bm)
    soft = silicone_contact(bm.replace(youngs_modulus_pa=30e3))
    assert soft.tangential_stiffness_n_per_m < c.tangential_stiffness_n_per_m
    assert soft.normal_stiffness_n_per_m < c.normal_stiffness_n_per_m
    # the rigid platform under a thin bonded layer stiffens it (Dimitriadis 2002)
    thin = silicone_contact(bm.replace(thickness_m=0.005))
    assert thin.normal_stiffness_n_per_m > 1.5 * c.normal_stiffness_n_per_m


def test_in_series_moves_the_finger_mass_off_the_platform():
    rigid, sil = preset(), in_series()
    me, op = rigid.mechanics, rigid.operator
    a, b = plant_consts(rigid), plant_consts(sil)
    assert a[PC_K_SIL] == 0.0 and a[PC_INV_MASS] == pytest.approx(
        1 / (me.moving_mass_kg + op.finger_mass_kg))
    assert b[PC_INV_MASS] == pytest.approx(1 / me.moving_mass_kg)
    assert b[PC_INV_MASS_XY3] == pytest.approx(1 / (me.moving_mass_kg + me.z_stage_mass_kg))
    assert b[PC_INV_FINGER_MASS] == pytest.approx(1 / op.finger_mass_kg)
    assert b[PC_FINGER_MASS] == 0.0  # the force sensor under the silicone reads its force
    c = silicone_contact(sil.breast_model)
    assert b[PC_K_SIL] == pytest.approx(c.tangential_stiffness_n_per_m)
    # everything else is the same device
    same = np.ones(len(a), bool)
    same[[PC_K_SIL, PC_INV_MASS, PC_INV_MASS_XY3, PC_FINGER_MASS, PC_INV_FINGER_MASS]] = False
    same[PC_K_SIL + 1:PC_INV_FINGER_MASS] = False
    assert np.array_equal(a[same], b[same])


def test_z_meets_the_normal_stiffness():
    pa = axis_plant_consts(plant_consts(three_axis(in_series()))[:, None], 3)
    c = silicone_contact(preset().breast_model)
    assert pa[0, PC_K_SIL, 0] == pytest.approx(c.tangential_stiffness_n_per_m)
    assert pa[2, PC_K_SIL, 0] == pytest.approx(c.normal_stiffness_n_per_m)
    assert plant_consts(in_series())[PC_K_SIL_Z] == pytest.approx(c.normal_stiffness_n_per_m)


def test_refusals():
    with pytest.raises(ParameterError, match="finger_mass_kg must be > 0"):
        in_series(preset().replace(operator=preset().operator.replace(finger_mass_kg=0.0)))
    from palpsim.params import loads_config

    with pytest.raises(ParameterError, match="breast_model.contact: 'gel' is not one of"):
        loads_config('[breast_model]\ncontact = "gel"\n')
    from palpsim.plant.reduced import ReducedAxis

    with pytest.raises(ParameterError, match="reduced plant"):
        ReducedAxis.from_config(in_series())
    from palpsim.simulate.run import ClosedLoopRun

    with pytest.raises(ParameterError, match="share breast_model.contact"):
        ClosedLoopRun([preset(), in_series()], 0.1)


def test_three_axes_press_through_the_silicone_compresses_it_normally():
    """With 3 axes the z lane meets the silicone's normal stiffness: a press on the
    depth bed holds the fingertip below the z platform by about the pressing force
    over k_n (and x by nothing like it)."""
    from palpsim.layout import X_FINGER_POS, X_POS
    from palpsim.operator import Press
    from palpsim.simulate.run import ClosedLoopRun
    from palpsim.tissue.presets import depth_case

    cfg = three_axis(in_series())
    op = Press(depths_m=(0.006,), ramp_s=0.5, hold_s=0.5)
    run = ClosedLoopRun([cfg], 1.0, operator=op, tissue=depth_case())
    run.run()
    rec = run.recording()
    k_n = silicone_contact(cfg.breast_model).normal_stiffness_n_per_m
    squeeze = run.xs[2, X_FINGER_POS, 0] - run.xs[2, X_POS, 0]
    f_sil = rec["operator_force_n"][-1, 2]
    assert abs(f_sil) > 0.3  # pressing
    assert squeeze == pytest.approx(f_sil / k_n, rel=0.1)
    assert abs(run.xs[0, X_FINGER_POS, 0] - run.xs[0, X_POS, 0]) < 0.2 * abs(squeeze)


def test_a_preload_through_the_whole_layer_is_refused_by_name():
    bm = preset().breast_model.replace(youngs_modulus_pa=1e3, thickness_m=0.005)
    with pytest.raises(ParameterError, match="preload_force_n.*thickness_m.*youngs_modulus_pa"):
        silicone_contact(bm)


def test_free_platform_of_a_silicone_device_has_no_contact_left():
    """Commissioning's hands-off platform (no finger) is valid for a silicone config."""
    from palpsim.params import free_platform

    cfg = free_platform(in_series())
    assert cfg.operator.finger_mass_kg == 0.0 and cfg.breast_model.contact == "rigid"
    assert plant_consts(cfg)[PC_K_SIL] == 0.0

"""Tissue with depth: the layered Hertz law against closed forms and an independent
numerical integration, the friction proxy against the static friction cone, cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpsim.params import ParameterError
from palpsim.tissue import Tissue, dumps_tissue
from palpsim.tissue.depth import (
    Bed,
    Inclusion,
    Layer,
    breast_bed,
    deep_carcinoma,
    pressure_level,
)
from palpsim.tissue.kernel import DIMITRIADIS, bed_contact, bed_normal_force
from palpsim.tissue.model import load_tissue


def _hertz(e_pa, r_m, d_m):
    return 16.0 / 9.0 * e_pa * math.sqrt(r_m) * d_m ** 1.5  # nu = 0.5


def test_homogeneous_thick_block_is_hertz():
    """One layer, no stiffening, 200 mm thick: Hertz's closed form within the thickness
    correction, and that correction is Dimitriadis' polynomial exactly."""
    e = 5e3
    bed = Bed((Layer(0.2, modulus_5_pa=e, modulus_20_pa=e),), fingertip_radius_m=0.008)
    lumps, regions = Tissue(bed=bed).pack()
    for d in (1e-4, 1e-3, 5e-3):
        f = bed_normal_force(lumps, regions, 0.0, 0.0, d)
        chi = math.sqrt(0.008 * d) / 0.2
        poly = 1 + sum(c * chi ** (i + 1) for i, c in enumerate(DIMITRIADIS))
        assert f == pytest.approx(_hertz(e, 0.008, d) * poly, rel=1e-12)
    assert bed_normal_force(lumps, regions, 0.0, 0.0, 1e-4) == pytest.approx(
        _hertz(e, 0.008, 1e-4), rel=0.01)


def test_thin_layer_on_the_chest_wall_is_stiffer_than_hertz():
    e = 5e3
    thick = Tissue(bed=Bed((Layer(0.2, modulus_5_pa=e, modulus_20_pa=e),))).pack()
    thin = Tissue(bed=Bed((Layer(0.02, modulus_5_pa=e, modulus_20_pa=e),))).pack()
    d = 0.008
    assert bed_normal_force(*thin, 0.0, 0.0, d) > 1.5 * bed_normal_force(*thick, 0.0, 0.0, d)


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-0.012, 0.012), y=st.floats(-0.012, 0.012), d=st.floats(2e-4, 0.018))
def test_kernel_matches_the_numerical_integration(x, y, d):
    """The compiled closed form (atan shares) against SciPy quad of the column."""
    bed = breast_bed((deep_carcinoma(),
                      Inclusion((0.006, -0.004, -0.006), (0.004, 0.003, 0.002), "fibroadenoma")))
    lumps, regions = Tissue(bed=bed).pack()
    assert bed_normal_force(lumps, regions, x, y, d) == pytest.approx(
        bed.normal_force_n(x, y, d), rel=1e-8)


def test_an_inclusion_of_the_surrounding_material_changes_nothing():
    inc = deep_carcinoma()
    same = Inclusion(inc.center_m, inc.semi_axes_m, "glandular")
    a = Tissue(bed=breast_bed((same,))).pack()
    b = Tissue(bed=breast_bed()).pack()
    for d in (0.002, 0.008, 0.015):
        assert bed_normal_force(*a, 0.0, 0.0, d) == pytest.approx(
            bed_normal_force(*b, 0.0, 0.0, d), rel=1e-13)


def test_a_deep_hard_inclusion_matters_more_the_deeper_the_press():
    """Contrast of force over the inclusion grows with indentation; it vanishes far to
    the side; a glandular layer stiffens with depth (F / d^1.5 grows: the modulus with
    strain, the chest wall with chi). (The breast bed first softens: its stiff skin
    carries a shrinking share of the stress as the contact widens.)"""
    inc = Tissue(bed=breast_bed((deep_carcinoma(),))).pack()
    ref = Tissue(bed=breast_bed()).pack()
    ds = np.linspace(0.001, 0.015, 15)
    contrast = [bed_normal_force(*inc, 0, 0, d) / bed_normal_force(*ref, 0, 0, d) - 1
                for d in ds]
    assert all(b > a for a, b in zip(contrast, contrast[1:]))
    assert contrast[0] > 0.0
    assert bed_normal_force(*inc, 0.02, 0, 0.01) == bed_normal_force(*ref, 0.02, 0, 0.01)
    gland = Tissue(bed=Bed((Layer(0.04, "glandular"),))).pack()
    shape = [bed_normal_force(*gland, 0, 0, d) / d ** 1.5 for d in ds]
    assert all(b > a for a, b in zip(shape, shape[1:]))


def test_a_tethered_inclusion_slips_away_a_fixed_one_does_not():
    fixed = deep_carcinoma()
    mobile = Inclusion(fixed.center_m, fixed.semi_axes_m, "carcinoma",
                       tether_compliance_m_per_n=0.004)
    a = Tissue(bed=breast_bed((fixed,))).pack()
    b = Tissue(bed=breast_bed((mobile,))).pack()
    # finger off centre: the mobile one moves away, so it is felt less
    assert bed_normal_force(*b, 0.005, 0.0, 0.012) < bed_normal_force(*a, 0.005, 0.0, 0.012)
    # right over it there is no lateral direction to slip to
    assert bed_normal_force(*b, 0.0, 0.0, 0.012) == bed_normal_force(*a, 0.0, 0.0, 0.012)


def test_friction_proxy_follows_the_static_friction_cone():
    """Finger at a fixed depth moved sideways from where contact began: the tangential
    force is Kt times the offset until it reaches mu Fn, then stays at mu Fn (sliding);
    Kt = 0 gives no tangential force at all."""
    kt, mu, d = 800.0, 0.4, 0.008
    bed = breast_bed(tangential_stiffness_n_per_m=kt, friction_coefficient=mu)
    lumps, regions = Tissue(bed=bed).pack()
    fx, fy, fz, px, py, depth = bed_contact(lumps, regions, 0.0, 0.0, -d, 0.0, 0.0, False)
    assert (fx, fy, px, py, depth) == (0.0, 0.0, 0.0, 0.0, d)
    fn = fz
    for dx in np.linspace(1e-5, 1e-3, 50):
        fx, fy, fz, qx, qy, _ = bed_contact(lumps, regions, dx, 0.0, -d, px, py, True)
        assert fz == fn and fy == 0.0
        if kt * dx <= mu * fn:
            assert fx == pytest.approx(-kt * dx, rel=1e-12) and qx == px
        else:
            assert fx == pytest.approx(-mu * fn, rel=1e-12)
            assert qx == pytest.approx(dx - mu * fn / kt, rel=1e-12)
    none = Tissue(bed=breast_bed(tangential_stiffness_n_per_m=0.0)).pack()
    assert bed_contact(*none, 0.003, 0.002, -d, 0.0, 0.0, True)[:2] == (0.0, 0.0)


def test_out_of_contact_nothing_and_the_proxy_restarts_under_the_finger():
    lumps, regions = Tissue(bed=breast_bed()).pack()
    fx, fy, fz, px, py, depth = bed_contact(lumps, regions, 0.004, 0.001, 0.001, 9.0, 9.0,
                                            True)
    assert (fx, fy, fz) == (0.0, 0.0, 0.0) and depth < 0 and (px, py) == (0.004, 0.001)


def test_pressure_levels():
    assert [pressure_level(d) for d in (-0.001, 0.0, 0.002, 0.005, 0.0099, 0.02)] == \
        ["none", "none", "light", "medium", "medium", "deep"]


def test_a_case_with_depth_round_trips_and_needs_three_axes(tmp_path):
    t = Tissue(bed=breast_bed((deep_carcinoma(),)), description="deep carcinoma")
    p = tmp_path / "case.toml"
    p.write_text(dumps_tissue(t))
    back = load_tissue(p)
    assert back == t
    np.testing.assert_array_equal(back.pack()[0], t.pack()[0])
    t.validate_workspace(n_axes=3)
    with pytest.raises(ParameterError, match="n_axes = 3"):
        t.validate_workspace(n_axes=2)


def test_bad_cases_name_the_key():
    base = Tissue(bed=breast_bed()).to_dict()
    bad = {**base, "bed": {**base["bed"], "layers": [{"thickness_m": 0.01,
                                                      "material": "marble"}]}}
    with pytest.raises(ParameterError, match="marble"):
        Tissue.from_dict(bad)
    bad = {**base, "bed": {**base["bed"], "level_bounds_m": [0.01, 0.005]}}
    with pytest.raises(ParameterError, match="level_bounds_m"):
        Tissue.from_dict(bad)

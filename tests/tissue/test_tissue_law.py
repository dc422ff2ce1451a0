"""The stiffness law (Takaiwa 2014, Eq. 5) against its closed form, and the compiled path
against the Python reference path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpsim.tissue import (
    Capsule,
    HalfSpace,
    Lump,
    SoftRegion,
    Sphere,
    Tissue,
    kernel,
    paper_collapse,
    paper_lump,
    penetration_depth,
    reaction_force,
    stiffness_law_n,
    wall,
)

angles = st.floats(-math.pi, math.pi, allow_nan=False)
stiffness = st.floats(0.0, 5000.0, allow_nan=False)
coord = st.floats(-0.03, 0.03, allow_nan=False)
small = st.floats(-0.02, 0.02, allow_nan=False)


def R(theta: float) -> np.ndarray:
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


def closed_form(theta: float, kn: float, kt: float, dl: np.ndarray) -> np.ndarray:
    """fr = R^T diag(Kn, Kt) R dl; R's rows are the frame axes n, t (Eq. 5)."""
    r = R(theta)
    return r.T @ np.diag([kn, kt]) @ r @ dl


@settings(deadline=None)  # the first call loads the compiled kernel
@given(theta=angles, kn=stiffness, kt=stiffness, dx=small, dy=small)
def test_law_equals_rotated_diagonal_stiffness(theta, kn, kt, dx, dy):
    dl = np.array([dx, dy])
    n = R(theta)[0]  # first row of R: the normal axis of the object frame
    f = stiffness_law_n(n, dl, kn, kt)
    np.testing.assert_allclose(f[:2], closed_form(theta, kn, kt, dl), rtol=1e-9, atol=1e-12)
    assert f[2] == 0.0
    fk = kernel.stiffness_law(n[0], n[1], 0.0, dx, dy, 0.0, kn, kt)
    np.testing.assert_array_equal(np.array(fk), f)


@given(phi=angles, depth_frac=st.floats(0.001, 0.999), kn=stiffness,
       cx=small, cy=small, r=st.floats(0.002, 0.02))
def test_circle_force_is_rotated_stiffness_of_penetration(phi, depth_frac, kn, cx, cy, r):
    """Inside a circle, fr = R^T diag(Kn, Kt) R (lr - l) with lr the nearest surface point."""
    kt = 0.3 * kn
    rho = r * (1.0 - depth_frac)
    n = np.array([math.cos(phi), math.sin(phi)])
    l = np.array([cx, cy]) + rho * n
    tissue = Tissue((Lump(Sphere((cx, cy), r), kn, kt),))
    lr = np.array([cx, cy]) + r * n
    # R with first row n: theta = -phi in R = [[cos, -sin], [sin, cos]].
    expected = closed_form(-phi, kn, kt, lr - l)
    f = tissue.force_n(l)
    np.testing.assert_allclose(f[:2], expected, rtol=1e-7, atol=1e-9)
    # Magnitude: Kn times the penetration depth, along the outward normal.
    np.testing.assert_allclose(f[:2], kn * (r - rho) * n, rtol=1e-7, atol=1e-9)


@given(x=coord, y=coord, z=st.floats(-0.01, 0.01))
def test_zero_force_outside(x, y, z):
    tissue = paper_lump()
    p = np.array([x, y, z])
    if np.linalg.norm(p) >= 0.010:
        assert np.all(tissue.force_n(p) == 0.0)
        assert tissue.penetration_depth_m(p) == 0.0
    else:
        assert tissue.penetration_depth_m(p) == pytest.approx(0.010 - np.linalg.norm(p))


def test_empty_tissue_gives_zero_force():
    lumps, regions = Tissue().pack()
    assert lumps.shape == (0, kernel.NL) and regions.shape == (0, kernel.NR)
    out = np.full(3, 7.0)
    reaction_force(lumps, regions, 0.0, 0.0, 0.0, out)
    assert np.all(out == 0.0)
    assert penetration_depth(lumps, regions, 0.0, 0.0, 0.0) == 0.0
    assert np.all(Tissue().force_n((0.0, 0.0)) == 0.0)


def test_padding_rows_are_ignored():
    t = paper_collapse()
    lumps, regions = t.pack(min_lumps=5, min_regions=4)
    assert lumps.shape == (5, kernel.NL) and regions.shape == (4, kernel.NR)
    out = np.zeros(3)
    reaction_force(lumps, regions, 0.003, 0.004, 0.0, out)
    np.testing.assert_array_equal(out, t.force_n((0.003, 0.004)))


def test_soft_region_applies_only_inside_its_arc():
    t = paper_collapse(axis=(0.0, 1.0), half_angle_rad=math.pi / 4)
    depth = 0.002
    for phi_deg in range(-180, 180, 5):
        phi = math.radians(phi_deg)
        n = np.array([math.cos(phi), math.sin(phi)])
        f = t.force_n((0.010 - depth) * n)
        angle_from_axis = abs(math.degrees(math.acos(np.clip(n[1], -1, 1))))
        kn = 1000.0 if angle_from_axis <= 45.0 - 1e-9 else 2000.0
        if abs(angle_from_axis - 45.0) < 1e-6:
            continue  # on the boundary either value is acceptable
        np.testing.assert_allclose(f[:2], kn * depth * n, rtol=1e-9, atol=1e-12)


def test_first_matching_soft_region_wins():
    soft = (SoftRegion((0.0, 1.0), 0.5, 500.0), SoftRegion((0.0, 1.0), 1.0, 100.0))
    lump = Lump(Sphere((0.0, 0.0), 0.01), 2000.0, 0.0, soft)
    assert lump.normal_stiffness_at_n_per_m((0.0, 1.0)) == 500.0
    assert lump.normal_stiffness_at_n_per_m((math.sin(0.8), math.cos(0.8))) == 100.0
    assert lump.normal_stiffness_at_n_per_m((1.0, 0.0)) == 2000.0


def test_wall_is_a_one_axis_spring():
    for axis in (0, 1, 2):
        t = wall(0.01, axis, 2000.0)
        p = np.zeros(3)
        p[axis] = 0.015
        f = t.force_n(p)
        expected = np.zeros(3)
        expected[axis] = -2000.0 * 0.005
        np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-15)
        p[axis] = 0.005
        assert np.all(t.force_n(p) == 0.0)


def test_several_lumps_add_up():
    a = Lump(Sphere((-0.01, 0.0), 0.008), 2000.0, 0.0)
    b = Lump(Sphere((0.01, 0.0), 0.008), 1000.0, 0.0)
    w = Lump(HalfSpace((0.0, 0.012), (0.0, -1.0)), 500.0, 0.0)
    t = Tissue((a, b, w))
    for p in [(-0.012, 0.001), (0.011, 0.0), (0.0, 0.015), (-0.01, 0.014)]:
        np.testing.assert_array_equal(t.force_n(p), a.force_n(p) + b.force_n(p) + w.force_n(p))
    p = (-0.01, 0.014)  # inside lump a? no: 0.014 > 0.008; inside the wall only
    np.testing.assert_allclose(t.force_n(p), [0.0, -500.0 * 0.002, 0.0], atol=1e-12)


def _random_tissue(rng: np.random.Generator) -> Tissue:
    lumps = [
        Lump(Sphere(tuple(rng.uniform(-0.015, -0.005, 3)), rng.uniform(0.002, 0.005)),
             rng.uniform(0, 3000), rng.uniform(0, 500),
             (SoftRegion(tuple(rng.normal(size=3)), rng.uniform(0.1, 3.0), 300.0),
              SoftRegion(tuple(rng.normal(size=2)), rng.uniform(0.1, 3.0), 700.0))),
        Lump(Capsule(tuple(rng.uniform(0.005, 0.01, 3)), tuple(rng.uniform(0.012, 0.02, 3)),
                     rng.uniform(0.001, 0.004)), rng.uniform(0, 3000), rng.uniform(0, 500),
             (SoftRegion(tuple(rng.normal(size=3)), rng.uniform(0.1, 3.0), 100.0),)),
        Lump(HalfSpace((0.0, 0.0, -0.01), tuple(rng.normal(size=3))), rng.uniform(0, 3000),
             rng.uniform(0, 500)),
    ]
    return Tissue(lumps, allow_overlap=True)


def test_packed_kernel_equals_python_bit_for_bit():
    rng = np.random.default_rng(7)
    out = np.zeros(3)
    for _ in range(20):
        t = _random_tissue(rng)
        lumps, regions = t.pack()
        for p in rng.uniform(-0.025, 0.025, size=(200, 3)):
            reaction_force(lumps, regions, p[0], p[1], p[2], out)
            np.testing.assert_array_equal(out, t.force_n(p))
            assert penetration_depth(lumps, regions, p[0], p[1], p[2]) == \
                t.penetration_depth_m(p)


@settings(max_examples=200, deadline=None)
@given(x=coord, y=coord, z=st.floats(-0.005, 0.005))
def test_packed_kernel_equals_python_on_paper_cases(x, y, z):
    out = np.zeros(3)
    for t in (paper_lump(), paper_collapse(), wall(0.01, 0, 1000.0)):
        lumps, regions = t.pack()
        reaction_force(lumps, regions, x, y, z, out)
        np.testing.assert_array_equal(out, t.force_n((x, y, z)))
        assert penetration_depth(lumps, regions, x, y, z) == t.penetration_depth_m((x, y, z))


def test_two_d_point_means_z_zero():
    t = paper_collapse()
    np.testing.assert_array_equal(t.force_n((0.002, 0.007)), t.force_n((0.002, 0.007, 0.0)))


def test_finger_at_centre_is_finite_and_deterministic():
    t = paper_lump()
    f = t.force_n((0.0, 0.0))
    np.testing.assert_allclose(f, [2000.0 * 0.010, 0.0, 0.0])
    out = np.zeros(3)
    reaction_force(*t.pack(), 0.0, 0.0, 0.0, out)
    np.testing.assert_array_equal(out, f)


def test_nan_position_gives_zero_force_in_both_paths():
    t = paper_lump()
    out = np.zeros(3)
    reaction_force(*t.pack(), math.nan, 0.0, 0.0, out)
    assert np.all(out == 0.0)
    assert np.all(t.force_n((math.nan, 0.0)) == 0.0)


def test_kernel_does_not_allocate_in_a_loop():
    """Calling from another njit function works (the closed-loop kernel does this)."""
    from numba import njit

    @njit(cache=False)
    def trace(lumps, regions, xs):
        out = np.zeros(3)
        acc = 0.0
        for x in xs:
            reaction_force(lumps, regions, x, 0.0, 0.0, out)
            acc += out[0]
        return acc

    t = paper_lump()
    xs = np.linspace(-0.02, 0.02, 101)
    expected = sum(t.force_n((x, 0.0))[0] for x in xs)
    assert trace(*t.pack(), xs) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_shape_geometry_queries():
    s = Sphere((0.01, 0.0), 0.005)
    assert s.signed_distance_m((0.02, 0.0)) == pytest.approx(0.005)
    np.testing.assert_allclose(s.nearest_point_m((0.02, 0.0)), [0.015, 0.0, 0.0])
    np.testing.assert_allclose(s.normal((0.0, 0.0)), [-1.0, 0.0, 0.0])
    h = HalfSpace((0.01, 0.0), (-2.0, 0.0))
    assert h.signed_distance_m((0.015, 0.0)) == pytest.approx(-0.005)
    np.testing.assert_allclose(h.normal((0.0, 0.3)), [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(h.nearest_point_m((0.015, 0.003)), [0.01, 0.003, 0.0])
    c = Capsule((0.0, 0.0), (0.01, 0.0), 0.002)
    assert c.signed_distance_m((0.005, 0.001)) == pytest.approx(-0.001)
    np.testing.assert_allclose(c.normal((0.013, 0.0)), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(c.nearest_point_m((0.005, 0.001)), [0.005, 0.002, 0.0])

"""Property tests of the lump geometry against independent formulas (hypothesis).

For random shapes and points: the signed distance equals the textbook distance
(sphere: |p - c| - r; capsule: distance to the core segment minus r;
half-space: the projection on the unit normal), the nearest point lies on the
surface at that distance, and p = q + d n with a unit outward normal n.
"""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from palpsim.tissue.geometry import Capsule, HalfSpace, Sphere

coord = st.floats(-0.04, 0.04, allow_nan=False)
point = st.tuples(coord, coord, coord)
radius = st.floats(1e-3, 0.03)
TOL = 1e-12


def _segment_distance(p, a, b):
    ab = b - a
    t = min(max(np.dot(p - a, ab) / np.dot(ab, ab), 0.0), 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def _check_closest(shape, p, want_sd):
    sd, q, n = shape.closest(p)
    p = np.asarray(p, float)
    assert math.isclose(sd, want_sd, rel_tol=1e-9, abs_tol=TOL)
    assert math.isclose(float(np.linalg.norm(p - q)), abs(want_sd), rel_tol=1e-9, abs_tol=TOL)
    assert abs(shape.signed_distance_m(q)) < 1e-9  # the nearest point is on the surface
    assert math.isclose(float(np.linalg.norm(n)), 1.0, rel_tol=1e-9)
    if abs(sd) > 1e-9:
        np.testing.assert_allclose(q + sd * n, p, atol=1e-9)  # along the outward normal


@settings(max_examples=200, deadline=None)
@given(c=point, r=radius, p=point)
def test_sphere_distance_is_the_textbook_one(c, r, p):
    want = float(np.linalg.norm(np.subtract(p, c))) - r
    if abs(want + r) < 1e-9:  # the centre itself has no unique nearest point
        return
    _check_closest(Sphere(c, r), p, want)


@settings(max_examples=200, deadline=None)
@given(a=point, b=point, r=radius, p=point)
def test_capsule_distance_is_the_segment_distance_minus_radius(a, b, r, p):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if np.linalg.norm(b - a) < 1e-4:
        return
    d = _segment_distance(np.asarray(p, float), a, b)
    if d < 1e-9:  # on the core: no unique nearest point
        return
    _check_closest(Capsule(a, b, r), p, d - r)


@settings(max_examples=200, deadline=None)
@given(p0=point, nv=point, p=point)
def test_halfspace_distance_is_the_projection_on_the_normal(p0, nv, p):
    nv = np.asarray(nv, float)
    if np.linalg.norm(nv) < 1e-3:
        return
    u = nv / np.linalg.norm(nv)
    want = float(np.dot(np.subtract(p, p0), u))
    _check_closest(HalfSpace(p0, nv), p, want)


@settings(max_examples=100, deadline=None)
@given(c=point, r=radius, p=point, k=st.integers(0, 2**32 - 1))
def test_no_surface_point_is_nearer_than_the_nearest(c, r, p, k):
    """Brute force: of 2000 random points on the sphere, none is nearer to p."""
    s = Sphere(c, r)
    _, q, _ = s.closest(p)
    rng = np.random.default_rng(k)
    u = rng.normal(size=(2000, 3))
    pts = np.asarray(c) + r * u / np.linalg.norm(u, axis=1, keepdims=True)
    best = np.min(np.linalg.norm(pts - np.asarray(p), axis=1))
    assert float(np.linalg.norm(np.asarray(p) - q)) <= best + 1e-12

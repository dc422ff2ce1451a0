"""The lumps' god-object proxy with friction: the static friction cone on a flat wall
(closed form), no pop-through of a 1 mm wire at 100 mm/s, Kt felt in the closed loop,
the compiled proxy against an independent Python one, and the paper's lumps untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpsim.operator import FollowPath
from palpsim.params import preset
from palpsim.simulate.run import simulate
from palpsim.tissue import Capsule, HalfSpace, Lump, Sphere, Tissue
from palpsim.tissue.kernel import L_PROXY
from palpsim.tissue.proxy import proxy_contact


def _wall(kt=800.0, mu=0.4):
    # inside where x > 10 mm (outward normal -x)
    return Tissue((Lump(HalfSpace((0.01, 0.0), (-1.0, 0.0)), 2000.0, kt,
                        friction_coefficient=mu),))


def _walk(tissue, points):
    """The compiled proxy along a finger path; forces (n, 3)."""
    lumps, regions = tissue.pack()
    on, g, p, out = False, tuple(points[0]), (0.0,) * 3, []
    for q in points:
        r = proxy_contact(lumps, regions, 0, on, *g, *p, *q)
        on, g, p = r[0], r[4:7], r[7:10]
        out.append(r[1:4])
    return np.array(out)


def test_static_friction_cone_on_a_flat_wall():
    """Pressed 2 mm into the wall (Fn = Kn d = 4 N) and moved along it: the tangential
    force is -Kt dy until mu Fn = 1.6 N, then stays there (sliding); back at the start
    after sliding, the proxy has moved: the force reverses at once."""
    kt, mu, kn, d = 800.0, 0.4, 2000.0, 0.002
    ys = np.concatenate([np.linspace(0.0, 0.004, 41), np.linspace(0.004, 0.0, 41)])
    f = _walk(_wall(kt, mu), [(0.01 + d, y, 0.0) for y in ys])
    np.testing.assert_allclose(f[:, 0], -kn * d, rtol=1e-12)
    out = ys[:41]
    want = -np.minimum(kt * out, mu * kn * d)
    np.testing.assert_allclose(f[:41, 1], want, atol=1e-12)
    # on the way back the proxy is 2 mm behind the finger's turning point: the force
    # swings from -1.6 N to +1.6 N over 4 mm (Kt times the way back), then slides
    back = ys[41:]
    want_back = np.clip(-mu * kn * d + kt * (0.004 - back), -mu * kn * d, mu * kn * d)
    np.testing.assert_allclose(f[41:, 1], want_back, atol=1e-12)


def test_without_tangential_stiffness_no_tangential_force():
    f = _walk(_wall(kt=0.0, mu=0.4), [(0.012, y, 0.0) for y in np.linspace(0, 0.004, 20)])
    assert np.all(f[:, 1] == 0.0) and np.all(f[:, 0] < 0)


def test_no_pop_through_of_a_1_mm_wire_at_100_mm_per_s():
    """A wire 1 mm thick (a capsule of radius 0.5 mm) crossed at 100 mm/s with the
    paper's 5 ms ticks (0.5 mm a tick): the nearest-point law pushes the finger out of
    the far side once it passes the core; the proxy keeps pushing it back."""
    wire = Capsule((0.0, -0.01), (0.0, 0.01), 0.0005)
    xs = np.arange(-0.002, 0.002, 100e-3 * 0.005)
    path = [(x, 0.0, 0.0) for x in xs]
    f_proxy = _walk(Tissue((Lump(wire, 2000.0, proxy=True),)), path)
    lumps, regions = Tissue((Lump(wire, 2000.0),)).pack()
    from palpsim.tissue.kernel import reaction_force

    out, f_near = np.zeros(3), []
    for q in path:
        reaction_force(lumps, regions, *q, out)
        f_near.append(out.copy())
    f_near = np.array(f_near)
    inside = xs > -0.0005
    assert np.any(f_near[inside, 0] > 0.0)  # the paper's law: pushed through
    assert np.all(f_proxy[inside, 0] < 0.0)  # the proxy: always pushed back
    beyond = xs > 0.0005  # past the far side: still held, 2000 N/m times the way
    np.testing.assert_allclose(f_proxy[beyond, 0], -2000.0 * (xs[beyond] + 0.0005),
                               rtol=1e-9)


def _python_proxy(lump, on, g, p, q):
    """An independent proxy step on the shapes' Python geometry (same algorithm)."""
    shape, kt, mu = lump.shape, lump.tangential_stiffness_n_per_m, lump.friction_coefficient
    q = np.asarray(q, float)
    if not on:
        sd, nearest, n = shape.closest(q)
        if not sd < 0:
            return False, np.zeros(3), q, q
        if shape.signed_distance_m(g) >= 0:  # the entry crossing
            lo, hi = 0.0, 1.0
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if shape.signed_distance_m(g + mid * (q - g)) > 0 else \
                    (lo, mid)
            _s, nearest, n = shape.closest(g + hi * (q - g))
        g = p = nearest
    else:
        n = shape.closest(g)[2]
        sd, g, n = shape.closest(q - n * np.dot(q - g, n))
        p = shape.closest(p)[1]
    depth = float(np.dot(g - q, n))
    if not depth > 0:
        return False, np.zeros(3), q, q
    k = lump.normal_stiffness_at_n_per_m(n)
    t = (p - g) - n * np.dot(p - g, n)
    if kt == 0.0:
        p, t = g, np.zeros(3)
    elif kt * np.linalg.norm(t) > mu * k * depth:
        t = t * (mu * k * depth / (kt * np.linalg.norm(t)))
        p = g + t
    return True, k * depth * n + kt * t, g, p


@pytest.mark.parametrize("shape", [Sphere((0.0, 0.0), 0.01), Capsule((-0.005, 0.0),
                                                                      (0.005, 0.0), 0.006)])
def test_compiled_proxy_matches_the_python_one_on_a_random_stroke(shape):
    lump = Lump(shape, 1500.0, 600.0, friction_coefficient=0.3)
    lumps, regions = Tissue((lump,)).pack()
    rng = np.random.default_rng(3)
    q = np.array([-0.012, 0.001, 0.0])
    on_c, gc, pc = False, (0.0,) * 3, (0.0,) * 3
    on_p, gp, pp = False, np.zeros(3), np.zeros(3)
    n_contact = 0
    for _ in range(400):
        q = q + np.array([*rng.normal(0.0, 4e-4, 2), 0.0]) + np.array([1e-4, 0, 0])
        r = proxy_contact(lumps, regions, 0, on_c, *gc, *pc, *q)
        on_c, gc, pc = r[0], r[4:7], r[7:10]
        on_p, f, gp, pp = _python_proxy(lump, on_p, gp, pp, q)
        assert on_c == on_p
        np.testing.assert_allclose(r[1:4], f, atol=1e-9)
        n_contact += on_c
    assert n_contact > 100


def test_the_papers_lumps_keep_the_nearest_point_law():
    from palpsim.tissue import paper_lump

    assert not paper_lump().lumps[0].uses_proxy
    assert paper_lump().pack()[0][0, L_PROXY] == 0.0
    assert Lump(Sphere((0, 0), 0.01), 2000.0, 100.0).uses_proxy


def test_kt_is_felt_in_the_closed_loop():
    """The finger presses 2 mm into a wall and strokes along it: with Kt the device
    renders a force against the stroke, on the friction cone once sliding; without Kt
    none (before the proxy, both runs were bit-identical)."""
    def path(t):
        x = 0.012 * np.ones_like(t)
        y = np.clip(t - 0.5, 0.0, None) * 0.01  # 10 mm/s along y after 0.5 s
        return np.column_stack([x, y])

    op = FollowPath(path=path, grip=True)
    runs = {kt: simulate(preset(), 2.0, operator=op, tissue=_wall(kt, 0.4), seed=1)
            for kt in (0.0, 800.0)}
    fr0 = runs[0.0].channels["reference_force_n"]
    fr1 = runs[800.0].channels["reference_force_n"]
    t = runs[0.0].time_s
    sliding = t > 1.2
    assert np.all(fr0[:, 1] == 0.0)
    assert np.all(fr1[sliding, 1] < 0.0)
    np.testing.assert_allclose(-fr1[sliding, 1], 0.4 * -fr1[sliding, 0], rtol=0.05)
    assert not math.isclose(fr1[sliding, 1].mean(), 0.0)

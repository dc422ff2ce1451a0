"""A god-object proxy for the lumps (Zilles & Salisbury 1995; Ruspini et al. 1997), with
friction (Salisbury et al. 1995), compiled for the controller tick.

The paper's law renders a lump against the nearest surface point lr of the finger l:
dl = lr - l is along the normal, so Kt never acts, and a finger that passes the middle
of a thin feature is pushed out of its far side (pop-through). A lump with a proxy
(``Lump(..., friction_coefficient=mu)`` with mu > 0 or Kt > 0, or ``proxy=True``) is
rendered against two points that stay on its surface instead:

* the god-object g, where the finger would be if it could not enter the lump: it is
  placed where the finger's way from its last free point crosses the surface when it
  enters (the nearest point if it was never outside), then each tick moves to
  the surface point nearest to the finger's projection onto g's tangent plane (it
  slides along the surface with the finger and never jumps through); contact lasts
  while the finger is behind that plane;
* the friction point p, held by static friction: it stays where it is (projected back
  onto the surface) while Kt |p - g| <= mu Fn, with Fn = Kn (g - l) . n, and is pulled
  to the edge of that cone when the finger drags it further.

The force is Eq. (5) with a tangential part, fr = R^T diag(Kn, Kt, Kt) R dl with dl =
((g - l) . n) n + the tangential part of p - g, R built on g's normal n. One proxy
lump is in contact at a time (the first the finger enters); the others keep the
nearest-point law. With Kt = 0 and mu = 0 a convex lump feels as with the nearest
point (g is the nearest point), but a thin one no longer pops through.

State, per variant, in the controller's ``CS_GOD`` (g), ``CS_FRICTION`` (p) rows (one
coordinate per axis: a 2-axis device keeps its proxies in the plane z = 0) and
``CS_GOD_LUMP`` (row of axis 0: 1 + the index of the lump in contact, 0 for none).
"""

from __future__ import annotations

import math

from numba import njit

from .kernel import L_KT, L_MU, _closest, normal_stiffness


@njit(cache=True, fastmath=False, nogil=True)
def _entry_point(lumps, regions, i, ax, ay, az, bx, by, bz):
    """Where the segment from a (outside lump ``i``) to b (inside) crosses its surface:
    bisection on the signed distance, to 1e-9 of the segment's length."""
    lo, hi = 0.0, 1.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _closest(lumps, regions, i, ax + mid * (bx - ax), ay + mid * (by - ay),
                    az + mid * (bz - az))[0] > 0.0:
            lo = mid
        else:
            hi = mid
    return ax + hi * (bx - ax), ay + hi * (by - ay), az + hi * (bz - az)


@njit(cache=True, fastmath=False, nogil=True)
def proxy_contact(lumps, regions, i, in_contact, gx, gy, gz, px, py, pz, x, y, z):
    """One tick of the proxy of lump ``i`` for the finger at (x, y, z).

    ``in_contact``: whether lump ``i`` was in contact at the last tick, with its
    god-object g and friction point p; out of contact g is the finger's last point.
    Returns (in contact now, fr xyz, g xyz, p xyz, normal xyz).
    """
    if not in_contact:
        sd, qx, qy, qz, nx, ny, nz = _closest(lumps, regions, i, x, y, z)
        if not sd < 0.0:  # free: g follows the finger (where the next entry starts from)
            return False, 0.0, 0.0, 0.0, x, y, z, x, y, z, 1.0, 0.0, 0.0
        if _closest(lumps, regions, i, gx, gy, gz)[0] >= 0.0:
            # entering from g (the finger's last free point): the god-object stops where
            # the way from there crosses the surface, not at the nearest point, which
            # is on the far side once the finger has passed a thin feature's middle
            qx, qy, qz = _entry_point(lumps, regions, i, gx, gy, gz, x, y, z)
            _s, qx, qy, qz, nx, ny, nz = _closest(lumps, regions, i, qx, qy, qz)
        gx, gy, gz = qx, qy, qz
        px, py, pz = qx, qy, qz
    else:
        # the normal at g, then the finger projected onto g's tangent plane
        _s, _a, _b, _c, nx, ny, nz = _closest(lumps, regions, i, gx, gy, gz)
        dn = (x - gx) * nx + (y - gy) * ny + (z - gz) * nz
        _s, gx, gy, gz, nx, ny, nz = _closest(lumps, regions, i, x - dn * nx, y - dn * ny,
                                              z - dn * nz)
        _s, px, py, pz, _a, _b, _c = _closest(lumps, regions, i, px, py, pz)
    depth = (gx - x) * nx + (gy - y) * ny + (gz - z) * nz
    if not depth > 0.0:  # in front of the tangent plane: the finger has left the lump
        return False, 0.0, 0.0, 0.0, x, y, z, x, y, z, nx, ny, nz
    kn = normal_stiffness(lumps, regions, i, nx, ny, nz)
    kt = lumps[i, L_KT]
    # static friction: the tangential spring Kt (p - g) pulls with at most mu Kn depth
    tx, ty, tz = px - gx, py - gy, pz - gz
    tn = tx * nx + ty * ny + tz * nz
    tx -= tn * nx
    ty -= tn * ny
    tz -= tn * nz
    t = math.sqrt(tx * tx + ty * ty + tz * tz)
    limit = lumps[i, L_MU] * kn * depth
    if kt == 0.0:  # nothing holds the friction point: it is the god-object
        px, py, pz = gx, gy, gz
        tx, ty, tz = 0.0, 0.0, 0.0
    elif kt * t > limit:  # sliding: to the edge of the friction cone
        s = limit / (kt * t)
        tx, ty, tz = s * tx, s * ty, s * tz
        px, py, pz = gx + tx, gy + ty, gz + tz
    # Eq. (5) with dl = depth n + (p - g) tangential: R^T diag(Kn, Kt, Kt) R dl
    fn = kn * depth
    return (True, fn * nx + kt * tx, fn * ny + kt * ty, fn * nz + kt * tz, gx, gy, gz,
            px, py, pz, nx, ny, nz)

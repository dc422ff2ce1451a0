"""Compiled reaction force of a packed tissue, for the closed-loop kernel.

``Tissue.pack()`` turns a tissue into two float64 tables; the functions here
read them with no allocation, so the simulation kernel can call them every
controller tick for thousands of variants.

Lump table ``lumps``, shape (n_lumps, NL); one row per lump:

============== ===========================================================
column         meaning
============== ===========================================================
L_KIND         shape kind: KIND_NONE (row ignored, for padding),
               KIND_SPHERE, KIND_HALFSPACE, KIND_CAPSULE
L_CX..L_CZ     sphere: centre; halfspace: a point of the wall;
               capsule: midpoint of the core segment (m)
L_AX..L_AZ     sphere: 0; halfspace: outward unit normal;
               capsule: half-axis vector, segment = C + t A, t in [-1, 1] (m)
L_RADIUS       sphere / capsule radius (m); halfspace: 0
L_KN           normal stiffness Kn (N/m)
L_KT           tangential stiffness Kt (N/m)
L_REGION_START index of the lump's first row in ``regions``
L_REGION_COUNT number of soft regions of the lump (consecutive rows)
============== ===========================================================

Soft-region table ``regions``, shape (n_regions, NR):

================= ========================================================
column            meaning
================= ========================================================
R_AX..R_AZ        unit axis of the region (outward direction)
R_COS_HALF_ANGLE  cos(half_angle_rad): the region holds the surface points
                  whose outward normal n satisfies n . axis >= this value
R_KN              normal stiffness in the region (N/m), replaces L_KN
R_LUMP            index of the owning lump (informative; not read here)
================= ========================================================

The first matching region of a lump wins. Several lumps: forces add.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Lump table columns.
L_KIND = 0
L_CX, L_CY, L_CZ = 1, 2, 3
L_AX, L_AY, L_AZ = 4, 5, 6
L_RADIUS = 7
L_KN = 8
L_KT = 9
L_REGION_START = 10
L_REGION_COUNT = 11
NL = 12

# Soft-region table columns.
R_AX, R_AY, R_AZ = 0, 1, 2
R_COS_HALF_ANGLE = 3
R_KN = 4
R_LUMP = 5
NR = 6

# Shape kinds (L_KIND).
KIND_NONE = 0
KIND_SPHERE = 1
KIND_HALFSPACE = 2
KIND_CAPSULE = 3


def empty_tables() -> tuple[np.ndarray, np.ndarray]:
    """Tables of a tissue without lumps: shapes (0, NL) and (0, NR)."""
    return np.zeros((0, NL)), np.zeros((0, NR))


@njit(cache=True, fastmath=False, nogil=True)
def _closest_round(cx, cy, cz, r, x, y, z):
    dx = x - cx
    dy = y - cy
    dz = z - cz
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist > 0.0:
        nx = dx / dist
        ny = dy / dist
        nz = dz / dist
    else:
        # At the centre every direction is nearest: +x by convention.
        nx = 1.0
        ny = 0.0
        nz = 0.0
    return dist - r, cx + r * nx, cy + r * ny, cz + r * nz, nx, ny, nz


@njit(cache=True, fastmath=False, nogil=True)
def _closest(lumps, i, x, y, z):
    """(signed distance, nearest point xyz, outward normal xyz) of lump row ``i``."""
    kind = int(lumps[i, L_KIND])
    cx = lumps[i, L_CX]
    cy = lumps[i, L_CY]
    cz = lumps[i, L_CZ]
    if kind == KIND_SPHERE:
        return _closest_round(cx, cy, cz, lumps[i, L_RADIUS], x, y, z)
    if kind == KIND_HALFSPACE:
        nx = lumps[i, L_AX]
        ny = lumps[i, L_AY]
        nz = lumps[i, L_AZ]
        s = (x - cx) * nx + (y - cy) * ny + (z - cz) * nz
        return s, x - s * nx, y - s * ny, z - s * nz, nx, ny, nz
    if kind == KIND_CAPSULE:
        hx = lumps[i, L_AX]
        hy = lumps[i, L_AY]
        hz = lumps[i, L_AZ]
        t = ((x - cx) * hx + (y - cy) * hy + (z - cz) * hz) / (hx * hx + hy * hy + hz * hz)
        t = min(1.0, max(-1.0, t))
        return _closest_round(cx + t * hx, cy + t * hy, cz + t * hz, lumps[i, L_RADIUS],
                              x, y, z)
    if kind == KIND_NONE:
        return math.inf, x, y, z, 1.0, 0.0, 0.0
    raise ValueError("tissue kernel: unknown shape kind in L_KIND")


@njit(cache=True, fastmath=False, nogil=True)
def normal_stiffness(lumps, regions, i, nx, ny, nz):
    """Kn of lump ``i`` at a surface point of outward normal n (soft regions applied)."""
    start = int(lumps[i, L_REGION_START])
    for j in range(start, start + int(lumps[i, L_REGION_COUNT])):
        dot = regions[j, R_AX] * nx + regions[j, R_AY] * ny + regions[j, R_AZ] * nz
        if dot >= regions[j, R_COS_HALF_ANGLE]:
            return regions[j, R_KN]
    return lumps[i, L_KN]


@njit(cache=True, fastmath=False, nogil=True)
def stiffness_law(nx, ny, nz, dlx, dly, dlz, kn, kt):
    """fr = Kn n (n . dl) + Kt (dl - n (n . dl)), i.e. R^T diag(Kn, Kt, Kt) R dl (Eq. 5)."""
    dn = nx * dlx + ny * dly + nz * dlz
    return (kn * nx * dn + kt * (dlx - nx * dn),
            kn * ny * dn + kt * (dly - ny * dn),
            kn * nz * dn + kt * (dlz - nz * dn))


@njit(cache=True, fastmath=False, nogil=True)
def reaction_force(lumps, regions, x_m, y_m, z_m, out):
    """Write the virtual-tissue reaction force fr (N) at finger point l into ``out``.

    Parameters
    ----------
    lumps : ndarray, float64, shape (n_lumps, NL)
        Packed lump table (``Tissue.pack()[0]``); may have zero rows.
    regions : ndarray, float64, shape (n_regions, NR)
        Packed soft-region table (``Tissue.pack()[1]``).
    x_m, y_m, z_m : float
        Finger (platform) position l (m); use z_m = 0.0 for the 2-axis device.
    out : ndarray, float64, shape (3,)
        Overwritten with fr (N). Nothing is returned and nothing allocated.

    Notes
    -----
    Takaiwa 2014, Eq. (4)-(5): inside a lump, lr is the nearest surface point,
    dl = lr - l and fr = R^T diag(Kn, Kt) R dl with R's rows the outward
    normal n and the tangent(s). Zero outside; several lumps add up.
    """
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for i in range(lumps.shape[0]):
        sd, qx, qy, qz, nx, ny, nz = _closest(lumps, i, x_m, y_m, z_m)
        if sd < 0.0:
            kn = normal_stiffness(lumps, regions, i, nx, ny, nz)
            fx, fy, fz = stiffness_law(nx, ny, nz, qx - x_m, qy - y_m, qz - z_m,
                                       kn, lumps[i, L_KT])
            out[0] += fx
            out[1] += fy
            out[2] += fz


@njit(cache=True, fastmath=False, nogil=True)
def contact_force(lumps, regions, x_m, y_m, z_m, vx_m_per_s, vy_m_per_s, vz_m_per_s,
                  damping_n_s_per_m, coupling_n_per_m, out):
    """Eq. (5) with a contact damper and an optional virtual coupling; writes fr (N) into
    ``out`` and returns the number of lumps in contact.

    Inside lump i (normal n, stiffness Kn, Kt, dl = lr - l, velocity v):

    * ``coupling_n_per_m`` kc = 0: fr_i = R^T diag(Kn, Kt) R dl - B (n . v) n
      (B = ``damping_n_s_per_m``; B = 0 is :func:`reaction_force`);
    * kc > 0, a virtual coupling (spring kc, damper B) to a massless proxy on which the
      lump acts: the proxy splits dl between the lump and kc, so the stiffnesses are in
      series, K kc / (K + kc), and the damper sees the relative velocity
      (v_proxy - v) . n = -Kn / (Kn + kc) (v . n).
    """
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    n_contact = 0
    for i in range(lumps.shape[0]):
        sd, qx, qy, qz, nx, ny, nz = _closest(lumps, i, x_m, y_m, z_m)
        if sd < 0.0:
            n_contact += 1
            kn = normal_stiffness(lumps, regions, i, nx, ny, nz)
            kt = lumps[i, L_KT]
            b = damping_n_s_per_m
            if coupling_n_per_m > 0.0:
                b = b * kn / (kn + coupling_n_per_m)
                kn = kn * coupling_n_per_m / (kn + coupling_n_per_m)
                kt = kt * coupling_n_per_m / (kt + coupling_n_per_m)
            fx, fy, fz = stiffness_law(nx, ny, nz, qx - x_m, qy - y_m, qz - z_m, kn, kt)
            fv = -b * (nx * vx_m_per_s + ny * vy_m_per_s + nz * vz_m_per_s)
            out[0] += fx + fv * nx
            out[1] += fy + fv * ny
            out[2] += fz + fv * nz
    return n_contact


@njit(cache=True, fastmath=False, nogil=True)
def penetration_depth(lumps, x_m, y_m, z_m):
    """Deepest penetration (m) of the point l into any lump: max(-signed distance), 0 outside."""
    depth = 0.0
    for i in range(lumps.shape[0]):
        sd = _closest(lumps, i, x_m, y_m, z_m)[0]
        if -sd > depth:
            depth = -sd
    return depth

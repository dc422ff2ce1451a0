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
L_MU           friction coefficient of the lump's proxy
L_PROXY        1.0: the controller renders the lump with a god-object proxy
               (palpsim.tissue.proxy); 0.0: against the nearest point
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

A tissue with depth (:mod:`palpsim.tissue.depth`, 3 axes) packs its bed into row 0
(``KIND_BED``) and its inclusions into rows of kind ``KIND_INCLUSION``, which the
nearest-point lumps skip; the bed reads them (:func:`bed_contact`):

=============== ======================== =====================================
column          KIND_BED                 KIND_INCLUSION (axis-aligned ellipsoid)
=============== ======================== =====================================
L_CZ            skin surface height (m)  centre z (m); L_CX, L_CY centre x, y
L_AX, L_AY      friction coefficient mu, semi-axes a_x, a_y (m); L_AZ a_z
                tissue thickness H (m)
L_RADIUS        fingertip radius (m)     tether compliance (m/N), 0 = fixed
L_KN            (unused)                 modulus at 5 % strain E5 (Pa)
L_KT            tangential stiffness Kt  modulus at 20 % strain E20 (Pa)
L_REGION_*      the layer rows, top first (unused)
=============== ======================== =====================================

A layer row: R_AX thickness (m), R_AY E5 (Pa), R_AZ E20 (Pa).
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
L_MU = 12
L_PROXY = 13
NL = 14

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
KIND_BED = 4
KIND_INCLUSION = 5
KIND_GRID = 6  # a mesh lump's signed-distance grid (palpsim.tissue.mesh)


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
def _grid_value(regions, start, n, ix, iy, iz):
    v = ix + n * (iy + n * iz)
    return regions[start + v // NR, v % NR]


@njit(cache=True, fastmath=False, nogil=True)
def _closest_grid(lumps, regions, i, x, y, z):
    """Trilinear signed distance of a grid lump (palpsim.tissue.mesh), its exact gradient
    in the cell as the normal, the nearest point p - sd n; outside the grid: no contact.
    The grid's values are in the region table (from row L_AZ on)."""
    h = lumps[i, L_AX]
    n = int(lumps[i, L_AY])
    start = int(lumps[i, L_AZ])
    gx = (x - lumps[i, L_CX]) / h
    gy = (y - lumps[i, L_CY]) / h
    gz = (z - lumps[i, L_CZ]) / h
    if not (0.0 <= gx < n - 1 and 0.0 <= gy < n - 1 and 0.0 <= gz < n - 1):
        return math.inf, x, y, z, 1.0, 0.0, 0.0
    ix = int(gx)
    iy = int(gy)
    iz = int(gz)
    tx = gx - ix
    ty = gy - iy
    tz = gz - iz
    c000 = _grid_value(regions, start, n, ix, iy, iz)
    c100 = _grid_value(regions, start, n, ix + 1, iy, iz)
    c010 = _grid_value(regions, start, n, ix, iy + 1, iz)
    c110 = _grid_value(regions, start, n, ix + 1, iy + 1, iz)
    c001 = _grid_value(regions, start, n, ix, iy, iz + 1)
    c101 = _grid_value(regions, start, n, ix + 1, iy, iz + 1)
    c011 = _grid_value(regions, start, n, ix, iy + 1, iz + 1)
    c111 = _grid_value(regions, start, n, ix + 1, iy + 1, iz + 1)
    c00 = c000 + tx * (c100 - c000)
    c10 = c010 + tx * (c110 - c010)
    c01 = c001 + tx * (c101 - c001)
    c11 = c011 + tx * (c111 - c011)
    c0 = c00 + ty * (c10 - c00)
    c1 = c01 + ty * (c11 - c01)
    sd = c0 + tz * (c1 - c0)
    # the exact gradient of the trilinear cell
    dx = ((1 - ty) * (1 - tz) * (c100 - c000) + ty * (1 - tz) * (c110 - c010)
          + (1 - ty) * tz * (c101 - c001) + ty * tz * (c111 - c011))
    dy = ((1 - tx) * (1 - tz) * (c010 - c000) + tx * (1 - tz) * (c110 - c100)
          + (1 - tx) * tz * (c011 - c001) + tx * tz * (c111 - c101))
    dz = c1 - c0
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    if norm > 0.0:
        nx = dx / norm
        ny = dy / norm
        nz = dz / norm
    else:
        nx = 1.0
        ny = 0.0
        nz = 0.0
    return sd, x - sd * nx, y - sd * ny, z - sd * nz, nx, ny, nz


@njit(cache=True, fastmath=False, nogil=True)
def _closest(lumps, regions, i, x, y, z):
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
    if kind == KIND_GRID:
        return _closest_grid(lumps, regions, i, x, y, z)
    if kind == KIND_NONE or kind == KIND_BED or kind == KIND_INCLUSION:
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
        sd, qx, qy, qz, nx, ny, nz = _closest(lumps, regions, i, x_m, y_m, z_m)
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

    Lumps with a god-object proxy (``L_PROXY``) are skipped: the controller renders them
    with :func:`palpsim.tissue.proxy.proxy_contact`.
    """
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    n_contact = 0
    for i in range(lumps.shape[0]):
        if lumps[i, L_PROXY] > 0.0:  # rendered by its proxy (palpsim.tissue.proxy)
            continue
        sd, qx, qy, qz, nx, ny, nz = _closest(lumps, regions, i, x_m, y_m, z_m)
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
def penetration_depth(lumps, regions, x_m, y_m, z_m):
    """Deepest penetration (m) of the point l into any lump: max(-signed distance), 0 outside."""
    depth = 0.0
    for i in range(lumps.shape[0]):
        sd = _closest(lumps, regions, i, x_m, y_m, z_m)[0]
        if -sd > depth:
            depth = -sd
    return depth


# ---------------------------------------------------------------- tissue with depth
TABOR_STRAIN = 0.2
"""Representative strain of a spherical indentation, 0.2 a / R (Tabor 1951)."""
STRAIN_LO, STRAIN_HI = 0.05, 0.20
"""The two precompressions at which Krouskop et al. (1998) measured each tissue's
modulus; between them the modulus is log-linear in strain, outside it is held."""
DIMITRIADIS = (1.133, 1.283, 0.769, 0.0975)
"""Finite-thickness correction of Hertz for a bonded incompressible layer on a rigid
base, 1 + 1.133 chi + 1.283 chi^2 + 0.769 chi^3 + 0.0975 chi^4, chi = sqrt(R d) / H
(Dimitriadis et al. 2002, Biophys. J. 82, eq. 12)."""


@njit(cache=True, fastmath=False, nogil=True)
def strain_modulus(e5, e20, strain):
    """Modulus (Pa) at ``strain``: log-linear between E5 (5 %) and E20 (20 %), held outside."""
    t = min(max((strain - STRAIN_LO) / (STRAIN_HI - STRAIN_LO), 0.0), 1.0)
    return e5 * math.exp(t * math.log(e20 / e5))


@njit(cache=True, fastmath=False, nogil=True)
def _inclusion_chord(lumps, k, x, y, surface_z):
    """Depths (below the surface, m) where the vertical line at (x, y) crosses
    inclusion ``k``; (0, 0) if it misses."""
    qx = (x - lumps[k, L_CX]) / lumps[k, L_AX]
    qy = (y - lumps[k, L_CY]) / lumps[k, L_AY]
    q = qx * qx + qy * qy
    if q >= 1.0:
        return 0.0, 0.0
    half = lumps[k, L_AZ] * math.sqrt(1.0 - q)
    return surface_z - (lumps[k, L_CZ] + half), surface_z - (lumps[k, L_CZ] - half)


@njit(cache=True, fastmath=False, nogil=True)
def _column_compliance(lumps, regions, x, y, a, strain, push_n):
    """1 / E_eff of the column under the contact (1/Pa): every layer's and inclusion's
    1/E weighted by its share of the on-axis Hertz stress, sigma_z = p0 / (1 + z^2/a^2)
    (Johnson 1985, eq. 3.44), whose integral from depth z1 to z2 is a (atan(z2/a) -
    atan(z1/a)); an inclusion replaces the layer it lies in. A tethered inclusion is
    first moved away from the finger, laterally, by its compliance times ``push_n``."""
    h_total = lumps[0, L_AY]
    surface = lumps[0, L_CZ]
    inv_total = 1.0 / math.atan(h_total / a)
    comp = 0.0
    top = 0.0
    start = int(lumps[0, L_REGION_START])
    for r in range(start, start + int(lumps[0, L_REGION_COUNT])):
        bottom = top + regions[r, R_AX]
        inv_e = 1.0 / strain_modulus(regions[r, R_AY], regions[r, R_AZ], strain)
        comp += (math.atan(bottom / a) - math.atan(top / a)) * inv_total * inv_e
        for k in range(lumps.shape[0]):
            if int(lumps[k, L_KIND]) != KIND_INCLUSION:
                continue
            qx = x
            qy = y
            dx = lumps[k, L_CX] - x
            dy = lumps[k, L_CY] - y
            dist = math.sqrt(dx * dx + dy * dy)
            if push_n > 0.0 and lumps[k, L_RADIUS] > 0.0 and dist > 0.0:
                s = lumps[k, L_RADIUS] * push_n / dist
                qx = x - s * dx  # the inclusion moves by +s d: the finger sees it at -s d
                qy = y - s * dy
            d1, d2 = _inclusion_chord(lumps, k, qx, qy, surface)
            lo = max(d1, top)
            hi = min(d2, bottom)
            if hi > lo:
                inv_i = 1.0 / strain_modulus(lumps[k, L_KN], lumps[k, L_KT], strain)
                comp += (math.atan(hi / a) - math.atan(lo / a)) * inv_total * (inv_i - inv_e)
        top = bottom
    return comp


@njit(cache=True, fastmath=False, nogil=True)
def _has_tether(lumps):
    for k in range(lumps.shape[0]):
        if int(lumps[k, L_KIND]) == KIND_INCLUSION and lumps[k, L_RADIUS] > 0.0:
            return True
    return False


@njit(cache=True, fastmath=False, nogil=True)
def bed_normal_force(lumps, regions, x, y, depth):
    """Normal force (N, >= 0) of the bed on a fingertip indenting it by ``depth`` (m) at
    (x, y): Hertz with the column's effective modulus, corrected for the finite
    thickness over the rigid chest wall (:data:`DIMITRIADIS`); the moduli at Tabor's
    representative strain. A tethered inclusion (a fibroadenoma) moves away from the
    finger by its compliance times the force found without the move (one fixed-point
    step); a fixed one (a carcinoma) does not move."""
    if depth <= 0.0:
        return 0.0
    radius = lumps[0, L_RADIUS]
    a = math.sqrt(radius * depth)
    strain = TABOR_STRAIN * a / radius
    chi = a / lumps[0, L_AY]
    shape = 16.0 / 9.0 * math.sqrt(radius) * depth * math.sqrt(depth) * (
        1.0 + chi * (DIMITRIADIS[0] + chi * (DIMITRIADIS[1] + chi * (
            DIMITRIADIS[2] + chi * DIMITRIADIS[3]))))
    f0 = shape / _column_compliance(lumps, regions, x, y, a, strain, 0.0)
    if not _has_tether(lumps):
        return f0
    return shape / _column_compliance(lumps, regions, x, y, a, strain, f0)


@njit(cache=True, fastmath=False, nogil=True)
def bed_contact(lumps, regions, x, y, z, proxy_x, proxy_y, in_contact):
    """The bed's reaction on the finger at (x, y, z) with a friction proxy.

    The proxy is the contact point on the skin (z = surface): it is placed under the
    finger when contact starts and stays put while the tangential spring Kt (proxy -
    finger) pulls with at most mu times the normal force (static friction cone); past
    that it slides to the cone's edge (Zilles & Salisbury 1995's god-object with
    friction, Salisbury et al. 1995). fr = R^T diag(Kn(d), Kt, Kt) R dl with dl =
    proxy - finger and Kn(d) = bed_normal_force / d (Eq. 5 with a tangential part).
    Returns (fx, fy, fz, proxy_x, proxy_y, depth); out of contact the forces are 0 and
    the depth is <= 0.
    """
    depth = lumps[0, L_CZ] - z
    if depth <= 0.0:
        return 0.0, 0.0, 0.0, x, y, depth
    if not in_contact:
        proxy_x = x
        proxy_y = y
    fn = bed_normal_force(lumps, regions, x, y, depth)
    kt = lumps[0, L_KT]
    dx = proxy_x - x
    dy = proxy_y - y
    ft = kt * math.sqrt(dx * dx + dy * dy)
    limit = lumps[0, L_AX] * fn
    if ft > limit:  # slide the proxy to the edge of the cone
        scale = limit / ft
        dx *= scale
        dy *= scale
        proxy_x = x + dx
        proxy_y = y + dy
    return kt * dx, kt * dy, fn, proxy_x, proxy_y, depth

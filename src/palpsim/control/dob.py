"""Discrete-time controller: DOB force control, restriction-force compensation,
stiffness rendering against the virtual tissue.

One compiled tick function, :func:`controller_tick`, is used both by the
closed-loop simulation kernel and by :class:`palpsim.control.ForceController`
(which runs it against any Device), so the simulated and real controller are
the same code.

Notes
-----
Disturbance observer (paper Fig. 3b, Umeno & Hori 1991), ZOH-exact nominal
model Pn(z): fg[k+1] = a fg[k] + bn (u[k] + d[k]), a = exp(-Ts/Tpn),
bn = Kpn (1 - a). The raw input-referred disturbance is
d_raw[k] = (fg[k] - a fg[k-1]) / bn - u_applied[k-1] and Q(z) is the ZOH
first-order filter q = exp(-Ts/Tq). u_applied is the command *after*
saturation and D/A quantisation, so the observer never winds up. There is
no algebraic loop: u[k] = fd[k] / Kpn - d_hat[k] uses u_applied[k-1] only.
Restriction-force compensation (Fig. 3a): fd = fr + m_hat a + b_hat v.
Stiffness (Eq. 5): fr from :func:`palpsim.tissue.kernel.contact_force`, with the
rendering method of ``[rendering]`` (a contact damper, a virtual coupling, or the
passivity observer and controller, :func:`passivity_control`; docs/rendering.md).
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import f64_at, inline_kernel, kernel
from ..layout import (
    ACCELERATION,
    CC_A1,
    CC_A2,
    CC_A_NOM,
    CC_ALPHA_R,
    CC_ALPHA_V,
    CC_AR,
    CC_B_CONTACT,
    CC_BHAT,
    CC_BN,
    CC_FD_MAX,
    CC_FD_MIN,
    CC_GRAVITY_COMP_Z,
    CC_INV_BN,
    CC_INV_KPN,
    CC_INV_LSB,
    CC_INV_TS,
    CC_K_COUPLING,
    CC_KPN,
    CC_LSB,
    CC_METHOD,
    CC_MHAT,
    CC_MHAT_Z,
    CC_PASS_MAX,
    CC_PATM,
    CC_Q,
    CC_TS,
    CC_VMAX,
    CC_VMIN,
    CC_VN,
    CO_FD,
    CO_FG,
    CO_FR,
    CO_VEL,
    CO_VOLT,
    CS_DHAT,
    CS_ENERGY,
    CS_FG_PREV,
    CS_FRICTION,
    CS_GOD,
    CS_GOD_LUMP,
    CS_PROXY,
    CS_STARTED,
    CS_U_PREV,
    CS_VF,
    CS_VR,
    CS_X_PREV,
    GRAVITY_M_PER_S2,
    HEAD_PRESSURE,
    N_CHANNELS,
    N_CONTROL_CONSTS,
    POSITION,
    RM_COUPLING,
    RM_DAMPED,
    RM_PAPER,
    RM_PASSIVITY,
    ROD_PRESSURE,
)
from ..params import RENDERING_METHODS, DeviceConfig
from ..plant.hifi import force_range_n, piston_force_n
from ..plant.sensors import dac_output_v
from ..tissue.kernel import KIND_BED, L_KIND, L_PROXY, NL, NR, bed_contact, contact_force
from ..tissue.proxy import proxy_contact

_METHOD_CODES = {"paper": RM_PAPER, "damped": RM_DAMPED, "passivity": RM_PASSIVITY,
                 "coupling": RM_COUPLING}
assert tuple(_METHOD_CODES) == RENDERING_METHODS  # the layout's codes follow params' order


def controller_consts(cfg: DeviceConfig) -> np.ndarray:
    """Fold a configuration into the controller constant vector (``CC_*`` rows)."""
    ct, cy, pn = cfg.controller, cfg.cylinder, cfg.pneumatic
    ts = ct.control_period_s
    a = math.exp(-ts / ct.nominal_time_constant_s)
    fmin, fmax = force_range_n(cfg)
    out = np.zeros(N_CONTROL_CONSTS)
    out[CC_A1] = cy.head_area_m2
    out[CC_A2] = cy.annulus_area_m2
    out[CC_AR] = cy.rod_area_m2
    out[CC_PATM] = pn.atmospheric_pressure_pa
    out[CC_A_NOM] = a
    out[CC_BN] = ct.nominal_gain_n_per_v * (1.0 - a)
    out[CC_Q] = math.exp(-ts / ct.q_time_constant_s)
    out[CC_KPN] = ct.nominal_gain_n_per_v
    out[CC_VN] = cfg.valve.neutral_voltage_v
    out[CC_MHAT] = ct.mass_compensation_kg
    out[CC_BHAT] = ct.damping_compensation_n_s_per_m
    out[CC_ALPHA_V] = 1.0 - math.exp(-2.0 * math.pi * ct.velocity_filter_hz * ts)
    out[CC_TS] = ts
    # Reference clamping: never ask for more than the cylinder can give (90 % of range).
    out[CC_FD_MIN] = max(-ct.force_limit_n, 0.9 * fmin)
    out[CC_FD_MAX] = min(ct.force_limit_n, 0.9 * fmax)
    out[CC_LSB] = cfg.dac.lsb_v
    out[CC_VMIN] = cfg.dac.min_voltage_v
    out[CC_VMAX] = cfg.dac.max_voltage_v
    out[CC_INV_TS] = 1.0 / out[CC_TS]
    out[CC_INV_BN] = 1.0 / out[CC_BN]
    out[CC_INV_KPN] = 1.0 / out[CC_KPN]
    out[CC_INV_LSB] = 1.0 / out[CC_LSB]
    rd = cfg.rendering
    method = _METHOD_CODES[rd.method]
    out[CC_METHOD] = method
    out[CC_ALPHA_R] = 1.0 - math.exp(-2.0 * math.pi * rd.velocity_filter_hz * ts)
    out[CC_B_CONTACT] = {RM_DAMPED: rd.contact_damping_n_s_per_m,
                         RM_COUPLING: rd.coupling_damping_n_s_per_m}.get(method, 0.0)
    out[CC_K_COUPLING] = rd.coupling_stiffness_n_per_m if method == RM_COUPLING else 0.0
    out[CC_PASS_MAX] = rd.passivity_max_damping_n_s_per_m
    out[CC_MHAT_Z] = ct.z_mass_compensation_kg
    out[CC_GRAVITY_COMP_Z] = ct.z_mass_compensation_kg * GRAVITY_M_PER_S2
    return out


@inline_kernel
def dob_observe(cc, cs, ax, j, fg):
    """Update the disturbance estimate from the measured force (Q-filtered)."""
    d_raw = (fg - cc[CC_A_NOM, j] * cs[ax, CS_FG_PREV, j]) * cc[CC_INV_BN, j] \
        - cs[ax, CS_U_PREV, j]
    q = cc[CC_Q, j]
    cs[ax, CS_DHAT, j] = q * cs[ax, CS_DHAT, j] + (1.0 - q) * d_raw
    cs[ax, CS_FG_PREV, j] = fg


@inline_kernel
def dob_command(cc, cs, ax, j, fd):
    """Valve command deviation from neutral (V) for the demand ``fd`` (N); the caller
    must store the command actually applied in ``cs[ax, CS_U_PREV, j]``."""
    return fd * cc[CC_INV_KPN, j] - cs[ax, CS_DHAT, j]


@inline_kernel
def has_proxy_lumps(lumps):
    for i in range(lumps.shape[0]):
        if lumps[i, L_PROXY] > 0.0:
            return True
    return False


@kernel
def render_proxy(cs, j, n_axes, lumps, regions, px, py, pz, tissue_out):
    """Add the force of the proxy lump in contact (palpsim.tissue.proxy; its state in the
    CS_GOD, CS_FRICTION and CS_GOD_LUMP rows) to ``tissue_out``; returns 1 in contact.
    The lump in contact keeps its proxy until the finger leaves it; then the first proxy
    lump the finger is inside takes over."""
    cur = int(cs[0, CS_GOD_LUMP, j]) - 1
    gz = cs[2, CS_GOD, j] if n_axes > 2 else 0.0
    qz = cs[2, CS_FRICTION, j] if n_axes > 2 else 0.0
    res = (False, 0.0, 0.0, 0.0, px, py, pz, px, py, pz, 1.0, 0.0, 0.0)
    if cur >= 0:
        res = proxy_contact(lumps, regions, cur, True, cs[0, CS_GOD, j], cs[1, CS_GOD, j], gz,
                            cs[0, CS_FRICTION, j], cs[1, CS_FRICTION, j], qz, px, py, pz)
        if not res[0]:
            cur = -1
    if cur < 0:  # free: g holds the finger's last point, where an entry starts from
        gx, gy = cs[0, CS_GOD, j], cs[1, CS_GOD, j]
        for i in range(lumps.shape[0]):
            if lumps[i, L_PROXY] > 0.0:
                res = proxy_contact(lumps, regions, i, False, gx, gy, gz, 0.0, 0.0, 0.0,
                                    px, py, pz)
                if res[0]:
                    cur = i
                    break
    cs[0, CS_GOD_LUMP, j] = cur + 1.0
    cs[0, CS_GOD, j] = res[4]
    cs[1, CS_GOD, j] = res[5]
    cs[0, CS_FRICTION, j] = res[7]
    cs[1, CS_FRICTION, j] = res[8]
    if n_axes > 2:
        cs[2, CS_GOD, j] = res[6]
        cs[2, CS_FRICTION, j] = res[9]
    if cur < 0:
        return 0
    tissue_out[0] += res[1]
    tissue_out[1] += res[2]
    tissue_out[2] += res[3]
    return 1


@inline_kernel
def render_bed(cs, j, lumps, regions, px, py, pz, tissue_out):
    """Add the bed's reaction (tissue with depth, its friction proxy in the CS_PROXY
    rows) to ``tissue_out``; returns 1 in contact, else 0."""
    fx, fy, fz, qx, qy, depth = bed_contact(lumps, regions, px, py, pz, cs[0, CS_PROXY, j],
                                            cs[1, CS_PROXY, j], cs[2, CS_PROXY, j] > 0.5)
    cs[0, CS_PROXY, j] = qx
    cs[1, CS_PROXY, j] = qy
    if depth > 0.0:
        cs[2, CS_PROXY, j] = 1.0
        tissue_out[0] += fx
        tissue_out[1] += fy
        tissue_out[2] += fz
        return 1
    cs[2, CS_PROXY, j] = 0.0
    return 0


@inline_kernel
def axis_mass_comp(cc, j, ax):
    """m_hat of axis ``ax``: the z axis (index 2) has its own."""
    return cc[CC_MHAT_Z, j] if ax == 2 else cc[CC_MHAT, j]


@inline_kernel
def axis_weight_comp(cc, j, ax):
    """The weight the demand of axis ``ax`` adds: m_hat_z g on z, nothing on x and y."""
    return cc[CC_GRAVITY_COMP_Z, j] if ax == 2 else 0.0


@inline_kernel
def passivity_control(cc, cs, j, n_axes, n_contact, meas, out, fr):
    """Time-domain passivity observer and controller on the port between device and
    finger (Hannaford & Ryu 2002; Ryu, Kim & Hannaford 2004 for sampled systems).

    Observer: E += -f_dev . v_r Ts, the energy the finger has put into the device during
    this contact, with f_dev = fg - m_hat a - b_hat v_f the force the device puts on the
    finger (measured: the observer sees the force loop's lag, which is what makes the
    lump active, not only the sampled spring) and v_r the contact-velocity estimate. A
    passive device keeps E >= 0. Controller: when E < 0 the device has put out -E;
    a damper alpha = min(-E / (Ts |v_r|^2), cap) on the reference, fr -= alpha v_r,
    takes it back. Its energy is counted once, by the observer, when the force loop has
    delivered the force it asks for and the pressures measure it (crediting it at once
    as well, as for an ideal actuator, would count it twice). Out of contact the port
    stores nothing and E restarts from 0.
    """
    if n_contact == 0:
        cs[0, CS_ENERGY, j] = 0.0
        return
    ts = cc[CC_TS, j]
    e = cs[0, CS_ENERGY, j]
    v2 = 0.0
    for ax in range(n_axes):
        v = cs[ax, CS_VR, j]
        f_dev = out[CO_FG, ax] - axis_mass_comp(cc, j, ax) * meas[ACCELERATION, ax] \
            - cc[CC_BHAT, j] * cs[ax, CS_VF, j] - axis_weight_comp(cc, j, ax)
        e -= f_dev * v * ts
        v2 += v * v
    cs[0, CS_ENERGY, j] = e
    if e < 0.0 and v2 > 0.0:
        alpha = min(-e / (ts * v2), cc[CC_PASS_MAX, j])
        for ax in range(n_axes):
            fr[ax] -= alpha * cs[ax, CS_VR, j]


# Longer than 60 lines because of its docstring (the parameter table): the code is
# two short passes over the axes, inlined into the simulation kernel.
@inline_kernel
def controller_ticks(cc, cs, j0, nj, meas, fr_ext, lumps, regions, tissue_out, out):
    """One controller period for all axes of variants ``j0 .. j0 + nj - 1``.

    Parameters
    ----------
    cc : (N_CONTROL_CONSTS, n_var) folded constants
    cs : (n_axes, N_CONTROL_STATE, n_var) controller state, updated in place
    meas : (>= nj, 5, n_axes) measurement of each variant (Pa, Pa, m, m/s^2, N)
    fr_ext : (>= nj, n_axes) external force reference added to the tissue force (N)
    lumps, regions : packed tissue (see palpsim.tissue)
    tissue_out : (3,) scratch
    out : (>= nj, N_CONTROL_OUT, n_axes) outputs: valve voltage (V, as put out by
        the D/A), generation force (N), demand fd (N), reference fr (N), velocity (m/s)

    Row ``i`` of meas, fr_ext and out belongs to variant ``j0 + i``. The
    simulation kernel calls this once per tick for a block of variants: numba
    reference-counts the arrays of an inlined call with branches at every call,
    which per variant would cost more than the arithmetic.
    """
    n_axes = meas.shape[2]
    for i in range(nj):
        j = j0 + i
        # pass 1: forces and velocities from the sensors
        for ax in range(n_axes):
            fg = piston_force_n(meas[i, HEAD_PRESSURE, ax], meas[i, ROD_PRESSURE, ax],
                                cc[CC_A1, j], cc[CC_A2, j], cc[CC_PATM, j], cc[CC_AR, j])
            x = meas[i, POSITION, ax]
            if cs[ax, CS_STARTED, j] == 0.0:
                cs[ax, CS_X_PREV, j] = x
                cs[ax, CS_VF, j] = 0.0
                cs[ax, CS_VR, j] = 0.0
                cs[ax, CS_ENERGY, j] = 0.0
                cs[ax, CS_U_PREV, j] = 0.0
                cs[ax, CS_PROXY, j] = 0.0
                cs[ax, CS_GOD, j] = 0.0
                cs[ax, CS_FRICTION, j] = 0.0
                cs[ax, CS_GOD_LUMP, j] = 0.0
                cs[ax, CS_FG_PREV, j] = fg
                # start as if in steady state: fg = Kpn (u + d)
                cs[ax, CS_DHAT, j] = fg / cc[CC_KPN, j]
                cs[ax, CS_STARTED, j] = 1.0
            v_raw = (x - cs[ax, CS_X_PREV, j]) * cc[CC_INV_TS, j]
            cs[ax, CS_VF, j] += cc[CC_ALPHA_V, j] * (v_raw - cs[ax, CS_VF, j])
            cs[ax, CS_VR, j] += cc[CC_ALPHA_R, j] * (v_raw - cs[ax, CS_VR, j])
            cs[ax, CS_X_PREV, j] = x
            dob_observe(cc, cs, ax, j, fg)
            out[i, CO_FG, ax] = fg
            out[i, CO_VEL, ax] = cs[ax, CS_VF, j]
        # stiffness rendering against the virtual tissue (Eq. 4-5, or a method of
        # params.RENDERING_METHODS)
        method = cc[CC_METHOD, j]
        px = meas[i, POSITION, 0]
        py = meas[i, POSITION, 1] if n_axes > 1 else 0.0
        pz = meas[i, POSITION, 2] if n_axes > 2 else 0.0
        n_contact = 0
        if lumps.shape[0] > 0:
            vx = cs[0, CS_VR, j]
            vy = cs[1, CS_VR, j] if n_axes > 1 else 0.0
            vz = cs[2, CS_VR, j] if n_axes > 2 else 0.0
            n_contact = contact_force(lumps, regions, px, py, pz, vx, vy, vz,
                                      cc[CC_B_CONTACT, j], cc[CC_K_COUPLING, j], tissue_out)
        else:  # no tissue: no call
            tissue_out[0] = 0.0
            tissue_out[1] = 0.0
            tissue_out[2] = 0.0
        if n_axes == 3 and lumps.shape[0] > 0 and lumps[0, L_KIND] == KIND_BED:
            n_contact += render_bed(cs, j, lumps, regions, px, py, pz, tissue_out)
        if has_proxy_lumps(lumps):
            n_contact += render_proxy(cs, j, n_axes, lumps, regions, px, py, pz, tissue_out)
        if method == RM_PASSIVITY:
            passivity_control(cc, cs, j, n_axes, n_contact, meas[i], out[i], tissue_out)
        # pass 2: demand and command
        for ax in range(n_axes):
            fr = tissue_out[ax] + fr_ext[i, ax]
            fd = fr + axis_mass_comp(cc, j, ax) * meas[i, ACCELERATION, ax] \
                + cc[CC_BHAT, j] * cs[ax, CS_VF, j] + axis_weight_comp(cc, j, ax)
            fd = min(max(fd, cc[CC_FD_MIN, j]), cc[CC_FD_MAX, j])
            u = dob_command(cc, cs, ax, j, fd)
            volt = dac_output_v(cc[CC_VN, j] + u, cc[CC_VMIN, j], cc[CC_VMAX, j],
                                cc[CC_LSB, j], cc[CC_INV_LSB, j])
            cs[ax, CS_U_PREV, j] = volt - cc[CC_VN, j]
            out[i, CO_VOLT, ax] = volt
            out[i, CO_FD, ax] = fd
            out[i, CO_FR, ax] = fr


@kernel
def controller_tick(cc, cs, j, meas, fr_ext, lumps, regions, tissue_out, out):
    """One controller period for all axes of variant ``j`` (see
    :func:`controller_ticks`): ``meas`` (5, n_axes), ``fr_ext`` (n_axes,), ``out``
    (N_CONTROL_OUT, n_axes). This is what :class:`palpsim.control.ForceController`
    runs against a device."""
    controller_ticks(cc, cs, j, 1, meas.reshape((1, meas.shape[0], meas.shape[1])),
                     fr_ext.reshape((1, fr_ext.shape[0])), lumps, regions, tissue_out,
                     out.reshape((1, out.shape[0], out.shape[1])))


WS_HEADER = 8
"""Slots at the front of a packed workspace: n_cc, n_axes, n_state, n_out, n_lumps,
n_regions, n_active (as floats), one spare. ``n_active`` (slot WS_ACTIVE) is the number of
lump rows in use: the padding after them (ignored rows) is not visited."""

WS_ACTIVE = 6


@inline_kernel
def workspace_size(n_cc: int, n_axes: int, n_state: int, n_out: int, n_lumps: int,
                   n_regions: int) -> int:
    return WS_HEADER + n_cc + n_axes * n_state + 3 + n_out * n_axes + n_lumps * NL \
        + n_regions * NR


@inline_kernel
def _tick_workspace(ws, meas, fr_ext):
    """The controller period of a packed workspace (see :func:`controller_tick_packed`);
    ``meas`` (1, 5, n_axes), ``fr_ext`` (1, n_axes)."""
    n_cc, n_axes, n_state = int(ws[0]), int(ws[1]), int(ws[2])
    n_out, n_l, n_r = int(ws[3]), int(ws[4]), int(ws[5])
    o = WS_HEADER
    cc = ws[o:o + n_cc].reshape((n_cc, 1))
    o += n_cc
    cs = ws[o:o + n_axes * n_state].reshape((n_axes, n_state, 1))
    o += n_axes * n_state
    tissue_out = ws[o:o + 3]
    o += 3
    out = ws[o:o + n_out * n_axes].reshape((1, n_out, n_axes))
    o += n_out * n_axes
    n_active = int(ws[WS_ACTIVE])
    lumps = ws[o:o + n_active * NL].reshape((n_active, NL))
    o += n_l * NL
    regions = ws[o:o + n_r * NR].reshape((n_r, NR))
    controller_ticks(cc, cs, 0, 1, meas, fr_ext, lumps, regions, tissue_out, out)


@kernel
def controller_tick_packed(ws, meas, fr_ext):
    """:func:`controller_tick` with every array of the controller in one workspace ``ws``
    (1-D float64: header, cc, cs, tissue_out, out, lumps, regions, in that order; see
    :class:`palpsim.control.ForceController`). A Python call unboxes each array argument
    (about 0.5-1 us each when the caches are cold, as they are at a 1 kHz tick after the
    loop slept): three arguments instead of nine make the step several times cheaper.
    Only the first ``ws[WS_ACTIVE]`` lump rows are visited: at a 1 kHz tick the padded
    rows cost about 1.3 us (each is a kind check, and 16 rows are 10 cache lines)."""
    _tick_workspace(ws, meas.reshape((1, meas.shape[0], meas.shape[1])),
                    fr_ext.reshape((1, fr_ext.shape[0])))


@inline_kernel
def _workspace_at(ws_address):
    """The packed workspace at ``ws_address``, its size read from its header."""
    head = f64_at(ws_address, (WS_HEADER,))
    return f64_at(ws_address, (workspace_size(int(head[0]), int(head[1]), int(head[2]),
                                              int(head[3]), int(head[4]), int(head[5])),))


@kernel
def controller_tick_at(ws_address, meas_address, ref_address):
    """:func:`controller_tick_packed` on the arrays at these memory addresses: the
    workspace (its size from its header), the measurement (5, n_axes) and the force
    reference (n_axes,), all C-ordered float64. What :meth:`ForceController.step`
    calls: three ints are unboxed without NumPy's C API and no reference-counted record
    is allocated (:func:`palpsim._jit.f64_at`); in the 1 kHz loop the step's p50 and
    p99 came out 0.2-0.7 us lower than through :func:`controller_tick_packed`
    (docs/runtime.md). The caller keeps the three arrays alive and checked."""
    ws = _workspace_at(ws_address)
    n_axes = int(ws[1])
    _tick_workspace(ws, f64_at(meas_address, (1, N_CHANNELS, n_axes)),
                    f64_at(ref_address, (1, n_axes)))


@kernel
def controller_prime_at(scratch_address, scratch_size, ws_address, meas_address,
                        ref_address):
    """:func:`controller_tick_at` on a copy of the workspace: the workspace at
    ``ws_address`` is copied to the ``scratch_size`` float64 at ``scratch_address`` and
    the tick runs there; nothing is done (False) when the workspace is larger. What
    :meth:`ForceController.prime` calls before a deadline: the step's code and data are
    back in the caches, its state is untouched. One compiled call, the copy included
    (a ``ctypes.memmove`` before it would be a second foreign call)."""
    ws = _workspace_at(ws_address)
    if ws.size > scratch_size:
        return False
    f64_at(scratch_address, ws.shape)[:] = ws
    controller_tick_at(scratch_address, meas_address, ref_address)
    return True


def _entry_point(dispatcher, n_ints: int):
    """The compiled entry point of ``dispatcher`` for ``n_ints`` int64 arguments: what the
    dispatcher calls once it has typed the arguments and looked up the overload, called
    directly (the types never change). ``Dispatcher.compile`` loads it from the on-disk
    cache, or compiles it; under NUMBA_DISABLE_JIT it is the plain Python function."""
    compile_ = getattr(dispatcher, "compile", None)
    if compile_ is None:
        return dispatcher
    from numba import types

    return compile_((types.int64,) * n_ints)


def compiled_prime_at():
    """The compiled entry point of :func:`controller_prime_at` (five int64 arguments)."""
    return _entry_point(controller_prime_at, 5)


def compiled_tick_at():
    """The compiled entry point of :func:`controller_tick_at` for three int64 addresses.
    In the 1 kHz loop the step's p99 came out about 0.5 us lower than through the
    dispatcher, side by side (docs/runtime.md)."""
    return _entry_point(controller_tick_at, 3)

"""The closed-loop simulation kernel: controller ticks with zero-order hold,
fixed-step plant sub-steps in between (RK4, the head pressure exponential with
``controller.plant_integrator = "etdrk4"``), a batch dimension innermost.

Layout (Drake/MuJoCo style: a fixed model, a mutable state, a free function):

- ``pc`` (N_PLANT_CONSTS, n_var), ``sc`` (N_SENSOR_CONSTS, n_var),
  ``cc`` (N_CONTROL_CONSTS, n_var): folded constants, one column per variant;
- ``xs`` (n_axes, N_STATE, n_var): plant state; ``cs`` (n_axes, N_CONTROL_STATE,
  n_var): controller state; both advanced in place;
- ``inputs`` (n_ticks + 1, n_axes * N_INPUT, n_in) with n_in = 1 (shared by all
  variants) or n_var: operator intent sampled at the ticks (the intended
  position is interpolated linearly between ticks), an external force
  reference and an optional valve-voltage override (NaN = closed loop);
- ``noise`` (n_var, n_ticks, n_axes * N_NOISE): seeded standard normals, each
  variant's stream contiguous (it is drawn from that variant's generator);
- ``rec`` (n_rec, n_axes * N_REC, n_var): what a tick records (n_rec = 0 to skip).

The same function runs one device in real time (n_ticks = 1 per call, n_var =
1) and thousands of variants as a batch. Variants are advanced a block of
lanes (axis, variant) at a time through all ticks of a call, the block's
constants and states held in one small local buffer; the loop over the block's
lanes is branch-free scalar code (plant.hifi.axis_rates_c) that LLVM
vectorises. docs/simulation.md describes the design and its measured speed.
"""

from __future__ import annotations

import numpy as np

from .._jit import inline_kernel, kernel
from ..control.dob import controller_ticks
from ..layout import (
    ACCELERATION,
    CC_INV_TS,
    CC_TS,
    CO_FD,
    CO_FG,
    CO_FR,
    CO_VEL,
    CO_VOLT,
    HEAD_PRESSURE,
    IN_B,
    IN_F,
    IN_FREF,
    IN_K,
    IN_VOLT,
    IN_X,
    N_CONTROL_OUT,
    N_INPUT,
    N_NOISE,
    N_PLANT_CONSTS,
    N_REC,
    NZ_ACC,
    NZ_FORCE,
    NZ_P1,
    NZ_P2,
    PC_AF_C1,
    PC_AF_C2,
    PC_AF_C3,
    PC_AF_C4,
    PC_AF_R,
    PC_B_SIL,
    PC_B_SIL_Z,
    PC_ETD,
    PC_F_OFF,
    PC_F_OFF_Z,
    PC_INV_FINGER_MASS,
    PC_INV_MASS,
    PC_INV_MASS_XY3,
    PC_K_SIL,
    PC_K_SIL_Z,
    PC_P2,
    PC_SP_DA,
    PC_SP_DB,
    PC_SP_DG,
    PC_SP_S3A,
    PC_SP_S3B,
    PC_SP_S3G,
    PC_SP_S4A,
    PC_SP_S4B,
    PC_SP_S4G,
    PC_SP_SA,
    PC_SP_SB,
    PC_SP_SG,
    POSITION,
    R_ACC_MEAS,
    R_FD,
    R_FG,
    R_FG_MEAS,
    R_FOP,
    R_FR,
    R_FSENS,
    R_P1,
    R_P1_MEAS,
    R_P2_MEAS,
    R_POS,
    R_POS_MEAS,
    R_SPOOL,
    R_VEL,
    R_VEL_EST,
    R_VOLT,
    ROD_PRESSURE,
    X_ACC,
    X_FINGER_POS,
    X_FINGER_VEL,
    X_P1,
    X_POS,
    X_SPOOL,
    X_SPOOL_RATE,
    X_VEL,
)
from ..plant.hifi import (
    axis_derivative_c,
    axis_rates_c,
    chamber_slope_c,
    consts_at,
    etd_coefficients,
    generation_force_n,
    sensed_contact_force_n,
    silicone_force_n,
    spool_command,
)
from ..plant.sensors import (
    accel_reading_m_per_s2,
    encoder_reading_m,
    force_reading_n,
    pressure_reading_pa,
)


def run_closed_loop(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                    rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext):
    """Advance every variant by ``n_ticks`` controller periods (see module doc).

    ``meas`` (_W, 5, n_axes), ``ctl_out`` (_W, N_CONTROL_OUT, n_axes), ``volt``
    (n_axes, n_var), ``tissue_out`` (3,) and ``fr_ext`` (_W, n_axes) are caller-owned
    scratch buffers (:func:`scratch`). The one allocation is the plant's small
    block buffer and its padding-lane list (a few kB of machine memory, no Python
    object), made once per call.

    The work is done by one of four compiled kernels (:func:`closed_loop_kernel`): a
    caller that calls it every tick (the simulated device) picks its kernel once.
    """
    closed_loop_kernel(pc, xs)(
        pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps, rec,
        rec_stride, meas, ctl_out, volt, tissue_out, fr_ext)


def closed_loop_kernel(pc: np.ndarray, xs: np.ndarray):
    """The compiled kernel that advances the variants of ``xs`` (n_axes, N_STATE,
    n_var) with the constants ``pc``: the silicone breast model in series where
    ``pc`` has its stiffness (``simulate.run``: all variants or none), else the rigid
    contact.

    Variants are independent, so they are advanced a block at a time through all
    ticks: the block's constants and states stay in one small contiguous buffer for
    the whole call, and the loop over its lanes is one straight vector loop with no
    aliasing that LLVM vectorises. A tiny run (a single device) uses a narrow block
    so that its one dependency chain is short. Each (block width, contact) pair is a
    kernel of its own, so a run compiles only the one it uses (:data:`KERNELS`), and
    independent kernels compile side by side (:mod:`palpsim.simulate.compile`).
    """
    small = xs.shape[0] * xs.shape[2] <= _W_SMALL
    series = bool(pc[PC_K_SIL, 0] > 0.0)
    return KERNELS[("small" if small else "batch") + ("_series" if series else "")]


@kernel
def _closed_loop_small(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                       rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext):
    _advance_blocks(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                    rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext, _W_SMALL,
                    _rk4_block)


@kernel
def _closed_loop_batch(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                       rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext):
    _advance_blocks(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                    rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext, _W, _rk4_block)


@kernel
def _closed_loop_small_series(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks,
                              substeps, rec, rec_stride, meas, ctl_out, volt, tissue_out,
                              fr_ext):
    _advance_blocks(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                    rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext, _W_SMALL,
                    _rk4_block_series)


@kernel
def _closed_loop_batch_series(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks,
                              substeps, rec, rec_stride, meas, ctl_out, volt, tissue_out,
                              fr_ext):
    _advance_blocks(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                    rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext, _W,
                    _rk4_block_series)


_W = 8  # lanes per block in a batch: two AVX2 vectors, interleaved (see _rk4_block)
_W_SMALL = 4  # lanes per block of a single device (one vector; padding lanes idle)

# Rows of a block buffer: the plant constants (same rows as ``pc``, so the block
# is itself a ``pc`` for consts_at), the state, then what is held over a tick:
# the spool command; the operator force at x = v = 0 at the tick's start and its
# change over the tick; finger stiffness and damping; the spool command's terms
# in the closed-form RK4 of the spool (see plant.hifi.rk4_linear_coefficients); the
# fingertip's position and velocity (the silicone breast model in series only); the
# head pressure's exponential step over the current sub-step (:func:`_etd_pass`).
(B_X, B_V, B_P1, B_S, B_SD, B_AF, B_SCMD, B_F0, B_DF, B_KH, B_BH, B_G3, B_G4, B_GS,
 B_GD, B_XF, B_VF, B_LAM, B_E2, B_GH, B_W1, B_W2, B_W3) = range(N_PLANT_CONSTS,
                                                            N_PLANT_CONSTS + 23)
B_PC = 0
N_B = N_PLANT_CONSTS + 23


@inline_kernel
def _stage(c, x, p_k, s_k, f_free, kh, bh, step, v0, v_prev, a_prev):
    """RK4 stage k >= 2 of one lane: position and velocity at ``step`` along the
    previous stage's rates (velocity v_prev, acceleration a_prev) from the sub-step's
    start (x, v0), the head pressure at its stage value ``p_k`` (:func:`_etd_start`)
    and the spool at its closed-form stage position ``s_k``. Returns (v_k, a_k, q_k)."""
    v_k = v0 + step * a_prev
    a_k, q_k, _f = axis_rates_c(c, x + step * v_prev, v_k, p_k, s_k, f_free, kh, bh)
    return v_k, a_k, q_k


@inline_kernel
def _etd_start(c, x, v, p, s, h):
    """The head pressure's exponential RK4 over a sub-step of ``h`` (Cox & Matthews
    2002, written in increments from p0 so that p0's size cancels exactly): its slope
    lambda = d(dp1/dt)/dp1 at the start (0 with ``plant_integrator = "rk4"``, and never
    above 0: a growing pressure mode is left to RK4), and the step's coefficients
    (:func:`palpsim.plant.hifi.etd_coefficients`). With lambda = 0 they are RK4's.

    With the rates q_k of the stages and M_k = q_k - lambda D_k:
    D2 = h/2 g q1, D3 = h/2 g M2, D4 = e2 D2 + h/2 g (2 M3 - q1),
    p1 = p0 + h (f1 q1 + 2 f2 (M2 + M3) + f3 M4): the stage pressures are p0 + D_k.
    """
    lam = min(chamber_slope_c(c, p, s, v, x), 0.0) * c[PC_ETD]
    e2, g, f1, f2, f3 = etd_coefficients(h * lam)
    return lam, e2, 0.5 * h * g, h * f1, 2.0 * h * f2, h * f3


@inline_kernel
def _etd_pass(blk, h, w):
    """:func:`_etd_start` of every lane at the sub-step's start, into the ``B_LAM`` ..
    ``B_W3`` rows: a loop of its own, one lane after the other, because it calls
    ``exp``; the stage loop that follows is then arithmetic only, vectorised the same
    way in a batch block and in a single device's block (so a variant's numbers do
    not depend on the block it runs in: chunked studies equal one batch, bit for bit)."""
    for i in range(w):
        lam, e2, g, w1, w2, w3 = _etd_start(consts_at(blk, i), blk[B_X, i], blk[B_V, i],
                                            blk[B_P1, i], blk[B_S, i], h)
        blk[B_LAM, i] = lam
        blk[B_E2, i] = e2
        blk[B_GH, i] = g
        blk[B_W1, i] = w1
        blk[B_W2, i] = w2
        blk[B_W3, i] = w3


@inline_kernel
def _etd_of(blk, i):
    return (blk[B_LAM, i], blk[B_E2, i], blk[B_GH, i], blk[B_W1, i], blk[B_W2, i],
            blk[B_W3, i])


# Longer than 60 lines on purpose: a compiled kernel whose loops over ticks, lanes
# and sub-steps must stay in one function for LLVM to keep the block's state in
# registers and vectorise the lane loop (a call boundary with arrays brings numba's
# reference counting into the loop; see docs/simulation.md).
@inline_kernel
def _advance_blocks(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                    rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext, w, plant_step):
    """All ticks of all variants, ``vb = w // n_axes`` variants at a time (lane =
    axis * vb + variant in the block). Padding lanes mirror lane 0 and are not
    written back."""
    n_axes = xs.shape[0]
    n_var = xs.shape[2]
    shared_in = inputs.shape[2] == 1
    do_rec = rec.shape[0] > 0
    vb = w // n_axes  # variants per block
    # the silicone in series (simulate.run: all or none): plant_step is _rk4_block_series
    series = pc[PC_K_SIL, 0] > 0.0
    ts = cc[CC_TS, 0]
    inv_ts = cc[CC_INV_TS, 0]
    h = ts / substeps
    # local, with compile-time strides (w is a constant at both call sites): the
    # lane loop then vectorises without run-time alias checks, which a
    # caller-owned buffer of run-time shape would need (LLVM gives up on them)
    blk = np.empty((N_B, w))
    pad = np.empty(w, dtype=np.int64)  # lanes of the block that carry no variant
    for j0 in range(0, n_var, vb):
        nvb = min(vb, n_var - j0)
        # gather constants and states once per call
        n_pad = 0
        for i in range(w):
            ax = i // vb
            jl = i - ax * vb
            if ax >= n_axes or jl >= nvb:
                pad[n_pad] = i
                n_pad += 1
                ax = 0
                jl = 0
            j = j0 + jl
            for r in range(N_PLANT_CONSTS):
                blk[B_PC + r, i] = pc[r, j]
            if n_axes == 3:  # x and y carry the z cylinder; z lifts its moving parts
                if ax == 2:
                    blk[B_PC + PC_F_OFF, i] = pc[PC_F_OFF_Z, j]
                    blk[B_PC + PC_K_SIL, i] = pc[PC_K_SIL_Z, j]
                    blk[B_PC + PC_B_SIL, i] = pc[PC_B_SIL_Z, j]
                else:
                    blk[B_PC + PC_INV_MASS, i] = pc[PC_INV_MASS_XY3, j]
            blk[B_X, i] = xs[ax, X_POS, j]
            blk[B_V, i] = xs[ax, X_VEL, j]
            blk[B_P1, i] = xs[ax, X_P1, j]
            blk[B_S, i] = xs[ax, X_SPOOL, j]
            blk[B_SD, i] = xs[ax, X_SPOOL_RATE, j]
            blk[B_AF, i] = xs[ax, X_ACC, j]
            blk[B_XF, i] = xs[ax, X_FINGER_POS, j]
            blk[B_VF, i] = xs[ax, X_FINGER_VEL, j]
        for k in range(n_ticks):
            # ---- controller tick of every variant in the block (sample, compute, hold)
            for jl in range(nvb):
                j = j0 + jl
                jin = 0 if shared_in else j
                for ax in range(n_axes):
                    i = ax * vb + jl
                    z = ax * N_NOISE
                    meas[jl, HEAD_PRESSURE, ax] = pressure_reading_pa(
                        sc, j, blk[B_P1, i], noise[j, k, z + NZ_P1])
                    meas[jl, ROD_PRESSURE, ax] = pressure_reading_pa(
                        sc, j, pc[PC_P2, j], noise[j, k, z + NZ_P2])
                    meas[jl, POSITION, ax] = encoder_reading_m(sc, j, blk[B_X, i])
                    meas[jl, ACCELERATION, ax] = accel_reading_m_per_s2(
                        sc, j, blk[B_AF, i], noise[j, k, z + NZ_ACC])
                    fr_ext[jl, ax] = inputs[k, ax * N_INPUT + IN_FREF, jin]
            controller_ticks(cc, cs, j0, nvb, meas, fr_ext, lumps, regions, tissue_out, ctl_out)
            for jl in range(nvb):
                j = j0 + jl
                jin = 0 if shared_in else j
                for ax in range(n_axes):
                    i = ax * vb + jl
                    b = ax * N_INPUT
                    v_over = inputs[k, b + IN_VOLT, jin]
                    u = ctl_out[jl, CO_VOLT, ax] if np.isnan(v_over) else v_over
                    volt[ax, j] = u
                    # operator intent over the tick: position interpolated linearly,
                    # f_op = f0 + df * (t - t_k) / ts - kh x - bh v
                    xa = inputs[k, b + IN_X, jin]
                    dxa = inputs[k + 1, b + IN_X, jin] - xa
                    kh = inputs[k, b + IN_K, jin]
                    bh = inputs[k, b + IN_B, jin]
                    s_cmd = spool_command(consts_at(blk, i), u)
                    blk[B_SCMD, i] = s_cmd
                    blk[B_G3, i] = blk[PC_SP_S3G, i] * s_cmd
                    blk[B_G4, i] = blk[PC_SP_S4G, i] * s_cmd
                    blk[B_GS, i] = blk[PC_SP_SG, i] * s_cmd
                    blk[B_GD, i] = blk[PC_SP_DG, i] * s_cmd
                    blk[B_F0, i] = inputs[k, b + IN_F, jin] + kh * xa + bh * dxa * inv_ts
                    blk[B_DF, i] = kh * dxa
                    blk[B_KH, i] = kh
                    blk[B_BH, i] = bh
                if do_rec and k % rec_stride == 0:
                    _record(rec, k // rec_stride, blk, pc, sc, noise, k, j, jl, vb, meas,
                            ctl_out, volt)
            # padding lanes follow lane 0 (so that they stay in its range)
            for i in range(n_pad):
                for r in range(B_X, N_B):
                    blk[r, pad[i]] = blk[r, 0]
            # ---- plant: RK4 sub-steps with the command held (ZOH)
            plant_step(blk, substeps, h, w)
        # scatter the states back
        for jl in range(nvb):
            j = j0 + jl
            for ax in range(n_axes):
                i = ax * vb + jl
                xs[ax, X_POS, j] = blk[B_X, i]
                xs[ax, X_VEL, j] = blk[B_V, i]
                xs[ax, X_P1, j] = blk[B_P1, i]
                xs[ax, X_SPOOL, j] = blk[B_S, i]
                xs[ax, X_SPOOL_RATE, j] = blk[B_SD, i]
                xs[ax, X_ACC, j] = blk[B_AF, i]
                # with the rigid contact the finger moves with the platform
                xs[ax, X_FINGER_POS, j] = blk[B_XF if series else B_X, i]
                xs[ax, X_FINGER_VEL, j] = blk[B_VF if series else B_V, i]


@kernel
def _record(rec, r, blk, pc, sc, noise, k, j, jl, vb, meas, ctl_out, volt):
    """Write row ``r`` of the recording for variant ``j`` at the start of tick ``k``.

    A call rather than inlined code: it runs on recorded ticks only, and inlined
    code that receives arrays and branches keeps numba's reference counting of
    those arrays in the caller's loop (see control.dob.controller_ticks).
    """
    n_axes = meas.shape[2]
    for ax in range(n_axes):
        i = ax * vb + jl
        x = blk[B_X, i]
        v = blk[B_V, i]
        p1 = blk[B_P1, i]
        c = consts_at(blk, i)
        if c[PC_K_SIL] > 0.0:  # in series: the platform feels the silicone only
            f0 = silicone_force_n(c, x, v, blk[B_XF, i], blk[B_VF, i])
            kh = 0.0
            bh = 0.0
        else:
            f0 = blk[B_F0, i]
            kh = blk[B_KH, i]
            bh = blk[B_BH, i]
        d = axis_derivative_c(c, x, v, p1, blk[B_S, i], blk[B_SD, i], blk[B_AF, i],
                              blk[B_SCMD, i], f0, kh, bh)
        f_op = d[6]
        o = ax * N_REC
        rec[r, o + R_POS, j] = x
        rec[r, o + R_VEL, j] = v
        rec[r, o + R_P1, j] = p1
        rec[r, o + R_FG, j] = generation_force_n(pc, j, p1)
        rec[r, o + R_SPOOL, j] = blk[B_S, i]
        rec[r, o + R_FG_MEAS, j] = ctl_out[jl, CO_FG, ax]
        rec[r, o + R_FD, j] = ctl_out[jl, CO_FD, ax]
        rec[r, o + R_FR, j] = ctl_out[jl, CO_FR, ax]
        rec[r, o + R_VOLT, j] = volt[ax, j]
        rec[r, o + R_FSENS, j] = force_reading_n(
            sc, j, sensed_contact_force_n(pc, j, f_op, d[1]),
            noise[j, k, ax * N_NOISE + NZ_FORCE])
        rec[r, o + R_FOP, j] = f_op
        rec[r, o + R_POS_MEAS, j] = meas[jl, POSITION, ax]
        rec[r, o + R_ACC_MEAS, j] = meas[jl, ACCELERATION, ax]
        rec[r, o + R_VEL_EST, j] = ctl_out[jl, CO_VEL, ax]
        rec[r, o + R_P1_MEAS, j] = meas[jl, HEAD_PRESSURE, ax]
        rec[r, o + R_P2_MEAS, j] = meas[jl, ROD_PRESSURE, ax]


@inline_kernel
def _lane_start(blk, i, hh):
    """A lane's state, held inputs and constants at a sub-step's start, with the
    spool's stage positions (closed-form RK4, see plant.hifi.rk4_linear_coefficients)."""
    c = consts_at(blk, i)
    s0 = blk[B_S, i]
    d0 = blk[B_SD, i]
    s2 = s0 + hh * d0
    s3 = c[PC_SP_S3A] * s0 + c[PC_SP_S3B] * d0 + blk[B_G3, i]
    s4 = c[PC_SP_S4A] * s0 + c[PC_SP_S4B] * d0 + blk[B_G4, i]
    return (c, blk[B_X, i], blk[B_V, i], blk[B_P1, i], s0, d0, blk[B_AF, i], s2, s3, s4,
            blk[B_F0, i], blk[B_DF, i], blk[B_KH, i], blk[B_BH, i])


@inline_kernel
def _lane_end(blk, i, c, x0, v0, p1, s0, d0, af0, h6, v2, v3, v4, a1, a2, a3, a4):
    """Write a lane's state after the sub-step (RK4 weights; the head pressure ``p1``
    from :func:`_etd_start`'s weights; linear parts in closed form). A function of the
    sub-step's start values only, so writing a lane twice is harmless."""
    blk[B_X, i] = x0 + h6 * (v0 + 2.0 * (v2 + v3) + v4)
    blk[B_V, i] = v0 + h6 * (a1 + 2.0 * (a2 + a3) + a4)
    blk[B_P1, i] = p1
    blk[B_S, i] = c[PC_SP_SA] * s0 + c[PC_SP_SB] * d0 + blk[B_GS, i]
    blk[B_SD, i] = c[PC_SP_DA] * s0 + c[PC_SP_DB] * d0 + blk[B_GD, i]
    blk[B_AF, i] = (c[PC_AF_R] * af0 + c[PC_AF_C1] * a1 + c[PC_AF_C2] * a2
                    + c[PC_AF_C3] * a3 + c[PC_AF_C4] * a4)


@inline_kernel
def _rk4_block(blk, substeps, h, w):
    """``substeps`` RK4 steps of the ``w`` lanes held in ``blk`` (see ``B_*`` rows).

    Classical RK4 of the axis state, the head pressure by exponential RK4 along its own
    slope (:func:`_etd_start`; RK4 itself with ``plant_integrator = "rk4"``). The
    nonlinear part (position, velocity, head pressure) is evaluated stage by stage;
    the spool and the accelerometer lag are linear, so their stage values and update are the same
    RK4 written in closed form (plant.hifi.rk4_linear_coefficients).

    A batch block interleaves lanes i and i + w/2 stage by stage: two independent
    dependency chains in flight keep the divider and the vector units busy at
    the same time (about 15 % faster than one after the other). A block of
    ``_W_SMALL`` lanes (one device) is one vector: there the "pair" is the lane
    with itself, which the compiler folds into one chain.
    """
    hh = 0.5 * h
    h6 = h / 6.0
    inv_sub = 1.0 / substeps
    half = w // 2 if w > _W_SMALL else w
    offset = half if w > _W_SMALL else 0
    for sub in range(substeps):
        # fraction of the tick elapsed at the sub-step's start, middle and end
        f0 = sub * inv_sub
        f1 = (sub + 0.5) * inv_sub
        f2 = (sub + 1.0) * inv_sub
        _etd_pass(blk, h, w)
        for i in range(half):
            j = i + offset
            ca, xa, va, pa, sa, da, ea, sa2, sa3, sa4, fa, dfa, ka, ba = _lane_start(blk, i, hh)
            cb, xb, vb, pb, sb, db, eb, sb2, sb3, sb4, fb, dfb, kb, bb = _lane_start(blk, j, hh)
            la, ea2, ga, w1a, w2a, w3a = _etd_of(blk, i)
            lb, eb2, gb, w1b, w2b, w3b = _etd_of(blk, j)
            a1a, q1a, _f = axis_rates_c(ca, xa, va, pa, sa, fa + dfa * f0, ka, ba)
            a1b, q1b, _f = axis_rates_c(cb, xb, vb, pb, sb, fb + dfb * f0, kb, bb)
            d2a = ga * q1a
            d2b = gb * q1b
            v2a, a2a, q2a = _stage(ca, xa, pa + d2a, sa2, fa + dfa * f1, ka, ba, hh, va, va, a1a)
            v2b, a2b, q2b = _stage(cb, xb, pb + d2b, sb2, fb + dfb * f1, kb, bb, hh, vb, vb, a1b)
            m2a = q2a - la * d2a
            m2b = q2b - lb * d2b
            d3a = ga * m2a
            d3b = gb * m2b
            v3a, a3a, q3a = _stage(ca, xa, pa + d3a, sa3, fa + dfa * f1, ka, ba, hh, va, v2a, a2a)
            v3b, a3b, q3b = _stage(cb, xb, pb + d3b, sb3, fb + dfb * f1, kb, bb, hh, vb, v2b, a2b)
            m3a = q3a - la * d3a
            m3b = q3b - lb * d3b
            d4a = ea2 * d2a + ga * (2.0 * m3a - q1a)
            d4b = eb2 * d2b + gb * (2.0 * m3b - q1b)
            v4a, a4a, q4a = _stage(ca, xa, pa + d4a, sa4, fa + dfa * f2, ka, ba, h, va, v3a, a3a)
            v4b, a4b, q4b = _stage(cb, xb, pb + d4b, sb4, fb + dfb * f2, kb, bb, h, vb, v3b, a3b)
            p1a = pa + (w1a * q1a + w2a * (m2a + m3a) + w3a * (q4a - la * d4a))
            p1b = pb + (w1b * q1b + w2b * (m2b + m3b) + w3b * (q4b - lb * d4b))
            _lane_end(blk, i, ca, xa, va, p1a, sa, da, ea, h6, v2a, v3a, v4a, a1a, a2a, a3a, a4a)
            _lane_end(blk, j, cb, xb, vb, p1b, sb, db, eb, h6, v2b, v3b, v4b, a1b, a2b, a3b, a4b)


@inline_kernel
def _series_rates(c, x, v, p, s, y, w, f_free, kh, bh):
    """Rates of a lane with the silicone in series: the platform's acceleration and
    dp1/dt under the silicone's force, and the fingertip's acceleration (the fingertip
    at position y, velocity w, held by the hand's impedance; see plant.silicone)."""
    fs = silicone_force_n(c, x, v, y, w)
    a, q, _f = axis_rates_c(c, x, v, p, s, fs, 0.0, 0.0)
    g = (f_free - kh * y - bh * w - fs) * c[PC_INV_FINGER_MASS]
    return a, q, g


@inline_kernel
def _rk4_block_series(blk, substeps, h, w):
    """:func:`_rk4_block` with the silicone breast model in series: the fingertip's
    position and velocity are two more RK4 states per lane (one lane after the other;
    the rigid contact keeps the interleaved fast path)."""
    hh = 0.5 * h
    h6 = h / 6.0
    inv_sub = 1.0 / substeps
    for sub in range(substeps):
        f0 = sub * inv_sub
        f1 = (sub + 0.5) * inv_sub
        f2 = (sub + 1.0) * inv_sub
        _etd_pass(blk, h, w)
        for i in range(w):
            c, x0, v0, p0, s0, d0, e0, s2, s3, s4, ff, dff, kh, bh = _lane_start(blk, i, hh)
            y0 = blk[B_XF, i]
            w0 = blk[B_VF, i]
            lam, e2, g, w1, w2, w3 = _etd_of(blk, i)
            a1, q1, g1 = _series_rates(c, x0, v0, p0, s0, y0, w0, ff + dff * f0, kh, bh)
            v2 = v0 + hh * a1
            u2 = w0 + hh * g1
            d2 = g * q1
            a2, q2, g2 = _series_rates(c, x0 + hh * v0, v2, p0 + d2, s2, y0 + hh * w0, u2,
                                       ff + dff * f1, kh, bh)
            v3 = v0 + hh * a2
            u3 = w0 + hh * g2
            m2 = q2 - lam * d2
            d3 = g * m2
            a3, q3, g3 = _series_rates(c, x0 + hh * v2, v3, p0 + d3, s3, y0 + hh * u2, u3,
                                       ff + dff * f1, kh, bh)
            v4 = v0 + h * a3
            u4 = w0 + h * g3
            m3 = q3 - lam * d3
            d4 = e2 * d2 + g * (2.0 * m3 - q1)
            a4, q4, g4 = _series_rates(c, x0 + h * v3, v4, p0 + d4, s4, y0 + h * u3, u4,
                                       ff + dff * f2, kh, bh)
            p1 = p0 + (w1 * q1 + w2 * (m2 + m3) + w3 * (q4 - lam * d4))
            _lane_end(blk, i, c, x0, v0, p1, s0, d0, e0, h6, v2, v3, v4, a1, a2, a3, a4)
            blk[B_XF, i] = y0 + h6 * (w0 + 2.0 * (u2 + u3) + u4)
            blk[B_VF, i] = w0 + h6 * (g1 + 2.0 * (g2 + g3) + g4)


def scratch(n_axes: int, n_var: int) -> tuple[np.ndarray, ...]:
    """Caller-owned scratch buffers of :func:`run_closed_loop`."""
    return (np.zeros((_W, 5, n_axes)), np.zeros((_W, N_CONTROL_OUT, n_axes)),
            np.zeros((n_axes, n_var)), np.zeros(3), np.zeros((_W, n_axes)))


KERNELS = {"small": _closed_loop_small, "batch": _closed_loop_batch,
           "small_series": _closed_loop_small_series, "batch_series": _closed_loop_batch_series}
"""The closed-loop kernels by name: block width (``small``: one device, ``batch``) and
contact (``_series``: the silicone breast model between finger and platform)."""

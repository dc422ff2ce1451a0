"""The closed-loop simulation kernel: controller ticks with zero-order hold,
fixed-step RK4 plant sub-steps in between, a batch dimension innermost.

Layout (Drake/MuJoCo style: a fixed model, a mutable state, a free function):

- ``pc`` (N_PLANT_CONSTS, n_var), ``sc`` (N_SENSOR_CONSTS, n_var),
  ``cc`` (N_CONTROL_CONSTS, n_var): folded constants, one column per variant;
- ``xs`` (n_axes, N_STATE, n_var): plant state; ``cs`` (n_axes, N_CONTROL_STATE,
  n_var): controller state; both advanced in place;
- ``inputs`` (n_ticks + 1, n_axes * N_INPUT, n_in) with n_in = 1 (shared by all
  variants) or n_var: operator intent sampled at the ticks (the intended
  position is interpolated linearly between ticks), an external force
  reference and an optional valve-voltage override (NaN = closed loop);
- ``noise`` (n_ticks, n_axes * N_NOISE, n_var): seeded standard normals;
- ``rec`` (n_rec, n_axes * N_REC, n_var): what a tick records (n_rec = 0 to skip).

The same function runs one device in real time (n_ticks = 1 per call, n_var =
1) and thousands of variants as a batch: the inner loop over variants is
branch-light scalar code that LLVM vectorises.
"""

from __future__ import annotations

import numpy as np

from .._jit import inline_kernel, kernel
from ..control.dob import (
    CC_TS,
    CO_FD,
    CO_FG,
    CO_FR,
    CO_VEL,
    CO_VOLT,
    N_CONTROL_OUT,
    controller_tick,
)
from ..plant.hifi import (
    N_PLANT_CONSTS,
    PC_FINGER_MASS,
    PC_P2,
    X_ACC,
    X_P1,
    X_POS,
    X_SPOOL,
    X_SPOOL_RATE,
    X_VEL,
    axis_derivative,
    axis_derivative_c,
    consts_at,
    generation_force_n,
)
from ..plant.sensors import (
    N_NOISE,
    NZ_ACC,
    NZ_FORCE,
    NZ_P1,
    NZ_P2,
    accel_reading_m_per_s2,
    encoder_reading_m,
    force_reading_n,
    pressure_reading_pa,
)

# operator / reference inputs per axis
IN_X, IN_F, IN_K, IN_B, IN_FREF, IN_VOLT = range(6)
N_INPUT = 6
INPUT_NAMES = ("intent_position_m", "intent_force_n", "finger_stiffness_n_per_m",
               "finger_damping_n_s_per_m", "force_reference_n", "voltage_override_v")

# recorded channels per axis
(R_POS, R_VEL, R_P1, R_FG, R_SPOOL, R_FG_MEAS, R_FD, R_FR, R_VOLT, R_FSENS, R_FOP,
 R_POS_MEAS, R_ACC_MEAS, R_VEL_EST) = range(14)
N_REC = 14
REC_CHANNELS = (
    ("position_m", "m"), ("velocity_m_per_s", "m/s"), ("head_pressure_pa", "Pa"),
    ("generation_force_n", "N"), ("spool_position", "1"), ("measured_force_n", "N"),
    ("force_demand_n", "N"), ("reference_force_n", "N"), ("valve_voltage_v", "V"),
    ("force_sensor_n", "N"), ("operator_force_n", "N"), ("encoder_position_m", "m"),
    ("accelerometer_m_per_s2", "m/s^2"), ("velocity_estimate_m_per_s", "m/s"),
)


@kernel
def run_closed_loop(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, substeps,
                    rec, rec_stride, meas, ctl_out, volt, tissue_out, fr_ext):
    """Advance every variant by ``n_ticks`` controller periods (see module doc).

    ``meas`` (5, n_axes), ``ctl_out`` (N_CONTROL_OUT, n_axes), ``volt``
    (n_axes, n_var), ``tissue_out`` (3,) and ``fr_ext`` (n_axes,) are caller-owned
    scratch buffers, so the kernel allocates nothing.
    """
    n_axes = xs.shape[0]
    n_var = xs.shape[2]
    shared_in = inputs.shape[2] == 1
    do_rec = rec.shape[0] > 0
    for k in range(n_ticks):
        # ---- controller tick for every variant (sample, compute, hold)
        for j in range(n_var):
            jin = 0 if shared_in else j
            for ax in range(n_axes):
                z = ax * N_NOISE
                meas[0, ax] = pressure_reading_pa(sc, j, xs[ax, X_P1, j], noise[k, z + NZ_P1, j])
                meas[1, ax] = pressure_reading_pa(sc, j, pc[PC_P2, j], noise[k, z + NZ_P2, j])
                meas[2, ax] = encoder_reading_m(sc, j, xs[ax, X_POS, j])
                meas[3, ax] = accel_reading_m_per_s2(sc, j, xs[ax, X_ACC, j],
                                                     noise[k, z + NZ_ACC, j])
                fr_ext[ax] = inputs[k, ax * N_INPUT + IN_FREF, jin]
            controller_tick(cc, cs, j, meas, fr_ext, lumps, regions, tissue_out, ctl_out)
            for ax in range(n_axes):
                b = ax * N_INPUT
                v_over = inputs[k, b + IN_VOLT, jin]
                volt[ax, j] = ctl_out[CO_VOLT, ax] if np.isnan(v_over) else v_over
            if do_rec and k % rec_stride == 0:
                r = k // rec_stride
                for ax in range(n_axes):
                    b = ax * N_INPUT
                    x = xs[ax, X_POS, j]
                    v = xs[ax, X_VEL, j]
                    xi = inputs[k, b + IN_X, jin]
                    vi = (inputs[k + 1, b + IN_X, jin] - xi) / cc[CC_TS, j]
                    d = axis_derivative(pc, j, x, v, xs[ax, X_P1, j], xs[ax, X_SPOOL, j],
                                        xs[ax, X_SPOOL_RATE, j], xs[ax, X_ACC, j], volt[ax, j],
                                        xi, vi, inputs[k, b + IN_F, jin],
                                        inputs[k, b + IN_K, jin], inputs[k, b + IN_B, jin])
                    f_op = d[6]
                    o = ax * N_REC
                    rec[r, o + R_POS, j] = x
                    rec[r, o + R_VEL, j] = v
                    rec[r, o + R_P1, j] = xs[ax, X_P1, j]
                    rec[r, o + R_FG, j] = generation_force_n(pc, j, xs[ax, X_P1, j])
                    rec[r, o + R_SPOOL, j] = xs[ax, X_SPOOL, j]
                    rec[r, o + R_FG_MEAS, j] = ctl_out[CO_FG, ax]
                    rec[r, o + R_FD, j] = ctl_out[CO_FD, ax]
                    rec[r, o + R_FR, j] = ctl_out[CO_FR, ax]
                    rec[r, o + R_VOLT, j] = volt[ax, j]
                    # the force sensor sits between finger and platform: it sees the
                    # operator force minus what accelerates the finger's own mass
                    rec[r, o + R_FSENS, j] = force_reading_n(
                        sc, j, f_op - pc[PC_FINGER_MASS, j] * d[1],
                        noise[k, ax * N_NOISE + NZ_FORCE, j])
                    rec[r, o + R_FOP, j] = f_op
                    rec[r, o + R_POS_MEAS, j] = meas[2, ax]
                    rec[r, o + R_ACC_MEAS, j] = meas[3, ax]
                    rec[r, o + R_VEL_EST, j] = ctl_out[CO_VEL, ax]
        # ---- plant: RK4 sub-steps with the command held (ZOH)
        ts = cc[CC_TS, 0]
        n_lanes = n_axes * n_var
        # Lanes (axis, variant) are independent over the controller period. They
        # are advanced in blocks of _W (all sub-steps inside the block, state in a
        # small contiguous buffer), so the loop over the block's lanes is one
        # straight vector loop with no aliasing that LLVM can vectorise.
        if n_lanes <= 2:
            _plant_blocks(pc, xs, inputs, volt, k, n_var, shared_in, ts, substeps, 2)
        else:
            _plant_blocks(pc, xs, inputs, volt, k, n_var, shared_in, ts, substeps, _W)


_W = 8  # lanes per block in a batch (two AVX2 vectors of doubles)

# rows of a block buffer: the plant constants (same rows as ``pc``, so the block
# is itself a ``pc`` for axis_derivative), then the state and the held inputs
(B_X, B_V, B_P1, B_S, B_SD, B_AF, B_XA, B_DXA, B_VI, B_FI, B_KH, B_BH, B_U) = range(
    N_PLANT_CONSTS, N_PLANT_CONSTS + 13)
B_PC = 0
N_B = N_PLANT_CONSTS + 13


@inline_kernel
def _plant_blocks(pc, xs, inputs, volt, k, n_var, shared_in, ts, substeps, w):
    """RK4 sub-steps of all lanes over one controller period, ``w`` lanes at a time."""
    n_axes = xs.shape[0]
    n_lanes = n_axes * n_var
    blk = np.empty((N_B, w))  # one small allocation per call
    h = ts / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    for l0 in range(0, n_lanes, w):
        # gather the block (lanes past the end repeat the last lane; not written back)
        ax = l0 // n_var
        j = l0 - ax * n_var
        n_valid = min(w, n_lanes - l0)
        for i in range(w):
            if i < n_valid:
                jin = 0 if shared_in else j
                b = ax * N_INPUT
                xa = inputs[k, b + IN_X, jin]
                xb = inputs[k + 1, b + IN_X, jin]
                blk[B_X, i] = xs[ax, X_POS, j]
                blk[B_V, i] = xs[ax, X_VEL, j]
                blk[B_P1, i] = xs[ax, X_P1, j]
                blk[B_S, i] = xs[ax, X_SPOOL, j]
                blk[B_SD, i] = xs[ax, X_SPOOL_RATE, j]
                blk[B_AF, i] = xs[ax, X_ACC, j]
                blk[B_XA, i] = xa
                blk[B_DXA, i] = xb - xa
                blk[B_VI, i] = (xb - xa) / ts
                blk[B_FI, i] = inputs[k, b + IN_F, jin]
                blk[B_KH, i] = inputs[k, b + IN_K, jin]
                blk[B_BH, i] = inputs[k, b + IN_B, jin]
                blk[B_U, i] = volt[ax, j]
                for r in range(N_PLANT_CONSTS):
                    blk[B_PC + r, i] = pc[r, j]
                j += 1
                if j == n_var:
                    j = 0
                    ax += 1
            else:
                for r in range(N_B):
                    blk[r, i] = blk[r, n_valid - 1]
        _rk4_block(blk, substeps, h, hh, h6, w)
        # scatter the state back
        ax = l0 // n_var
        j = l0 - ax * n_var
        for i in range(n_valid):
            xs[ax, X_POS, j] = blk[B_X, i]
            xs[ax, X_VEL, j] = blk[B_V, i]
            xs[ax, X_P1, j] = blk[B_P1, i]
            xs[ax, X_SPOOL, j] = blk[B_S, i]
            xs[ax, X_SPOOL_RATE, j] = blk[B_SD, i]
            xs[ax, X_ACC, j] = blk[B_AF, i]
            j += 1
            if j == n_var:
                j = 0
                ax += 1


@inline_kernel
def _rk4_block(blk, substeps, h, hh, h6, w):
    """``substeps`` RK4 steps of the ``w`` lanes held in ``blk`` (see ``B_*`` rows)."""
    for sub in range(substeps):
        f0 = sub / substeps
        f1 = (sub + 0.5) / substeps
        f2 = (sub + 1.0) / substeps
        for i in range(w):
            x0 = blk[B_X, i]
            v0 = blk[B_V, i]
            p0 = blk[B_P1, i]
            s0 = blk[B_S, i]
            d0 = blk[B_SD, i]
            a0 = blk[B_AF, i]
            u = blk[B_U, i]
            xa = blk[B_XA, i]
            dxa = blk[B_DXA, i]
            vi = blk[B_VI, i]
            fi = blk[B_FI, i]
            kh = blk[B_KH, i]
            bh = blk[B_BH, i]
            c = consts_at(blk, i)
            xi0 = xa + dxa * f0
            xi1 = xa + dxa * f1
            xi2 = xa + dxa * f2
            k1 = axis_derivative_c(c, x0, v0, p0, s0, d0, a0, u, xi0, vi, fi, kh, bh)
            k2 = axis_derivative_c(c, x0 + hh * k1[0], v0 + hh * k1[1], p0 + hh * k1[2],
                                   s0 + hh * k1[3], d0 + hh * k1[4], a0 + hh * k1[5], u, xi1,
                                 vi, fi, kh, bh)
            k3 = axis_derivative_c(c, x0 + hh * k2[0], v0 + hh * k2[1], p0 + hh * k2[2],
                                 s0 + hh * k2[3], d0 + hh * k2[4], a0 + hh * k2[5], u, xi1,
                                 vi, fi, kh, bh)
            k4 = axis_derivative_c(c, x0 + h * k3[0], v0 + h * k3[1], p0 + h * k3[2],
                                 s0 + h * k3[3], d0 + h * k3[4], a0 + h * k3[5], u, xi2,
                                 vi, fi, kh, bh)
            blk[B_X, i] = x0 + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            blk[B_V, i] = v0 + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            blk[B_P1, i] = p0 + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            blk[B_S, i] = s0 + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
            blk[B_SD, i] = d0 + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
            blk[B_AF, i] = a0 + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5])


def scratch(n_axes: int, n_var: int) -> tuple[np.ndarray, ...]:
    """Caller-owned scratch buffers of :func:`run_closed_loop`."""
    return (np.zeros((5, n_axes)), np.zeros((N_CONTROL_OUT, n_axes)),
            np.zeros((n_axes, n_var)), np.zeros(3), np.zeros(n_axes))

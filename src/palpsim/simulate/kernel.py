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
    PC_FINGER_MASS,
    PC_P2,
    X_ACC,
    X_P1,
    X_POS,
    X_SPOOL,
    X_SPOOL_RATE,
    X_VEL,
    axis_derivative,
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
        h = ts / substeps
        n_lanes = n_axes * n_var
        # Sub-steps outermost; inside, the (axis, variant) lanes are independent.
        # Lanes are advanced two at a time in one straight-line body, so the CPU
        # overlaps two dependent RK4 chains (the single run is latency-bound).
        for sub in range(substeps):
            f0 = sub / substeps
            f1 = (sub + 0.5) / substeps
            f2 = (sub + 1.0) / substeps
            for lane in range(0, n_lanes - 1, 2):
                _rk4_pair(pc, xs, inputs, volt, k, lane, n_var, shared_in, ts, h, f0, f1, f2)
            if n_lanes % 2:
                _rk4_pair(pc, xs, inputs, volt, k, n_lanes - 1, n_var, shared_in, ts, h,
                          f0, f1, f2, True)


@inline_kernel
def _lane(pc, xs, inputs, volt, k, lane, n_var, shared_in, ts, f0, f1, f2):
    ax = lane // n_var
    j = lane - ax * n_var
    jin = 0 if shared_in else j
    b = ax * N_INPUT
    xa = inputs[k, b + IN_X, jin]
    xb = inputs[k + 1, b + IN_X, jin]
    return (ax, j, xa + (xb - xa) * f0, xa + (xb - xa) * f1, xa + (xb - xa) * f2,
            (xb - xa) / ts, inputs[k, b + IN_F, jin], inputs[k, b + IN_K, jin],
            inputs[k, b + IN_B, jin], volt[ax, j])


@inline_kernel
def _rk4_pair(pc, xs, inputs, volt, k, lane, n_var, shared_in, ts, h, f0, f1, f2, single=False):
    """One RK4 step of lanes ``lane`` and ``lane + 1`` (or of ``lane`` alone)."""
    la = lane
    lb = lane if single else lane + 1
    ax_a, j_a, xi0a, xi1a, xi2a, via, fia, kha, bha, ua = _lane(
        pc, xs, inputs, volt, k, la, n_var, shared_in, ts, f0, f1, f2)
    ax_b, j_b, xi0b, xi1b, xi2b, vib, fib, khb, bhb, ub = _lane(
        pc, xs, inputs, volt, k, lb, n_var, shared_in, ts, f0, f1, f2)
    xa0 = xs[ax_a, X_POS, j_a]
    va0 = xs[ax_a, X_VEL, j_a]
    pa0 = xs[ax_a, X_P1, j_a]
    sa0 = xs[ax_a, X_SPOOL, j_a]
    da0 = xs[ax_a, X_SPOOL_RATE, j_a]
    aa0 = xs[ax_a, X_ACC, j_a]
    xb0 = xs[ax_b, X_POS, j_b]
    vb0 = xs[ax_b, X_VEL, j_b]
    pb0 = xs[ax_b, X_P1, j_b]
    sb0 = xs[ax_b, X_SPOOL, j_b]
    db0 = xs[ax_b, X_SPOOL_RATE, j_b]
    ab0 = xs[ax_b, X_ACC, j_b]
    hh = 0.5 * h
    ka1 = axis_derivative(pc, j_a, xa0, va0, pa0, sa0, da0, aa0, ua, xi0a, via, fia, kha, bha)
    kb1 = axis_derivative(pc, j_b, xb0, vb0, pb0, sb0, db0, ab0, ub, xi0b, vib, fib, khb, bhb)
    ka2 = axis_derivative(pc, j_a, xa0 + hh * ka1[0], va0 + hh * ka1[1], pa0 + hh * ka1[2],
                          sa0 + hh * ka1[3], da0 + hh * ka1[4], aa0 + hh * ka1[5], ua, xi1a,
                          via, fia, kha, bha)
    kb2 = axis_derivative(pc, j_b, xb0 + hh * kb1[0], vb0 + hh * kb1[1], pb0 + hh * kb1[2],
                          sb0 + hh * kb1[3], db0 + hh * kb1[4], ab0 + hh * kb1[5], ub, xi1b,
                          vib, fib, khb, bhb)
    ka3 = axis_derivative(pc, j_a, xa0 + hh * ka2[0], va0 + hh * ka2[1], pa0 + hh * ka2[2],
                          sa0 + hh * ka2[3], da0 + hh * ka2[4], aa0 + hh * ka2[5], ua, xi1a,
                          via, fia, kha, bha)
    kb3 = axis_derivative(pc, j_b, xb0 + hh * kb2[0], vb0 + hh * kb2[1], pb0 + hh * kb2[2],
                          sb0 + hh * kb2[3], db0 + hh * kb2[4], ab0 + hh * kb2[5], ub, xi1b,
                          vib, fib, khb, bhb)
    ka4 = axis_derivative(pc, j_a, xa0 + h * ka3[0], va0 + h * ka3[1], pa0 + h * ka3[2],
                          sa0 + h * ka3[3], da0 + h * ka3[4], aa0 + h * ka3[5], ua, xi2a,
                          via, fia, kha, bha)
    kb4 = axis_derivative(pc, j_b, xb0 + h * kb3[0], vb0 + h * kb3[1], pb0 + h * kb3[2],
                          sb0 + h * kb3[3], db0 + h * kb3[4], ab0 + h * kb3[5], ub, xi2b,
                          vib, fib, khb, bhb)
    h6 = h / 6.0
    xs[ax_a, X_POS, j_a] = xa0 + h6 * (ka1[0] + 2.0 * (ka2[0] + ka3[0]) + ka4[0])
    xs[ax_a, X_VEL, j_a] = va0 + h6 * (ka1[1] + 2.0 * (ka2[1] + ka3[1]) + ka4[1])
    xs[ax_a, X_P1, j_a] = pa0 + h6 * (ka1[2] + 2.0 * (ka2[2] + ka3[2]) + ka4[2])
    xs[ax_a, X_SPOOL, j_a] = sa0 + h6 * (ka1[3] + 2.0 * (ka2[3] + ka3[3]) + ka4[3])
    xs[ax_a, X_SPOOL_RATE, j_a] = da0 + h6 * (ka1[4] + 2.0 * (ka2[4] + ka3[4]) + ka4[4])
    xs[ax_a, X_ACC, j_a] = aa0 + h6 * (ka1[5] + 2.0 * (ka2[5] + ka3[5]) + ka4[5])
    if not single:
        xs[ax_b, X_POS, j_b] = xb0 + h6 * (kb1[0] + 2.0 * (kb2[0] + kb3[0]) + kb4[0])
        xs[ax_b, X_VEL, j_b] = vb0 + h6 * (kb1[1] + 2.0 * (kb2[1] + kb3[1]) + kb4[1])
        xs[ax_b, X_P1, j_b] = pb0 + h6 * (kb1[2] + 2.0 * (kb2[2] + kb3[2]) + kb4[2])
        xs[ax_b, X_SPOOL, j_b] = sb0 + h6 * (kb1[3] + 2.0 * (kb2[3] + kb3[3]) + kb4[3])
        xs[ax_b, X_SPOOL_RATE, j_b] = db0 + h6 * (kb1[4] + 2.0 * (kb2[4] + kb3[4]) + kb4[4])
        xs[ax_b, X_ACC, j_b] = ab0 + h6 * (kb1[5] + 2.0 * (kb2[5] + kb3[5]) + kb4[5])


def scratch(n_axes: int, n_var: int) -> tuple[np.ndarray, ...]:
    """Caller-owned scratch buffers of :func:`run_closed_loop`."""
    return (np.zeros((5, n_axes)), np.zeros((N_CONTROL_OUT, n_axes)),
            np.zeros((n_axes, n_var)), np.zeros(3), np.zeros(n_axes))

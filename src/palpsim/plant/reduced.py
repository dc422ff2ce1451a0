"""The paper's reduced model, Eq. (1)-(2), per axis, and its closed loop.

    Tp dfg/dt = -fg + Kp u - Kv dl/dt                 (1)
    fg + fl = m d2l/dt2 + b dl/dt                     (2)

with the operator's finger held on the platform (fl = k_h (x_int - x) - b_h v,
its mass added to m). The parameters come from :func:`palpsim.plant.linearize`
of the high-fidelity model. The closed loop uses the same DOB code as the
full controller (``dob_observe``/``dob_command``), without D/A effects, so that
it is linear and can be checked against python-control.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import kernel
from ..control.dob import (
    CC_KPN,
    CS_DHAT,
    CS_FG_PREV,
    CS_STARTED,
    CS_U_PREV,
    dob_command,
    dob_observe,
)
from ..params import DeviceConfig
from .linearize import linearize

RP_TP, RP_KP, RP_KV, RP_INV_MASS, RP_DAMP, RP_KH, RP_BH = range(7)
N_REDUCED_CONSTS = 7


@dataclass(frozen=True)
class ReducedAxis:
    """Eq. (1)-(2) parameters of one axis plus the holding finger."""

    time_constant_s: float
    gain_n_per_v: float
    velocity_gain_n_s_per_m: float
    mass_kg: float
    damping_n_s_per_m: float
    finger_stiffness_n_per_m: float
    finger_damping_n_s_per_m: float

    @classmethod
    def from_config(cls, cfg: DeviceConfig, force_n: float = 0.0, grip: bool = True):
        lin = linearize(cfg, force_n)
        op = cfg.operator
        return cls(lin.time_constant_s, lin.gain_n_per_v, lin.velocity_gain_n_s_per_m,
                   cfg.mechanics.moving_mass_kg + op.finger_mass_kg,
                   cfg.mechanics.viscous_damping_n_s_per_m,
                   op.grip_stiffness_n_per_m if grip else op.finger_stiffness_n_per_m,
                   op.grip_damping_n_s_per_m if grip else op.finger_damping_n_s_per_m)

    def consts(self) -> np.ndarray:
        out = np.zeros(N_REDUCED_CONSTS)
        out[RP_TP] = self.time_constant_s
        out[RP_KP] = self.gain_n_per_v
        out[RP_KV] = self.velocity_gain_n_s_per_m
        out[RP_INV_MASS] = 1.0 / self.mass_kg
        out[RP_DAMP] = self.damping_n_s_per_m
        out[RP_KH] = self.finger_stiffness_n_per_m
        out[RP_BH] = self.finger_damping_n_s_per_m
        return out

    def state_space(self):
        """Continuous (A, B, C, D): states [fg, x, v], inputs [u, x_int], outputs [fg, x]."""
        tp, kp, kv = self.time_constant_s, self.gain_n_per_v, self.velocity_gain_n_s_per_m
        m, b = self.mass_kg, self.damping_n_s_per_m
        kh, bh = self.finger_stiffness_n_per_m, self.finger_damping_n_s_per_m
        a = np.array([[-1 / tp, 0.0, -kv / tp],
                      [0.0, 0.0, 1.0],
                      [1 / m, -kh / m, -(b + bh) / m]])
        bm = np.array([[kp / tp, 0.0], [0.0, 0.0], [0.0, kh / m]])
        c = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return a, bm, c, np.zeros((2, 2))


@kernel
def run_reduced_loop(rp, cc, xs, cs, fd, x_int, n_ticks, substeps, ts, rec):
    """Closed loop of Eq. (1)-(2) with the DOB, one axis per column.

    xs (3, n): [fg, x, v]; cs (n_axes=n, N_CONTROL_STATE, 1) controller state;
    fd (n_ticks, n) demand; x_int (n_ticks, n) finger intent (held);
    rec (n_ticks, 3, n): fg, x, u recorded at each tick before the update.
    """
    n = xs.shape[1]
    h = ts / substeps
    for k in range(n_ticks):
        for ax in range(n):
            fg = xs[0, ax]
            if cs[ax, CS_STARTED, 0] == 0.0:
                cs[ax, CS_FG_PREV, 0] = fg
                cs[ax, CS_U_PREV, 0] = 0.0
                cs[ax, CS_DHAT, 0] = fg / cc[CC_KPN, 0]
                cs[ax, CS_STARTED, 0] = 1.0
            dob_observe(cc, cs, ax, 0, fg)
            u = dob_command(cc, cs, ax, 0, fd[k, ax])
            cs[ax, CS_U_PREV, 0] = u
            rec[k, 0, ax] = fg
            rec[k, 1, ax] = xs[1, ax]
            rec[k, 2, ax] = u
            tp = rp[RP_TP, ax]
            kp = rp[RP_KP, ax]
            kv = rp[RP_KV, ax]
            im = rp[RP_INV_MASS, ax]
            bb = rp[RP_DAMP, ax] + rp[RP_BH, ax]
            kh = rp[RP_KH, ax]
            xi = x_int[k, ax]
            f, x, v = xs[0, ax], xs[1, ax], xs[2, ax]
            for _ in range(substeps):
                f1 = (-f + kp * u - kv * v) / tp
                x1 = v
                v1 = (f + kh * (xi - x) - bb * v) * im
                fa, xa, va = f + 0.5 * h * f1, x + 0.5 * h * x1, v + 0.5 * h * v1
                f2 = (-fa + kp * u - kv * va) / tp
                x2 = va
                v2 = (fa + kh * (xi - xa) - bb * va) * im
                fb, xb, vb = f + 0.5 * h * f2, x + 0.5 * h * x2, v + 0.5 * h * v2
                f3 = (-fb + kp * u - kv * vb) / tp
                x3 = vb
                v3 = (fb + kh * (xi - xb) - bb * vb) * im
                fc, xc, vc = f + h * f3, x + h * x3, v + h * v3
                f4 = (-fc + kp * u - kv * vc) / tp
                x4 = vc
                v4 = (fc + kh * (xi - xc) - bb * vc) * im
                f += h / 6.0 * (f1 + 2.0 * (f2 + f3) + f4)
                x += h / 6.0 * (x1 + 2.0 * (x2 + x3) + x4)
                v += h / 6.0 * (v1 + 2.0 * (v2 + v3) + v4)
            xs[0, ax], xs[1, ax], xs[2, ax] = f, x, v

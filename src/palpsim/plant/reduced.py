"""The paper's reduced model, Eq. (1)-(2), per axis, and its closed loop.

    Tp dfg/dt = -fg + Kp u - Kv dl/dt                 (1)
    fg + fl = m d2l/dt2 + b dl/dt                     (2)

with the operator's finger held on the platform (fl = k_h (x_int - x) - b_h v,
its mass added to m). The parameters come from :func:`palpsim.plant.linearize`
of the high-fidelity model. Its closed
loop with the DOB is :func:`palpsim.simulate.reduced.run_reduced_loop`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import DeviceConfig, ParameterError
from .linearize import linearize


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
        if cfg.breast_model.contact != "rigid":
            raise ParameterError(
                "reduced plant: breast_model.contact = 'silicone' needs the fingertip as a "
                "mass of its own, which the 3-state reduced plant does not have; use the "
                "high-fidelity plant (palpsim.simulate.run)")
        lin = linearize(cfg, force_n)
        op = cfg.operator
        return cls(lin.time_constant_s, lin.gain_n_per_v, lin.velocity_gain_n_s_per_m,
                   cfg.mechanics.moving_mass_kg + op.finger_mass_kg,
                   cfg.mechanics.viscous_damping_n_s_per_m,
                   op.grip_stiffness_n_per_m if grip else op.finger_stiffness_n_per_m,
                   op.grip_damping_n_s_per_m if grip else op.finger_damping_n_s_per_m)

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

    def discrete(self, period_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold (Ad, Bd) over ``period_s`` (states [fg, x, v],
        inputs [u, x_int]): the matrix exponential of [[A, B], [0, 0]] T."""
        from scipy.linalg import expm

        a, b, _, _ = self.state_space()
        m = np.zeros((5, 5))
        m[:3, :3], m[:3, 3:] = a, b
        e = expm(m * float(period_s))
        return e[:3, :3].copy(), e[:3, 3:].copy()

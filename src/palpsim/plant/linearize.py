"""Linearisation of the high-fidelity axis at an operating point.

Returns Tp, Kp, Kv of the paper's Eq. (1), so the reduced model is derived
from the physical one rather than guessed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..layout import PC_A1, PC_INV_VSPAN, PC_VN
from ..params import DeviceConfig
from .hifi import (
    chamber_dp1_dt,
    equilibrium_head_pressure_pa,
    null_spool_positions,
    plant_consts,
)


@dataclass(frozen=True)
class Linearization:
    """Eq. (1) at an operating point: Tp dfg/dt = -fg + Kp u - Kv dl/dt."""

    time_constant_s: float
    gain_n_per_v: float
    velocity_gain_n_s_per_m: float
    head_pressure_pa: float
    spool_position: float
    null_voltage_v: float

    @property
    def gain_rate_n_per_s_v(self) -> float:
        """Kp / Tp: the high-frequency gain (N/s per V)."""
        return self.gain_n_per_v / self.time_constant_s


def linearize(cfg: DeviceConfig, force_n: float = 0.0, position_m: float = 0.0) -> Linearization:
    """Linearise the head-chamber pressure dynamics at generation force ``force_n``.

    Notes
    -----
    With f(p1, s, v) = dp1/dt and fg = A1 p1 - const:
    Tp = -1 / (df/dp1), Kp = A1 (df/ds) (ds/du) Tp, Kv = -A1 (df/dv) Tp.
    The spool is taken at its static position for the command (its ~100 Hz
    dynamics are not part of Eq. (1)).
    """
    pc = plant_consts(cfg)[:, None]
    p1 = equilibrium_head_pressure_pa(cfg, force_n)
    s0 = float(null_spool_positions(pc, np.array([p1]))[0])

    def f(p, s, v):
        return chamber_dp1_dt(pc, 0, p, s, position_m, v)

    dp, ds, dv = 20.0, 1e-5, 1e-4
    fp = (f(p1 + dp, s0, 0.0) - f(p1 - dp, s0, 0.0)) / (2 * dp)
    fs = (f(p1, s0 + ds, 0.0) - f(p1, s0 - ds, 0.0)) / (2 * ds)
    fv = (f(p1, s0, dv) - f(p1, s0, -dv)) / (2 * dv)
    a1 = pc[PC_A1, 0]
    tp = -1.0 / fp
    kp = a1 * fs * pc[PC_INV_VSPAN, 0] * tp
    kv = -a1 * fv * tp
    return Linearization(float(tp), float(kp), float(kv), float(p1), float(s0),
                         float(pc[PC_VN, 0] + s0 / pc[PC_INV_VSPAN, 0]))

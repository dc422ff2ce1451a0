"""The reduced model's closed loop: Eq. (1)-(2) of :mod:`palpsim.plant.reduced`
under the DOB.

The plant is linear, so it is advanced by its exact zero-order-hold
discretisation (:meth:`palpsim.plant.reduced.ReducedAxis.discrete`): one 3x3 and
one 3x2 matrix product per tick and axis, a handful of multiply-adds. The DOB
is the full controller's own code (``dob_observe`` / ``dob_command``) without
D/A effects, so the loop stays linear and is checked against python-control;
``palpsim bench`` times the two.
"""

from __future__ import annotations

import numpy as np

from .._jit import kernel
from ..control.dob import dob_command, dob_observe
from ..layout import CC_KPN, CS_DHAT, CS_FG_PREV, CS_STARTED, CS_U_PREV


@kernel
def run_reduced_loop(ad, bd, cc, xs, cs, fd, x_int, n_ticks, rec):
    """Closed loop of Eq. (1)-(2) with the DOB, one axis per column.

    ad (n, 3, 3), bd (n, 3, 2): each axis's ZOH matrices over one controller
    period (states [fg, x, v], inputs [u, x_int]); xs (3, n): the state;
    cs (n_axes=n, N_CONTROL_STATE, 1) controller state; fd (n_ticks, n) demand;
    x_int (n_ticks, n) finger intent (held over the tick);
    rec (n_ticks, 3, n): fg, x, u recorded at each tick before the update.
    """
    n = xs.shape[1]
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
            xi = x_int[k, ax]
            f, x, v = xs[0, ax], xs[1, ax], xs[2, ax]
            for r in range(3):
                xs[r, ax] = (ad[ax, r, 0] * f + ad[ax, r, 1] * x + ad[ax, r, 2] * v
                             + bd[ax, r, 0] * u + bd[ax, r, 1] * xi)


def reduced_loop_matrices(axes, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Stacked ZOH matrices (ad, bd) of the axes' reduced models over ``period_s``."""
    mats = [a.discrete(period_s) for a in axes]
    return (np.ascontiguousarray(np.stack([m[0] for m in mats])),
            np.ascontiguousarray(np.stack([m[1] for m in mats])))

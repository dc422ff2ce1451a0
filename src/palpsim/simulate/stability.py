"""Is the plant's RK4 step inside RK4's stability region for every mode the plant reaches?

Explicit RK4 diverges on a mode whose h lambda leaves the region
``|1 + z + z^2/2 + z^3/6 + z^4/24| <= 1`` (2.785 on the negative real axis, 2.83 on
the imaginary one). The simulated device has these fast modes (docs/simulation.md):

* the hand's grip and an end stop on the platform (with the finger's mass when the
  contact is rigid; the silicone in series carries the finger on a node of its own);
* the valve spool (second order) and the accelerometer lag (first order);
* the head chamber in the laminar band of an edge (pressure ratio above
  ``valve.laminar_pressure_ratio``): there dp1/dt is linear in p1 with a large slope,
  largest at the dead-volume end of the stroke with the valve fully open. Its lambda is
  the model's own d(dp1/dt)/dp1 (:func:`palpsim.plant.hifi.chamber_dp1_dt`), not a
  separate formula.

:func:`check_plant_step` refuses a configuration whose step is outside the region for
one of them, naming the mode and the longest step that divides the controller period
and is stable. With ``controller.plant_integrator = "etdrk4"`` the head pressure is
stepped exponentially along its own slope (simulate.kernel._etd_start), exact for the
chamber's mode whatever h lambda: that mode is then not checked (:func:`checked_modes`),
the mechanical ones, the spool and the accelerometer lag still are. Simulation only: a
configuration for a real rig is not checked.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import DeviceConfig, ParameterError
from ..plant.hifi import chamber_dp1_dt, plant_consts, plant_key

CHAMBER_MODE = "chamber in the valve's laminar band"


def rk4_stable(h: float, lam: np.ndarray) -> bool:
    z = h * np.asarray(lam, dtype=complex)
    r = 1.0 + z + z * z / 2.0 + z ** 3 / 6.0 + z ** 4 / 24.0
    return bool(np.all(np.abs(r) <= 1.0 + 1e-12))


def _second_order(m: float, c: float, k: float) -> np.ndarray:
    return np.roots([m, c, k]) if k > 0.0 else np.array([-c / m])


def _laminar_lambdas(cfg: DeviceConfig) -> np.ndarray:
    """d(dp1/dt)/dp1 of the head chamber at the dead-volume end (smallest volume), valve
    fully open, p1 inside the laminar band of the supply edge (filling) and of the
    exhaust edge (venting): central differences of the model's own equation."""
    pc = plant_consts(cfg)[:, None]
    pn, v = cfg.pneumatic, cfg.valve
    x = -cfg.cylinder.stroke_m / 2.0
    band = 0.5 * (1.0 - v.laminar_pressure_ratio)
    out = []
    for s, p in ((1.0, pn.supply_pressure_pa * (1.0 - band)),
                 (-1.0, pn.atmospheric_pressure_pa * (1.0 + band))):
        dp = 1e-3 * p * band
        out.append((chamber_dp1_dt(pc, 0, p + dp, s, x, 0.0)
                    - chamber_dp1_dt(pc, 0, p - dp, s, x, 0.0)) / (2.0 * dp))
    return np.array(out)


def fast_modes(cfg: DeviceConfig) -> list[tuple[str, np.ndarray]]:
    """(name, eigenvalues in 1/s) of the plant's fastest modes (see the module doc)."""
    me, op, v = cfg.mechanics, cfg.operator, cfg.valve
    stop_c = me.end_stop_damping_n_s_per_m + me.viscous_damping_n_s_per_m
    if cfg.breast_model.contact == "rigid":
        mech = [("grip and end stop on platform and finger",
                 _second_order(me.moving_mass_kg + op.finger_mass_kg,
                               stop_c + op.grip_damping_n_s_per_m,
                               me.end_stop_stiffness_n_per_m + op.grip_stiffness_n_per_m))]
    else:
        mech = [("end stop on the platform",
                 _second_order(me.moving_mass_kg, stop_c, me.end_stop_stiffness_n_per_m)),
                ("grip on the fingertip",
                 _second_order(op.finger_mass_kg, op.grip_damping_n_s_per_m,
                               op.grip_stiffness_n_per_m))]
    wn = 2.0 * math.pi * v.spool_natural_frequency_hz
    modes = mech + [
        ("valve spool", np.roots([1.0, 2.0 * v.spool_damping_ratio * wn, wn * wn])),
        (CHAMBER_MODE, _laminar_lambdas(cfg)),
    ]
    if cfg.sensors.accel_lag_s > 0.0:
        modes.append(("accelerometer lag", np.array([-1.0 / cfg.sensors.accel_lag_s])))
    return modes


def checked_modes(cfg: DeviceConfig) -> list[tuple[str, np.ndarray]]:
    """The :func:`fast_modes` that ``cfg``'s integrator steps by RK4 (all of them with
    ``rk4``; all but the chamber's with ``etdrk4``)."""
    modes = fast_modes(cfg)
    if cfg.controller.plant_integrator == "etdrk4":
        modes = [(n, lam) for n, lam in modes if n != CHAMBER_MODE]
    return modes


def longest_stable_step_s(lam: np.ndarray, period_s: float) -> float:
    """The longest step that divides ``period_s`` and is stable for ``lam``."""
    n = 1
    while not rk4_stable(period_s / n, lam):
        n += 1
    return period_s / n


_CHECKED: dict[tuple, str | None] = {}
_CHECKED_MAX = 4096


def check_plant_step(cfg: DeviceConfig) -> None:
    """ParameterError (one line) when ``controller.plant_step_s`` is outside RK4's
    stability region for one of :func:`checked_modes`.

    The verdict depends on the plant only, so it is computed once per
    :func:`palpsim.plant.hifi.plant_key` and kept (a refusal too): a study's variants
    and a runner's repeated set-ups check each plant once."""
    key = plant_key(cfg)
    refusal = _CHECKED.get(key, "")
    if refusal == "":
        if len(_CHECKED) >= _CHECKED_MAX:
            _CHECKED.clear()
        refusal = _CHECKED[key] = _refusal(cfg)
    if refusal is not None:
        raise ParameterError(refusal)


def _refusal(cfg: DeviceConfig) -> str | None:
    """:func:`check_plant_step`'s message for ``cfg``, None when the step is stable."""
    h = cfg.controller.plant_step_s
    for name, lam in checked_modes(cfg):
        if not rk4_stable(h, lam):
            fastest = float(np.max(np.abs(lam)))
            ok = longest_stable_step_s(lam, cfg.controller.control_period_s)
            return (f"controller.plant_step_s: {h:g} s is too long for the {name} "
                    f"(|lambda| = {fastest:.4g} 1/s, h |lambda| = {h * fastest:.3g}): RK4 "
                    f"is unstable there; use {ok:.4g} s or less"
                    + (" or controller.plant_integrator = 'etdrk4'" if name == CHAMBER_MODE
                       else ""))
    return None

"""Cross-validation of the linear stiffness limit against the nonlinear simulator.

The probe, the detector and the scan-then-refine search are those of
:mod:`palpsim.experiments.limit` (one definition for analyze, reproduce, calibrate
and the trainer's guard). This module only puts the numbers side by side, and adds
the frictionless simulator: the linear loop leaves friction out, so the like-for-like
comparison is with the simulator without friction.
"""

from __future__ import annotations

import time

from ..experiments.limit import simulated_stiffness_limits
from ..params import DeviceConfig
from .stability import contact_operating_point, linear_stiffness_limit


def without_friction(cfg: DeviceConfig) -> DeviceConfig:
    """The same configuration with Coulomb and Stribeck friction off."""
    return cfg.replace(mechanics=cfg.mechanics.replace(coulomb_friction_n=0.0,
                                                       stribeck_friction_n=0.0))


def cross_validate(cfg: DeviceConfig) -> dict:
    """Linear vs simulated stiffness limits (N/m), with and without friction."""
    t0 = time.perf_counter()
    k_lin = linear_stiffness_limit(cfg)
    f, x = contact_operating_point(cfg, k_lin)
    sim = simulated_stiffness_limits([cfg, without_friction(cfg)])
    k_sim, k_sim0 = (float(v) for v in sim.limit_n_per_m)
    return {
        "predicted_contact_n_per_m": k_lin,
        "contact_force_n": f, "contact_position_m": x,
        "simulated_n_per_m": k_sim,
        "simulated_bracket_n_per_m": [float(sim.stable_n_per_m[0]),
                                      float(sim.unstable_n_per_m[0])],
        "simulated_without_friction_n_per_m": k_sim0,
        "simulated_without_friction_bracket_n_per_m": [float(sim.stable_n_per_m[1]),
                                                        float(sim.unstable_n_per_m[1])],
        "linear_vs_simulated_error": k_sim / k_lin - 1.0,
        "like_for_like_error": k_sim0 / k_lin - 1.0,
        "wall_time_s": time.perf_counter() - t0,
    }

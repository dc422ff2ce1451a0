"""Cross-validation of the predicted stiffness limit against the nonlinear simulator.

The probe is the stiffness experiment (Fig. 10) on the high-fidelity model:
the fingertip presses along x from -5 mm by 30 mm into a wall at +5 mm over
``push_s``; the loop counts as oscillating when the RMS platform velocity
after 1 s exceeds ``rms_threshold_m_per_s`` (a stable press stays near the
finger's own speed, about 0.01 m/s; an oscillation gives several times more).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..params import DeviceConfig, ParameterError


@dataclass(frozen=True)
class ProbeSettings:
    """The time-domain stability probe (see the module docstring)."""

    wall_m: float = 0.005
    start_m: float = -0.005
    depth_m: float = 0.03
    push_s: float = 4.0
    hold_s: float = 0.3
    duration_s: float = 4.5
    skip_s: float = 1.0
    rms_threshold_m_per_s: float = 0.025


def probe_rms_velocity(cfg: DeviceConfig, stiffness_n_per_m: float,
                       probe: ProbeSettings = ProbeSettings()) -> float:
    """RMS platform velocity (m/s) of the press against a wall of ``stiffness_n_per_m``."""
    from ..operator import push_into
    from ..simulate.run import simulate
    from ..tissue import wall

    op = push_into(0, probe.start_m, probe.depth_m, probe.push_s, n_axes=cfg.n_axes,
                   hold_s=probe.hold_s)
    rec = simulate(cfg, probe.duration_s, op, wall(probe.wall_m, 0, stiffness_n_per_m))
    v = rec["velocity_m_per_s"][:, 0]
    m = rec.time_s >= probe.skip_s
    return float(np.sqrt(np.mean(v[m] ** 2)))


def probe_stable(cfg: DeviceConfig, stiffness_n_per_m: float,
                 probe: ProbeSettings = ProbeSettings()) -> bool:
    return probe_rms_velocity(cfg, stiffness_n_per_m, probe) < probe.rms_threshold_m_per_s


@dataclass(frozen=True)
class SimulatedLimit:
    """Bracket [stable, unstable] (N/m) of the simulated stiffness limit."""

    stable_n_per_m: float
    unstable_n_per_m: float
    n_simulations: int
    wall_time_s: float
    trials: list = field(default_factory=list, repr=False)

    @property
    def limit_n_per_m(self) -> float:
        return 0.5 * (self.stable_n_per_m + self.unstable_n_per_m)


def simulated_stiffness_limit(cfg: DeviceConfig, guess_n_per_m: float, n_steps: int = 8,
                              probe: ProbeSettings = ProbeSettings()) -> SimulatedLimit:
    """Bisection on K with the nonlinear simulator, bracket started around ``guess_n_per_m``.

    The bracket [guess/2, 2 guess] is widened (at most 6 times each way) until its
    low end is stable and its high end oscillates; then ``n_steps`` halvings.
    """
    if not guess_n_per_m > 0:
        raise ParameterError(f"stiffness guess: must be > 0, got {guess_n_per_m!r}")
    t0 = time.perf_counter()
    trials = []

    def stable(k):
        r = probe_rms_velocity(cfg, k, probe)
        trials.append((float(k), r))
        return r < probe.rms_threshold_m_per_s

    lo, hi = 0.5 * guess_n_per_m, 2.0 * guess_n_per_m
    for _ in range(6):
        if stable(lo):
            break
        hi, lo = lo, lo / 2
    else:
        raise ParameterError(f"simulation: unstable even at K = {lo:g} N/m")
    for _ in range(6):
        if not stable(hi):
            break
        lo, hi = hi, hi * 2
    else:
        raise ParameterError(f"simulation: still stable at K = {hi:g} N/m")
    for _ in range(n_steps):
        mid = 0.5 * (lo + hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return SimulatedLimit(lo, hi, len(trials), time.perf_counter() - t0, trials)


def contact_operating_point(cfg: DeviceConfig, stiffness_n_per_m: float,
                            probe: ProbeSettings = ProbeSettings()) -> tuple[float, float]:
    """(generation force N, position m) at half press depth: finger spring against the wall.

    The linear model is most faithful to the probe when linearised there: the
    chamber volume (position) and pressure (force) set Tp and Kv.
    """
    kh = cfg.operator.finger_stiffness_n_per_m
    xi = probe.start_m + 0.5 * probe.depth_m
    k = stiffness_n_per_m
    x = (k * probe.wall_m + kh * xi) / (k + kh)
    return -k * max(x - probe.wall_m, 0.0), x


def without_friction(cfg: DeviceConfig) -> DeviceConfig:
    """The configuration with Coulomb/Stribeck friction off (the linear model has none)."""
    return cfg.replace(mechanics=cfg.mechanics.replace(coulomb_friction_n=0.0,
                                                       stribeck_friction_n=0.0))


def cross_validate(cfg: DeviceConfig, n_steps: int = 8,
                   probe: ProbeSettings = ProbeSettings()) -> dict:
    """Predicted vs simulated stiffness limits (N/m), with and without friction.

    ``like_for_like_error`` compares the linear model linearised at the probe's
    contact point with the frictionless nonlinear simulator (same physics
    apart from the linearisation); the preset's friction adds amplitude-dependent
    damping that the linear model leaves out, reported separately.
    """
    from .stability import stiffness_limit

    t0 = time.perf_counter()
    k_null = stiffness_limit(cfg)
    f, x = contact_operating_point(cfg, k_null, probe)
    k_contact = stiffness_limit(cfg, force_n=f, position_m=x)
    sim = simulated_stiffness_limit(cfg, k_null, n_steps, probe)
    sim0 = simulated_stiffness_limit(without_friction(cfg), k_contact, n_steps, probe)
    return {
        "predicted_null_n_per_m": k_null,
        "predicted_contact_n_per_m": k_contact,
        "contact_force_n": f, "contact_position_m": x,
        "simulated_n_per_m": sim.limit_n_per_m,
        "simulated_bracket_n_per_m": [sim.stable_n_per_m, sim.unstable_n_per_m],
        "simulated_without_friction_n_per_m": sim0.limit_n_per_m,
        "simulated_without_friction_bracket_n_per_m": [sim0.stable_n_per_m,
                                                        sim0.unstable_n_per_m],
        "like_for_like_error": sim0.limit_n_per_m / k_contact - 1.0,
        "null_vs_simulated_error": sim.limit_n_per_m / k_null - 1.0,
        "n_simulations": sim.n_simulations + sim0.n_simulations,
        "bisection_steps": n_steps,
        "wall_time_s": time.perf_counter() - t0,
    }

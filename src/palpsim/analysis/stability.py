"""Stability limits, margins and design sweeps of the sampled-data loops.

All functions are free functions on a configuration (or on a
:class:`~palpsim.analysis.models.ClosedLoop`) returning plain numbers or small
result objects, so the CLI, the report and the tests share them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..experiments.stiffness import Scenario as ProbeScenario  # the stability probe's press
from ..params import DeviceConfig, ParameterError
from .models import ClosedLoop, build_loop, force_loop, loop_transfer

STABLE_RADIUS = 1.0 - 1e-9
K_CAP_N_PER_M = 1e5  # search ceiling: 100 N/mm is far beyond anything a pneumatic axis renders


def is_stable(loop: ClosedLoop, stiffness_n_per_m: float = 0.0,
              damping_n_s_per_m: float = 0.0) -> bool:
    """All closed-loop poles strictly inside the unit circle."""
    return loop.spectral_radius(stiffness_n_per_m, damping_n_s_per_m) < STABLE_RADIUS


def rendering_law(cfg: DeviceConfig) -> Callable[[float], tuple[float, float]]:
    """K -> (stiffness N/m, damping N s/m) the linear loop sees when ``cfg`` renders a lump
    of normal stiffness K with its ``rendering.method`` (see
    :data:`palpsim.params.RENDERING_METHODS`):

    * ``paper``: (K, 0);
    * ``damped``: (K, B_c), the contact damper on v_r;
    * ``coupling``: (K kc / (K + kc), bc K / (K + kc)), the lump in series with the coupling;
    * ``passivity``: (K, 0), the law under the variable damper: the passivity controller
      is nonlinear (it acts only when the port's energy turns negative), which a linear
      analysis cannot see; the simulator measures it.
    """
    rd = cfg.rendering
    if rd.method == "damped":
        b = rd.contact_damping_n_s_per_m
        return lambda k: (k, b)
    if rd.method == "coupling":
        kc, bc = rd.coupling_stiffness_n_per_m, rd.coupling_damping_n_s_per_m
        return lambda k: (k * kc / (k + kc), bc * k / (k + kc))
    return lambda k: (k, 0.0)


def max_stable_stiffness(loop: ClosedLoop, damping_n_s_per_m: float = 0.0,
                         k_cap_n_per_m: float = K_CAP_N_PER_M, rtol: float = 1e-4,
                         law: Callable[[float], tuple[float, float]] | None = None) -> float:
    """Largest K (N/m) such that every K' in [0, K] gives a stable loop.

    ``law`` maps the lump's K to the (stiffness, damping) the loop sees
    (:func:`rendering_law`); without it the loop renders (K, ``damping_n_s_per_m``).
    A log-spaced scan finds the first unstable stiffness (stability need not be
    monotonic in K), then bisection on the pole magnitudes refines it. Returns 0
    when the loop is unstable already at K = 0 (with ``law``: the damper of the law
    alone, a lump of no stiffness), ``k_cap_n_per_m`` when nothing
    below the cap is unstable.
    """
    def ok(k: float) -> bool:
        ke, be = law(k) if law is not None else (k, damping_n_s_per_m)
        return is_stable(loop, ke, be)

    if not ok(0.0):
        return 0.0
    grid = np.geomspace(1.0, k_cap_n_per_m, 161)
    lo = 0.0
    hi = None
    for k in grid:
        if ok(k):
            lo = k
        else:
            hi = k
            break
    if hi is None:
        return float(k_cap_n_per_m)
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return float(lo)


def bandwidth_hz(sys, n_points: int = 4000) -> float:
    """-3 dB bandwidth (Hz) of a discrete SISO system relative to its DC gain.

    Returns the Nyquist frequency when the gain never drops 3 dB below it.
    """
    import control as ct

    ts = float(sys.dt)
    dc = abs(complex(np.squeeze(ct.evalfr(sys, 1.0))))
    if dc == 0.0:
        raise ParameterError("bandwidth: zero DC gain")
    w = np.linspace(1e-4, math.pi / ts, n_points)
    mag = np.abs(np.squeeze(sys(np.exp(1j * w * ts)))) / dc
    below = np.nonzero(mag < 1 / math.sqrt(2))[0]
    if len(below) == 0:
        return 1.0 / (2 * ts)
    i = below[0]
    if i == 0:
        return float(w[0] / (2 * math.pi))
    # refine by bisection between the grid points
    lo, hi = w[i - 1], w[i]
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if abs(complex(np.squeeze(sys(np.exp(1j * mid * ts))))) / dc < 1 / math.sqrt(2):
            hi = mid
        else:
            lo = mid
    return float(0.5 * (lo + hi) / (2 * math.pi))


@dataclass(frozen=True)
class Margins:
    """Gain margin (1, and dB), phase margin (deg) and their frequencies (Hz)."""

    gain_margin: float
    phase_margin_deg: float
    stability_margin: float
    phase_crossover_hz: float
    gain_crossover_hz: float

    @property
    def gain_margin_db(self) -> float:
        return 20 * math.log10(self.gain_margin) if np.isfinite(self.gain_margin) and \
            self.gain_margin > 0 else float("inf")


MARGIN_GRID_POINTS = 4000


def margins(loop_gain, n_points: int = MARGIN_GRID_POINTS) -> Margins:
    """Classical margins of a discrete loop gain L (negative feedback), from its
    frequency response.

    python-control's default ``stability_margins`` works on the transfer-function
    polynomials, which are badly conditioned for the 11-state sampled loop (it gave a
    negative gain margin for a stable loop). Here L(e^{jwT}) is evaluated on a grid up
    to the Nyquist frequency; every gain crossover (|L| = 1) and phase crossover
    (Im L = 0 with Re L < 0) found on the grid is refined by bisection on the exact
    response (python-control evaluates L), and the smallest margins are reported.
    ``stability_margins`` on an FRD gives the same numbers but takes seconds.
    """
    from scipy.optimize import brentq, minimize_scalar

    ts = float(loop_gain.dt)
    if not ts > 0:
        raise ParameterError("margins: the loop gain must be discrete (dt > 0)")

    def resp(w):
        return complex(np.squeeze(loop_gain(np.exp(1j * w * ts))))

    w = np.linspace(1e-4 / ts, math.pi / ts, n_points)
    big_l = np.squeeze(loop_gain(np.exp(1j * w * ts)))
    mag = np.abs(big_l)
    pm, wgc = math.inf, math.nan
    for i in np.nonzero(np.diff(np.sign(mag - 1.0)))[0]:
        wc = brentq(lambda x: abs(resp(x)) - 1.0, w[i], w[i + 1], xtol=1e-12)
        p = 180.0 + math.degrees(np.angle(resp(wc)))
        if abs(p) < abs(pm):
            pm, wgc = p, wc
    gm, wpc = math.inf, math.nan
    for i in np.nonzero((np.diff(np.sign(big_l.imag)) != 0) & (big_l.real[:-1] < 0))[0]:
        wc = brentq(lambda x: resp(x).imag, w[i], w[i + 1], xtol=1e-12)
        g = 1.0 / abs(resp(wc))
        if g < gm:
            gm, wpc = g, wc
    k = int(np.argmin(np.abs(1.0 + big_l)))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    sm = float(minimize_scalar(lambda x: abs(1.0 + resp(x)), bounds=(lo, hi),
                               method="bounded", options={"xatol": 1e-10}).fun)
    tohz = 1 / (2 * math.pi)
    return Margins(float(gm), float(pm), float(sm), float(wpc) * tohz, float(wgc) * tohz)


@dataclass(frozen=True)
class ForceLoopReport:
    bandwidth_hz: float
    margins: Margins
    frequency_hz: np.ndarray = field(repr=False)
    magnitude_db: np.ndarray = field(repr=False)
    phase_deg: np.ndarray = field(repr=False)


def force_loop_report(cfg: DeviceConfig, n_points: int = 200, **kw) -> ForceLoopReport:
    """Bandwidth (-3 dB of fg/fd), Bode data of fg/fd and the margins at the valve input."""
    loop = force_loop(cfg, **kw)
    t = loop.with_stiffness(0.0)[0, 0]
    ts = loop.period_s
    f = np.geomspace(0.05, 0.5 / ts, n_points)
    h = np.squeeze(t(np.exp(2j * math.pi * f * ts)))
    lg = loop_transfer(loop.plant, loop.controller)
    return ForceLoopReport(bandwidth_hz(t), margins(lg), f, 20 * np.log10(np.abs(h)),
                           np.degrees(np.unwrap(np.angle(h))))


def robustly_stable(cfg: DeviceConfig, gain_ratio: float, n_gains: int = 9,
                    **kw) -> bool:
    """Force loop stable for every plant gain Kp * g, g in [1/r, r] (log grid, ends included)."""
    for g in np.geomspace(1 / gain_ratio, gain_ratio, n_gains):
        if not is_stable(force_loop(cfg, gain_ratio=float(g), **kw)):
            return False
    return True


def min_robust_tq(cfg: DeviceConfig, gain_ratio: float = 2.0, rtol: float = 1e-3,
                  **kw) -> float:
    """Smallest Q-filter time constant Tq (s) that keeps the force loop robustly stable
    against a plant/nominal gain ratio ``gain_ratio`` (Kp scaled in [1/r, r]).

    Smaller Tq is less robust, so the limit is found by bisection between a
    Tq of 0.05 periods and 200 periods. Returns ``inf`` if no Tq in that range works.
    """
    if not gain_ratio >= 1.0:
        raise ParameterError(f"gain ratio: must be >= 1, got {gain_ratio!r}")
    ts = kw.get("period_s", cfg.controller.control_period_s)
    lo, hi = 0.05 * ts, 200 * ts

    def ok(tq):
        return robustly_stable(cfg, gain_ratio, q_time_constant_s=tq, **kw)

    if ok(lo):
        return float(lo)
    if not ok(hi):
        return float("inf")
    while hi - lo > rtol * hi:
        mid = math.sqrt(lo * hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return float(hi)


def colgate_bound(physical_damping_n_s_per_m: float, period_s: float,
                  virtual_damping_n_s_per_m: float = 0.0) -> float:
    """Colgate & Brown's passivity bound b > K T / 2 + |B|, solved for K (N/m).

    K_max = 2 (b - |B|) / T; 0 when the damping does not exceed |B|.
    """
    return max(0.0, 2.0 * (physical_damping_n_s_per_m - abs(virtual_damping_n_s_per_m))
               / period_s)


def stiffness_limit(cfg: DeviceConfig, **kw) -> float:
    """Largest stable lump stiffness (N/m) for the configuration (light finger in contact).

    Without keyword arguments: linearised at the contact operating point of the
    stability probe (:func:`linear_stiffness_limit`), the value ``palpsim analyze``
    reports and the trainer's guard uses. With keyword arguments (``force_n``,
    ``position_m``, controller overrides): at that point.
    """
    if not kw:
        return linear_stiffness_limit(cfg)
    return max_stable_stiffness(build_loop(cfg, **kw), law=rendering_law(cfg))


def contact_operating_point(cfg: DeviceConfig, k_n_per_m: float,
                            scenario: ProbeScenario | None = None) -> tuple[float, float]:
    """(generation force N, piston position m) of the probe in contact at the tap.

    The finger's intended position at the tap time is held against the wall through
    the finger stiffness k_h (in series with the silicone breast model's, if any):
    depth d = k_h (x_i - x_w) / (k_h + K), force -K d (the device pushes back),
    position x_w + d.
    """
    sc = ProbeScenario() if scenario is None else scenario
    kh = cfg.operator.finger_stiffness_n_per_m
    if cfg.breast_model.contact == "silicone":  # the silicone is in series with the finger
        from ..plant.silicone import silicone_contact

        ks = silicone_contact(cfg.breast_model).tangential_stiffness_n_per_m
        kh = kh * ks / (kh + ks)
    tau = sc.tap_fraction
    x_i = sc.start_m + sc.depth_m * (1.0 - abs(2.0 * tau - 1.0))
    d = max(0.0, kh * (x_i - sc.wall_position_m) / (kh + k_n_per_m))
    return -k_n_per_m * d, sc.wall_position_m + d


def linear_stiffness_limit(cfg: DeviceConfig, scenario: ProbeScenario | None = None,
                           k_start_n_per_m: float = 2000.0, max_iter: int = 6,
                           rtol: float = 0.01) -> float:
    """Linear limit (N/m) at the probe's contact operating point (fixed-point iteration),
    for the configuration's rendering method (:func:`rendering_law`)."""
    k = float(k_start_n_per_m)
    law = rendering_law(cfg)
    for _ in range(max_iter):
        # the static force of the contact: the stiffness the lump presents at rest
        f, x = contact_operating_point(cfg, law(k)[0], scenario)
        k_new = max_stable_stiffness(build_loop(cfg, force_n=f, position_m=x), law=law)
        if abs(k_new - k) <= rtol * max(k_new, 1.0):
            return float(k_new)
        k = k_new
    return float(k)


# --------------------------------------------------------------------- sweeps
SWEEPS = {
    # name: (label, unit, function(cfg) -> list of (value, kwargs for build_loop))
    "control_period_s": ("controller period Ts", "ms", 1e3),
    "q_time_constant_s": ("Q-filter Tq", "ms", 1e3),
    "mass_compensation_kg": ("mass compensation m_hat", "kg", 1.0),
    "damping_compensation_n_s_per_m": ("damping compensation b_hat", "N s/m", 1.0),
    "velocity_filter_hz": ("velocity filter f_v", "Hz", 1.0),
    "extra_delay_samples": ("extra delay", "samples", 1.0),
}


def sweep_values(cfg: DeviceConfig, name: str) -> list[float]:
    if name == "control_period_s":
        return [0.001, 0.002, 0.005, 0.01]
    if name == "q_time_constant_s":
        return [0.0075, 0.01, 0.02, 0.04, 0.08]
    if name == "mass_compensation_kg":
        m = cfg.mechanics.moving_mass_kg
        return [0.0, 0.5 * m, m, 1.5 * m]
    if name == "damping_compensation_n_s_per_m":
        b = cfg.mechanics.viscous_damping_n_s_per_m
        return [0.0, 0.5 * b, b, 1.5 * b]
    if name == "velocity_filter_hz":
        return [5.0, 10.0, 30.0, 60.0, 100.0]
    if name == "extra_delay_samples":
        return [0, 1, 2, 3]
    raise ParameterError(f"sweep: unknown parameter {name!r} (known: {', '.join(SWEEPS)})")


def _loop_kwargs(name: str, value: float) -> dict:
    if name == "control_period_s":
        return {"period_s": float(value)}
    if name == "extra_delay_samples":
        return {"extra_delay_samples": int(value)}
    return {name: float(value)}


def sweep(cfg: DeviceConfig, name: str, values=None, gain_ratio: float = 2.0,
          with_tq: bool = True) -> list[dict]:
    """Stiffness limit, force bandwidth (and robust Tq) as one parameter moves.

    Rows: {value, max_stable_stiffness_n_per_m, force_bandwidth_hz, min_robust_tq_s}.
    """
    rows = []
    for v in (sweep_values(cfg, name) if values is None else values):
        kw = _loop_kwargs(name, v)
        kmax = max_stable_stiffness(build_loop(cfg, **kw))
        fl_kw = {k: x for k, x in kw.items()
                 if k not in ("mass_compensation_kg", "damping_compensation_n_s_per_m")}
        fl = force_loop(cfg, **fl_kw)
        bw = bandwidth_hz(fl.with_stiffness(0.0)[0, 0]) if is_stable(fl) else float("nan")
        row = {"value": float(v), "max_stable_stiffness_n_per_m": kmax,
               "force_bandwidth_hz": bw}
        if with_tq and name in ("control_period_s", "extra_delay_samples"):
            row["min_robust_tq_s"] = min_robust_tq(
                cfg, gain_ratio, **{k: x for k, x in fl_kw.items()})
        rows.append(row)
    return rows


def z_width(cfg: DeviceConfig, damping_values_n_s_per_m=None, **kw) -> dict:
    """Stable region in (virtual stiffness K, virtual damping B) space.

    The virtual damping acts on the rendering's contact-velocity estimate v_r,
    fr = -K x - B v_r (the ``damped`` law's family; ``paper`` is B = 0), at the
    loop's operating point (``kw``; default mid-stroke, no force). For each B the
    largest stable K is found; the region below the curve is stable.
    ``palpsim rendering-compare`` draws each method's map at the contact point.
    """
    loop = build_loop(cfg, **kw)
    if damping_values_n_s_per_m is None:
        damping_values_n_s_per_m = np.linspace(-20.0, 60.0, 33)
    b = np.asarray(damping_values_n_s_per_m, dtype=float)
    k = np.array([max_stable_stiffness(loop, float(x)) for x in b])
    return {"virtual_damping_n_s_per_m": b, "max_stable_stiffness_n_per_m": k}

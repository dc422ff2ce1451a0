"""Lump-rendering methods measured side by side on the simulated device (issue 15).

Every method of :data:`palpsim.params.RENDERING_METHODS` runs in the same compiled
controller tick the runtime uses; here each is measured on the nonlinear simulator
with the configuration's own (the paper's) finger, on the same cases:

* **stiffness limit**: the stability probe of :mod:`palpsim.experiments.limit` (a press
  with a firm tap, the one detector's verdict), scan-then-bisect on a grid that reaches
  lumps as hard as carcinomas (:data:`K_GRID_N_PER_M`, up to 16 N/mm);
* **felt stiffness**: the force-indentation slope of the same press at an intended
  stiffness, against that stiffness;
* **lump trace**: the 2 cm circle of Fig. 11a with the lump's Kn set to the intended
  stiffness: radius error and deepest penetration (mm), buzz (RMS of the finger's force
  above :data:`BUZZ_CUTOFF_HZ`), and the energy the device put out into the finger over
  the trace (a passive display puts out none);
* **free space**: the finger moving at :data:`FREE_SPACE_SPEED_M_PER_S` peak and 1 Hz
  outside every lump; the largest force it feels, and the part of it that resists the
  motion (the method must not make the air feel thick).

The linear side (the analysis layer) is in :mod:`palpsim.analysis.rendering`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..operator import trace_circle
from ..operator.behaviours import FollowPath
from ..params import DeviceConfig, ParameterError
from ..simulate.run import SETTLE_S, simulate_batch
from ..tissue.presets import PAPER_LUMP_RADIUS_M, paper_lump, wall
from . import detector, lump_trace
from . import metrics as m
from .limit import WIDE_K_GRID_N_PER_M, SimulatedLimits, simulated_stiffness_limits
from .stiffness import Scenario as PressScenario
from .stiffness import press_operator

K_GRID_N_PER_M = WIDE_K_GRID_N_PER_M
"""Stiffness grid of the limit search (N/m): 0.5 to 16 N/mm in 0.5 N/mm steps."""
QUICK_K_GRID_N_PER_M = tuple(float(k) for k in np.arange(1000.0, 16000.1, 1500.0))
BUZZ_CUTOFF_HZ = 30.0
"""Buzz: force the finger feels above this frequency (Hz); palpation moves below 2 Hz
and the finger-platform contact mode sits at 8-15 Hz."""
FREE_SPACE_SPEED_M_PER_S = 0.05
FREE_SPACE_FREQUENCY_HZ = 1.0
FREE_SPACE_DURATION_S = 4.0
FREE_SPACE_SKIP_S = 1.0
"""The first second of the free-space run (the finger starting from rest) is skipped."""


def _check_cfgs(cfgs: Sequence[DeviceConfig]) -> list[DeviceConfig]:
    cfgs = list(cfgs)
    if not cfgs:
        raise ParameterError("rendering: no configuration given")
    return cfgs


# ------------------------------------------------------------------ the limit
def stiffness_limits(cfgs: Sequence[DeviceConfig], grid_n_per_m: Sequence[float] = K_GRID_N_PER_M,
                     n_refine: int = 4, progress=None) -> SimulatedLimits:
    """Largest stable lump stiffness of each configuration on the nonlinear simulator
    (:func:`palpsim.experiments.limit.simulated_stiffness_limits` on the extended grid)."""
    return simulated_stiffness_limits(_check_cfgs(cfgs), None, grid_n_per_m, n_refine,
                                      progress)


# ------------------------------------------------------------- felt stiffness
FELT_MIN_DEPTH_M = 0.2e-3
"""The felt-stiffness fit leaves out the first 0.2 mm of contact (20 encoder counts): a
10 N/mm lump reaches the cylinder's force clamp at about 1.1 mm."""


def demand_clamp_n(cfg: DeviceConfig) -> tuple[float, float]:
    """(lowest, highest) force demand (N) the controller asks for (its reference clamp)."""
    from ..control.dob import controller_consts
    from ..layout import CC_FD_MAX, CC_FD_MIN

    cc = controller_consts(cfg)
    return float(cc[CC_FD_MIN]), float(cc[CC_FD_MAX])


def felt_stiffness_n_per_mm(cfgs: Sequence[DeviceConfig], k_n_per_m: float,
                            scenario: PressScenario | None = None) -> tuple[np.ndarray,
                                                                            np.ndarray]:
    """(felt slope N/mm, stable) of the probe's press into a wall of ``k_n_per_m``, one
    per configuration (the press of the stiffness experiment, Fig. 10).

    The slope is the force the finger applies against the depth, over the samples deeper
    than :data:`FELT_MIN_DEPTH_M` whose force demand is inside the controller's clamp:
    past the clamp the cylinder cannot push harder and the wall gives, whatever the
    method (a 10 N/mm wall reaches it at about 1.1 mm)."""
    sc = PressScenario() if scenario is None else scenario
    cfgs = _check_cfgs(cfgs)
    op = press_operator(cfgs[0], sc, sc.push_duration_s)
    rec = simulate_batch(cfgs, sc.duration_s, op, wall(sc.wall_position_m, 0, k_n_per_m),
                         settle_s=SETTLE_S, seed=sc.seed)
    x = _per_variant(rec["encoder_position_m"][:, 0])
    f = _per_variant(rec["force_sensor_n"][:, 0])
    fd = _per_variant(rec["force_demand_n"][:, 0])
    dt = float(rec.time_s[1] - rec.time_s[0])
    ok = np.array([v.stable for v in detector.detect_oscillation_many(x, dt)])
    slope = np.zeros(len(cfgs))
    for j, c in enumerate(cfgs):
        lo, hi = demand_clamp_n(c)
        inside = (fd[:, j] > lo) & (fd[:, j] < hi) & \
            (x[:, j] > sc.wall_position_m + FELT_MIN_DEPTH_M)
        slope[j] = m.linear_slope(x[inside, j], f[inside, j]) * 1e-3
    return slope, ok


def _per_variant(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return a[:, None] if a.ndim == 1 else a


# ------------------------------------------------------------------ the trace
TRACE_LAPS = 1.5
"""Laps of the comparison's trace (the paper's experiment runs 2)."""


@dataclass(frozen=True)
class TraceResult:
    """Per configuration (arrays of length n_cfg)."""

    stable: np.ndarray
    radius_error_mm: np.ndarray
    max_penetration_mm: np.ndarray
    buzz_rms_n: np.ndarray
    energy_out_j: np.ndarray
    """Net energy the device put into the finger over the trace (J): -integral of
    (force the finger applies) . (velocity) dt; > 0 means the device was active.
    Buzz and energy use the simulator's true finger force (``operator_force_n``)."""


def buzz_rms_n(force_n: np.ndarray, dt_s: float, cutoff_hz: float = BUZZ_CUTOFF_HZ) -> float:
    """RMS (N) of the force vector above ``cutoff_hz`` (rows: samples, columns: axes)."""
    f = np.asarray(force_n, float)
    f = f[:, None] if f.ndim == 1 else f
    hp = np.stack([m.highpass(f[:, a], dt_s, cutoff_hz) for a in range(f.shape[1])], axis=1)
    return float(np.sqrt(np.mean(np.sum(hp * hp, axis=1))))


def energy_out_j(force_n: np.ndarray, velocity_m_per_s: np.ndarray, dt_s: float) -> float:
    """Net energy (J) the device put into the finger: -sum f . v dt, ``force_n`` the force
    the finger applies to the platform."""
    p = np.sum(np.asarray(force_n, float) * np.asarray(velocity_m_per_s, float), axis=1)
    return float(-np.sum(p) * dt_s)


def trace(cfgs: Sequence[DeviceConfig], k_n_per_m: float,
          scenario: lump_trace.Scenario | None = None) -> TraceResult:
    """Trace the 2 cm lump of Fig. 11a at stiffness ``k_n_per_m`` with every configuration
    (one batch); ``scenario`` is the lump trace's (its case and config are not used)."""
    sc = lump_trace.Scenario(laps=TRACE_LAPS) if scenario is None else scenario
    cfgs = _check_cfgs(cfgs)
    tissue = paper_lump(sc.center_m, k_n_per_m)
    op = trace_circle(sc.center_m, sc.intended_radius_m, sc.period_s,
                      approach_s=sc.approach_s, n_axes=cfgs[0].n_axes)
    batch = simulate_batch(cfgs, sc.duration_s, op, tissue, seed=sc.seed, settle_s=SETTLE_S)
    c = np.asarray(sc.center_m, float)
    out = {k: np.zeros(len(cfgs)) for k in ("radius_error_mm", "max_penetration_mm",
                                             "buzz_rms_n", "energy_out_j")}
    stable = np.zeros(len(cfgs), bool)
    for j in range(len(cfgs)):
        rec = batch if len(cfgs) == 1 else batch.variant(j)
        on = rec.window(sc.approach_s)
        p = on["encoder_position_m"][:, :2]
        dt = float(on.time_s[1] - on.time_s[0])
        stable[j] = detector.recording_stable(rec, range(min(2, rec.n_axes)),
                                              skip_s=sc.approach_s).stable
        out["radius_error_mm"][j] = m.radius_error_mm(p, c, PAPER_LUMP_RADIUS_M)
        out["max_penetration_mm"][j] = m.max_penetration_mm(p, c, PAPER_LUMP_RADIUS_M)
        # the force the finger applies (the simulator's truth: the force sensor's own
        # noise, white per sample, would set a floor that grows with the sample rate)
        f_op = on["operator_force_n"][:, :2]
        out["buzz_rms_n"][j] = buzz_rms_n(f_op, dt)
        out["energy_out_j"][j] = energy_out_j(f_op, on["velocity_m_per_s"][:, :2], dt)
    return TraceResult(stable, **out)


# ------------------------------------------------------------------ free space
@dataclass(frozen=True)
class FreeSpaceResult:
    """Per configuration (arrays of length n_cfg): what the finger feels in free space.

    ``peak_force_n`` is the largest force; a least-squares fit of the force on the
    platform's velocity and acceleration (f = b v + m a + c) splits it into
    ``resistance_n`` = |b| x the speed asked for (what resists the motion at that speed:
    friction and any damping) and ``inertial_n`` = |m| x the peak acceleration (an
    apparent mass)."""

    peak_force_n: np.ndarray
    resistance_n: np.ndarray
    inertial_n: np.ndarray


def free_space(cfgs: Sequence[DeviceConfig], speed_m_per_s: float = FREE_SPACE_SPEED_M_PER_S,
               frequency_hz: float = FREE_SPACE_FREQUENCY_HZ,
               duration_s: float = FREE_SPACE_DURATION_S, seed: int | None = None
               ) -> FreeSpaceResult:
    """The finger moving on x at ``speed_m_per_s`` peak and ``frequency_hz`` around
    mid-stroke, outside every lump (a lump is there, its surface 10 mm away on y, so
    that the rendering runs as it does in a case), per configuration."""
    cfgs = _check_cfgs(cfgs)
    w = 2.0 * math.pi * frequency_hz
    amp = speed_m_per_s / w
    n_axes = cfgs[0].n_axes

    def path(t: np.ndarray) -> np.ndarray:
        p = np.zeros((len(t), n_axes))
        p[:, 0] = amp * np.sin(w * t)
        return p

    far = paper_lump((0.0, 0.02))
    batch = simulate_batch(cfgs, duration_s, FollowPath(path=path), far, seed=seed,
                           settle_s=SETTLE_S)
    peak, res, ine = (np.zeros(len(cfgs)) for _ in range(3))
    for j in range(len(cfgs)):
        rec = (batch if len(cfgs) == 1 else batch.variant(j)).window(FREE_SPACE_SKIP_S)
        f = rec["operator_force_n"][:, :n_axes]  # the finger's force (truth, as in trace)
        peak[j] = float(np.max(np.linalg.norm(f, axis=1)))
        v = rec["velocity_m_per_s"][:, 0]
        a = np.gradient(v, float(rec.time_s[1] - rec.time_s[0]))
        basis = np.stack([v, a, np.ones_like(v)], axis=1)
        c = np.linalg.lstsq(basis, f[:, 0], rcond=None)[0]
        res[j] = abs(float(c[0])) * speed_m_per_s
        ine[j] = abs(float(c[1])) * float(np.max(np.abs(a)))
    return FreeSpaceResult(peak, res, ine)

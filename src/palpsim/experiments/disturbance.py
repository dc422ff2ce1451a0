"""Disturbance rejection (Takaiwa 2014, Fig. 9).

fr = 0, no tissue, and the hand moves the platform sinusoidally (tens of mm,
about 1 Hz): the piston velocity enters the generation force as the
disturbance Kv dl/dt (Eq. 1) that the disturbance observer rejects. Only the
low-pass time constant Tq of Q(s) changes between the runs (5, 7, 10 ms).

Residual force (chosen here): the pressure-sensor generation force minus the
force demand of the generation-force loop, fg - fd with fd = fr + m a + b v
(Fig. 3: the reference of the loop of Fig. 3b). With the restriction-force
compensation working, this is the force the finger feels beyond fr: the
error the disturbance leaves. A second metric, ``generation_force_peak_n``,
is the plain fg - fr (what Fig. 9a plots if the paper drew fg itself; it
contains the deliberate m a + b v compensation).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..operator import Sinusoid
from ..params import DeviceConfig, ParameterError
from ..simulate.run import simulate
from . import metrics as m
from .base import AXES, MetricRow, Result, resolve_config

NAME = "disturbance"
PAPER_RESIDUAL_BOUND_N = 2.0


@dataclass(frozen=True, slots=True)
class Scenario:
    """Settings of the disturbance-rejection experiment.

    Parameters
    ----------
    q_time_constants_s : Tq values (s), one run each (the experiment's variable)
    amplitude_m, frequency_hz : the hand's sinusoidal motion of the platform
    axis : the moved axis (0 = x)
    duration_s : run length (s); metrics use the part after ``skip_s``
    config, seed : as in :class:`palpsim.experiments.force_step.Scenario`
    """

    q_time_constants_s: tuple[float, ...] = (0.005, 0.007, 0.010)
    amplitude_m: float = 0.015
    frequency_hz: float = 1.0
    axis: int = 0
    duration_s: float = 6.0
    skip_s: float = 1.5
    config: DeviceConfig | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if not self.duration_s > self.skip_s + 0.5:
            raise ParameterError("disturbance: duration_s must exceed skip_s + 0.5 s")


def setting_label(tq_s: float) -> str:
    return f"Tq={tq_s * 1e3:g} ms"


def run(scenario: Scenario = Scenario(), progress=None) -> Result:
    """Simulate each Tq; residual force RMS and peak on the moved axis."""
    base = resolve_config(scenario.config)
    op = Sinusoid(scenario.amplitude_m, scenario.frequency_hz, axis=scenario.axis)
    recs, rms = {}, {}
    rows = []
    ax = scenario.axis
    for i, tq in enumerate(scenario.q_time_constants_s):
        cfg = base.replace(controller=base.controller.replace(q_time_constant_s=tq))
        rec = simulate(cfg, scenario.duration_s, op, seed=scenario.seed)
        label = setting_label(tq)
        recs[label] = rec
        w = rec.window(scenario.skip_s)
        fg, fd, fr = (w["measured_force_n"][:, ax], w["force_demand_n"][:, ax],
                      w["reference_force_n"][:, ax])
        rms[label] = m.residual_force_rms_n(fg, fd)
        peak = m.residual_force_peak_n(fg, fd)
        gpeak = m.residual_force_peak_n(fg, fr)
        bound = "within" if peak <= PAPER_RESIDUAL_BOUND_N else "outside"
        rows += [
            MetricRow(NAME, label, AXES[ax], "residual_force_rms_n", rms[label], "N", None,
                      "n/a", ""),  # verdict filled below from the trend over Tq
            MetricRow(NAME, label, AXES[ax], "residual_force_peak_n", peak, "N",
                      PAPER_RESIDUAL_BOUND_N,
                      "agrees" if peak <= PAPER_RESIDUAL_BOUND_N else "differs",
                      f"paper: within about +-2 N ({bound}); residual = fg - fd"),
            MetricRow(NAME, label, AXES[ax], "generation_force_peak_n", gpeak, "N",
                      PAPER_RESIDUAL_BOUND_N,
                      "agrees" if gpeak <= PAPER_RESIDUAL_BOUND_N else "differs",
                      "fg - fr, includes the m a + b v compensation"),
        ]
        if progress is not None:
            progress((i + 1) / len(scenario.q_time_constants_s))
    trend = residual_trend(scenario.q_time_constants_s, list(rms.values()))
    note = ("paper: smaller Tq gives less residual; here RMS over Tq "
            + ", ".join(f"{k}: {v:.3f} N" for k, v in rms.items()) + f" -> {trend}")
    verdict = {"decreasing": "agrees"}.get(trend, "differs")
    rows = [r if r.metric != "residual_force_rms_n" else
            MetricRow(r.experiment, r.setting, r.axis, r.metric, r.value, r.unit, None,
                      verdict, note) for r in rows]
    return Result(NAME, scenario, recs, tuple(rows), extras={"trend": trend})


def residual_trend(tqs, rms_values, rel: float = 0.05) -> str:
    """``"decreasing"`` if the RMS falls by more than ``rel`` at each smaller Tq,
    ``"flat"`` if the whole spread is within ``rel``, else ``"increasing"``/``"mixed"``."""
    pairs = sorted(zip(tqs, rms_values))
    v = [p[1] for p in pairs]  # ascending Tq
    if len(v) < 2:
        return "flat"
    if max(v) - min(v) <= rel * max(v):
        return "flat"
    if all(b > a * (1 + rel) for a, b in zip(v, v[1:])):
        return "decreasing"
    if all(b < a * (1 - rel) for a, b in zip(v, v[1:])):
        return "increasing"
    return "mixed"

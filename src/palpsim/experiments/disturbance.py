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
from ..simulate.run import SETTLE_S, simulate_batch
from ..targets import paper_target
from ..targets.verdicts import describe, holds
from . import metrics as m
from .base import AXES, MetricRow, Result, paper_row, resolve_config

NAME = "disturbance"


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
    return run_batch(scenario, [resolve_config(scenario.config)], progress)[0]


def run_batch(scenario: Scenario, cfgs, progress=None) -> list[Result]:
    """:func:`run` for many configurations at once (one batch-kernel call per Tq)."""
    op = Sinusoid(scenario.amplitude_m, scenario.frequency_hz, axis=scenario.axis)
    recs = [dict() for _ in cfgs]
    rms = [dict() for _ in cfgs]
    rows = [[] for _ in cfgs]
    ax = scenario.axis
    for i, tq in enumerate(scenario.q_time_constants_s):
        vcfgs = [c.replace(controller=c.controller.replace(q_time_constant_s=tq)) for c in cfgs]
        batch = simulate_batch(vcfgs, scenario.duration_s, op, seed=scenario.seed,
                               settle_s=SETTLE_S)
        label = setting_label(tq)
        for j in range(len(cfgs)):
            rec = batch if len(cfgs) == 1 else batch.variant(j)
            recs[j][label] = rec
            w = rec.window(scenario.skip_s)
            fg, fd, fr = (w["measured_force_n"][:, ax], w["force_demand_n"][:, ax],
                          w["reference_force_n"][:, ax])
            rms[j][label] = m.residual_force_rms_n(fg, fd)
            peak = m.residual_force_peak_n(fg, fd)
            gpeak = m.residual_force_peak_n(fg, fr)
            rows[j] += [
                MetricRow(NAME, label, AXES[ax], "residual_force_rms_n", rms[j][label], "N",
                          None, "n/a", ""),  # verdict filled below from the order over Tq
                paper_row(NAME, label, AXES[ax], "residual_force_peak_n", peak, "N",
                          "residual = fg - fd"),
                MetricRow(NAME, label, AXES[ax], "generation_force_peak_n", gpeak, "N",
                          None, "n/a", "fg - fr, includes the m a + b v compensation"),
            ]
        if progress is not None:
            progress((i + 1) / len(scenario.q_time_constants_s))
    out = []
    for j in range(len(cfgs)):
        trend = residual_trend(scenario.q_time_constants_s, list(rms[j].values()))
        target = paper_target(NAME, "residual_force_rms_n")
        ok = holds(target, list(rms[j].items()))
        note = (f"paper: {target.source}; target {describe(target)}; here RMS over Tq "
                + ", ".join(f"{k}: {v:.3f} N" for k, v in rms[j].items()) + f" -> {trend}")
        verdict = "agrees" if ok else "differs"
        rj = [r if r.metric != "residual_force_rms_n" else
              MetricRow(r.experiment, r.setting, r.axis, r.metric, r.value, r.unit, None,
                        verdict, note) for r in rows[j]]
        out.append(Result(NAME, scenario, recs[j], tuple(rj), extras={"trend": trend}))
    return out


def residual_trend(tqs, rms_values) -> str:
    """Order of the residual RMS over Tq: ``"decreasing"`` if it is strictly smaller at
    each smaller Tq (the paper's claim), ``"increasing"`` if strictly larger, ``"flat"``
    if all equal, else ``"mixed"``. No tolerance: the paper states an order, not a size."""
    pairs = sorted(zip(tqs, rms_values))
    v = [p[1] for p in pairs]  # ascending Tq
    if len(v) < 2 or all(b == a for a, b in zip(v, v[1:])):
        return "flat"
    if all(b > a for a, b in zip(v, v[1:])):
        return "decreasing"
    if all(b < a for a, b in zip(v, v[1:])):
        return "increasing"
    return "mixed"

"""How the plant's integration step changes what the experiments report.

The accuracy study (``bench/integrator_accuracy.py``, docs/simulation.md) runs the
paper's experiments with the plant integrated at a candidate step and at the reference
step, and compares:

* every metric row the experiment reports (``palpsim reproduce``'s numbers and
  verdicts), each against the same row at the reference, relative to the metric's own
  scale (:func:`metric_deviation`);
* the worst difference of the true generation force and the true platform position
  over each run (the recordings are sampled at the same controller ticks).

Sensor noise is drawn per controller tick with the same seeds whatever the plant's
step, so the runs differ by their integration only. :data:`TOLERANCE_REL` is the
study's tolerance, also the guard's (``tests/simulate/test_integration_guard.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..params import DeviceConfig
from . import registry

REFERENCE_STEP_S = 1e-5
"""The reference: classical RK4 at 0.01 ms (checked against SciPy's solve_ivp)."""
REFERENCE_INTEGRATOR = "rk4"
"""The reference's integrator, whatever the candidate's (:func:`reference_config`)."""
TOLERANCE_REL = 0.01
"""A candidate keeps every reported metric within 1 % of the reference (of the metric's
scale, :func:`metric_deviation`), and every verdict."""
STUDY_EXPERIMENTS = ("force_step", "force_sine", "disturbance", "stiffness", "lump_trace")
"""Stable scenarios covering the paper's experiments: the force step, the sine, the
disturbance, a lump push (the stiffness press) and a trace."""


def with_plant_step(cfg: DeviceConfig, step_s: float,
                    integrator: str | None = None) -> DeviceConfig:
    """``cfg`` with the plant stepped at ``step_s`` (by ``integrator``, or cfg's own)."""
    c = cfg.controller.replace(plant_step_s=float(step_s))
    if integrator is not None:
        c = c.replace(plant_integrator=integrator)
    return cfg.replace(controller=c)


def reference_config(cfg: DeviceConfig) -> DeviceConfig:
    """``cfg`` at the reference: classical RK4 at :data:`REFERENCE_STEP_S`."""
    return with_plant_step(cfg, REFERENCE_STEP_S, REFERENCE_INTEGRATOR)


def run_experiment(name: str, cfg: DeviceConfig, quick: bool = False):
    e = registry.get(name)
    return e.run((e.quick if quick else e.full)(cfg))


def _scale(rows: Sequence, metric: str) -> float:
    """The metric's own scale: its largest magnitude over the settings and axes (a
    metric near zero at one setting, e.g. a steady-state error, is judged against it)."""
    vals = [abs(float(r.value)) for r in rows if r.metric == metric and _numeric(r.value)
            and math.isfinite(float(r.value))]
    return max(vals) if vals else 0.0


def _numeric(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def metric_deviation(ref_rows: Sequence, rows: Sequence) -> list[dict]:
    """Row by row: the candidate's value against the reference's, and whether it holds
    (|a - b| <= TOLERANCE_REL x the metric's scale; booleans and verdicts equal)."""
    def key(r):
        return r.setting, r.axis, r.metric

    got = {key(r): r for r in rows}
    out = []
    for r in ref_rows:
        c = got.get(key(r))
        entry = {"setting": r.setting, "axis": r.axis, "metric": r.metric,
                 "reference": r.value, "value": None if c is None else c.value,
                 "verdict_reference": r.verdict,
                 "verdict": None if c is None else c.verdict}
        if c is None:
            entry.update(deviation=math.inf, holds=False)
        elif _numeric(r.value):
            a, b = float(c.value), float(r.value)
            scale = _scale(ref_rows, r.metric)
            if not (math.isfinite(a) and math.isfinite(b)):
                dev = 0.0 if (math.isnan(a) and math.isnan(b)) or a == b else math.inf
            else:
                dev = abs(a - b) / scale if scale > 0 else (0.0 if a == b else math.inf)
            entry.update(deviation=dev, holds=bool(dev <= TOLERANCE_REL
                                                   and c.verdict == r.verdict))
        else:
            entry.update(deviation=0.0 if c.value == r.value else math.inf,
                         holds=bool(c.value == r.value and c.verdict == r.verdict))
        out.append(entry)
    return out


def _unstable_settings(rows: Sequence) -> set[str]:
    return {r.setting for r in rows if r.metric == "stable" and r.value is False}


def trajectory_error(ref, res) -> dict:
    """Worst |difference| of the true generation force (N) and platform position (m)
    over the stable runs of one experiment (same settings, same controller ticks). A run
    the experiment finds unstable (the paper's K = 3 N/mm press) oscillates, and a
    different step shifts the phase of its oscillation: it is left out here (its
    metrics are still compared)."""
    f_err = x_err = 0.0
    unstable = _unstable_settings(ref.rows)
    for label, rec in ref.recordings.items():
        if label in unstable:
            continue
        other = res.recordings[label]
        n = min(len(rec.time_s), len(other.time_s))
        f_err = max(f_err, float(np.nanmax(np.abs(rec["generation_force_n"][:n]
                                                  - other["generation_force_n"][:n]))))
        x_err = max(x_err, float(np.nanmax(np.abs(rec["position_m"][:n]
                                                  - other["position_m"][:n]))))
    return {"max_force_error_n": f_err, "max_position_error_m": x_err}


@dataclass(frozen=True)
class Comparison:
    experiment: str
    step_s: float
    rows: list[dict]
    max_force_error_n: float
    max_position_error_m: float

    @property
    def holds(self) -> bool:
        return all(r["holds"] for r in self.rows)

    @property
    def worst_deviation(self) -> float:
        return max((r["deviation"] for r in self.rows), default=0.0)


def compare(name: str, cfg: DeviceConfig, step_s: float, reference=None,
            quick: bool = False) -> Comparison:
    """Experiment ``name`` at plant step ``step_s`` (by cfg's integrator) against the
    reference run (:func:`reference_config`; computed here unless given, as returned by
    :func:`run_experiment`)."""
    ref = reference if reference is not None else run_experiment(
        name, reference_config(cfg), quick)
    res = run_experiment(name, with_plant_step(cfg, step_s), quick)
    te = trajectory_error(ref, res)
    return Comparison(name, float(step_s), metric_deviation(ref.rows, res.rows),
                      te["max_force_error_n"], te["max_position_error_m"])

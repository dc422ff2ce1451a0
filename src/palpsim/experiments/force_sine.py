"""Sinusoidal force reference (Takaiwa 2014, Fig. 8).

As Fig. 7 (platform held by the finger) with a sinusoidal reference of
1.0 Hz and 3.0 Hz, 2 N amplitude around a 1 N offset (Fig. 8's force axis
spans -2..4 N). The paper: the force tracks at 1 Hz; about 50 deg phase lag
at 3 Hz. Gain and phase come from least-squares fitted sinusoids of the
reference and of the pressure-sensor generation force, after a settling time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..operator import Hold
from ..params import DeviceConfig, ParameterError
from ..simulate.run import SETTLE_S, simulate_batch
from . import metrics as m
from .base import AXES, MetricRow, Result, paper_row, resolve_config

NAME = "force_sine"


@dataclass(frozen=True, slots=True)
class Scenario:
    """Settings of the sinusoidal-reference experiment.

    Parameters
    ----------
    frequencies_hz : reference frequencies (Hz), one run each
    amplitude_n, offset_n : reference amplitude and offset (N)
    duration_s : run length (s); the fit uses the part after ``skip_s``
    skip_s : start-up part left out of the fit (s)
    config, seed : as in :class:`palpsim.experiments.force_step.Scenario`
    """

    frequencies_hz: tuple[float, ...] = (1.0, 3.0)
    amplitude_n: float = 2.0
    offset_n: float = 1.0
    duration_s: float = 6.0
    skip_s: float = 2.0
    config: DeviceConfig | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if not self.duration_s > self.skip_s + 0.5:
            raise ParameterError("force_sine: duration_s must exceed skip_s + 0.5 s")


def setting_label(f_hz: float) -> str:
    return f"{f_hz:g} Hz"


def run(scenario: Scenario = Scenario(), progress=None) -> Result:
    """Simulate each frequency; fit gain and phase lag per axis."""
    return run_batch(scenario, [resolve_config(scenario.config)], progress)[0]


def run_batch(scenario: Scenario, cfgs, progress=None) -> list[Result]:
    """:func:`run` for many configurations at once (one batch-kernel call per frequency)."""
    recs = [dict() for _ in cfgs]
    rows = [[] for _ in cfgs]
    n_axes = cfgs[0].n_axes
    for i, f in enumerate(scenario.frequencies_hz):
        def ref(t, f=f):
            s = scenario.offset_n + scenario.amplitude_n * np.sin(2 * np.pi * f * t)
            return s[:, None] * np.ones(n_axes)

        batch = simulate_batch(list(cfgs), scenario.duration_s, Hold(), force_reference=ref,
                               seed=scenario.seed, settle_s=SETTLE_S)
        label = setting_label(f)
        for j in range(len(cfgs)):
            rec = batch if len(cfgs) == 1 else batch.variant(j)
            recs[j][label] = rec
            rows[j] += measure(rec, scenario, f)
        if progress is not None:
            progress((i + 1) / len(scenario.frequencies_hz))
    return [Result(NAME, scenario, recs[j], tuple(rows[j])) for j in range(len(cfgs))]


def measure(rec, scenario: Scenario, f: float) -> list[MetricRow]:
    """The metric rows of one sine run (``rec`` of one variant)."""
    label = setting_label(f)
    w = rec.window(scenario.skip_s)
    rows = []
    for ax in range(rec.n_axes):
        r, y = w["reference_force_n"][:, ax], w["measured_force_n"][:, ax]
        g = m.gain(w.time_s, r, y, f)
        lag = m.phase_lag_deg(w.time_s, r, y, f)
        rows += [paper_row(NAME, label, AXES[ax], "gain", g, "1"),
                 paper_row(NAME, label, AXES[ax], "phase_lag_deg", lag, "deg")]
    return rows

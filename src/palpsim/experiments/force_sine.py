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
from ..simulate.run import simulate
from . import metrics as m
from .base import AXES, MetricRow, Result, resolve_config

NAME = "force_sine"
PAPER_PHASE_LAG_3HZ_DEG = 50.0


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
    cfg = resolve_config(scenario.config)
    recs, rows = {}, []
    for i, f in enumerate(scenario.frequencies_hz):
        def ref(t, f=f):
            s = scenario.offset_n + scenario.amplitude_n * np.sin(2 * np.pi * f * t)
            return s[:, None] * np.ones(cfg.n_axes)

        rec = simulate(cfg, scenario.duration_s, Hold(), force_reference=ref, seed=scenario.seed)
        label = setting_label(f)
        recs[label] = rec
        w = rec.window(scenario.skip_s)
        for ax in range(cfg.n_axes):
            r, y = w["reference_force_n"][:, ax], w["measured_force_n"][:, ax]
            g = m.gain(w.time_s, r, y, f)
            lag = m.phase_lag_deg(w.time_s, r, y, f)
            if f == 3.0:
                lag_paper, lag_verdict = PAPER_PHASE_LAG_3HZ_DEG, (
                    "agrees" if abs(lag - PAPER_PHASE_LAG_3HZ_DEG) <= 15.0 else "differs")
                lag_note = "paper: about 50 deg at 3 Hz; tolerance +-15 deg"
                g_paper, g_verdict, g_note = None, "n/a", "not reported"
            elif f == 1.0:
                lag_paper = None
                lag_verdict = "agrees" if abs(lag) <= 20.0 else "differs"
                lag_note = "paper: tracks at 1 Hz (no number); 'agrees' if lag <= 20 deg"
                g_paper, g_verdict = 1.0, ("agrees" if abs(g - 1.0) <= 0.1 else "differs")
                g_note = "paper: tracks at 1 Hz; tolerance +-0.1"
            else:
                lag_paper, lag_verdict, lag_note = None, "n/a", "not in the paper"
                g_paper, g_verdict, g_note = None, "n/a", "not in the paper"
            rows += [
                MetricRow(NAME, label, AXES[ax], "gain", g, "1", g_paper, g_verdict, g_note),
                MetricRow(NAME, label, AXES[ax], "phase_lag_deg", lag, "deg", lag_paper,
                          lag_verdict, lag_note),
            ]
        if progress is not None:
            progress((i + 1) / len(scenario.frequencies_hz))
    return Result(NAME, scenario, recs, tuple(rows))

"""Force step response (Takaiwa 2014, Fig. 7).

The platform is held by the finger (a gripping hand, so the chamber volume
stays nearly constant) and the force reference steps from 0 to 1.0 N and to
5.0 N on both axes. The paper reports a rise time of about 0.05 s for every
reference. The response measured is the generation force from the pressure
sensors (``measured_force_n``: fg = p1 A1 - p2 A2), as on the rig. The paper's
"rising time" is compared as the time to 63 % of the step (the reading that makes
Figs. 7 and 8 one loop; see ``targets/takaiwa2014.toml``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..operator import Hold
from ..params import DeviceConfig, ParameterError
from ..simulate.run import SETTLE_S, simulate_batch
from . import metrics as m
from .base import AXES, MetricRow, Result, paper_row, resolve_config

NAME = "force_step"


@dataclass(frozen=True, slots=True)
class Scenario:
    """Settings of the force-step experiment.

    Parameters
    ----------
    levels_n : step heights (N), one run each
    step_time_s : time of the step after the start of the run (s)
    duration_s : run length (s) after settling; shorten for a smoke run
    config : device configuration (None: the paper preset)
    seed : sensor-noise seed (None: the configuration's)
    """

    levels_n: tuple[float, ...] = (1.0, 5.0)
    step_time_s: float = 0.5
    duration_s: float = 1.5
    config: DeviceConfig | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if not self.duration_s > self.step_time_s + 0.2:
            raise ParameterError("force_step: duration_s must exceed step_time_s + 0.2 s")


def setting_label(level_n: float) -> str:
    return f"{level_n:g} N"


def run(scenario: Scenario = Scenario(), progress=None) -> Result:
    """Simulate the steps and measure rise time, overshoot and steady-state error."""
    return run_batch(scenario, [resolve_config(scenario.config)], progress)[0]


def run_batch(scenario: Scenario, cfgs, progress=None) -> list[Result]:
    """:func:`run` for many configurations at once (one batch-kernel call per level);
    variant ``j`` of the batch gives ``Result`` ``j`` (noise seed ``seed + j``)."""
    recs = [dict() for _ in cfgs]
    rows = [[] for _ in cfgs]
    n_axes = cfgs[0].n_axes
    for i, level in enumerate(scenario.levels_n):
        def ref(t, level=level):
            return np.where(t[:, None] >= scenario.step_time_s, level, 0.0) * np.ones(n_axes)

        batch = simulate_batch(list(cfgs), scenario.duration_s, Hold(), force_reference=ref,
                               seed=scenario.seed, settle_s=SETTLE_S)
        label = setting_label(level)
        for j in range(len(cfgs)):
            rec = batch if len(cfgs) == 1 else batch.variant(j)
            recs[j][label] = rec
            rows[j] += measure(rec, scenario, level)
        if progress is not None:
            progress((i + 1) / len(scenario.levels_n))
    return [Result(NAME, scenario, recs[j], tuple(rows[j])) for j in range(len(cfgs))]


def measure(rec, scenario: Scenario, level: float) -> list[MetricRow]:
    """The metric rows of one step run (``rec`` of one variant)."""
    label = setting_label(level)
    t = rec.time_s
    rows = []
    for ax in range(rec.n_axes):
        y = rec["measured_force_n"][:, ax]
        y0 = float(y[t < scenario.step_time_s][-20:].mean())
        args = (t, y, scenario.step_time_s, y0, level)
        t63 = m.time_to_63_s(*args)
        rows += [
            paper_row(NAME, label, AXES[ax], "time_to_63_s", t63, "s",
                      "'rising time' read as the time to 63 % (see the calibration targets)"),
            MetricRow(NAME, label, AXES[ax], "rise_time_10_90_s", m.rise_time_10_90_s(*args),
                      "s", None, "n/a", "the 10-90 % rise, for reference"),
            MetricRow(NAME, label, AXES[ax], "overshoot_pct", m.overshoot_pct(*args), "%",
                      None, "n/a", "not reported (Fig. 7 shows little overshoot)"),
            MetricRow(NAME, label, AXES[ax], "steady_state_error_n",
                      m.steady_state_error_n(t, y, level), "N", None, "n/a",
                      "not reported"),
        ]
    return rows

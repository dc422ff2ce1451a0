"""Result types shared by the experiments.

An experiment is a pure ``run(scenario) -> Result``: it simulates, measures
and compares with the paper, and writes nothing. Figures and files are the
report layer's job (:mod:`palpsim.report.reproduce`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..params import DeviceConfig, preset

VERDICTS = ("agrees", "differs", "n/a")


@dataclass(frozen=True, slots=True)
class MetricRow:
    """One metric of one run next to the paper's value.

    ``paper_value`` is None where the paper gives no number; ``verdict`` is
    ``"agrees"``, ``"differs"`` or ``"n/a"``; ``note`` says why (the paper's
    claim, the tolerance used, the likely reason of a difference).
    """

    experiment: str
    setting: str
    axis: str
    metric: str
    value: Any
    unit: str
    paper_value: Any
    verdict: str
    note: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}, got {self.verdict!r}")

    def to_dict(self) -> dict[str, Any]:
        v = self.value
        if isinstance(v, float) and not math.isfinite(v):
            v = None  # JSON has no NaN
        return {"experiment": self.experiment, "setting": self.setting, "axis": self.axis,
                "metric": self.metric, "value": v, "unit": self.unit,
                "paper_value": self.paper_value, "verdict": self.verdict, "note": self.note}


@dataclass(frozen=True)
class Result:
    """What an experiment returns.

    Attributes
    ----------
    experiment : name (``force_step``, ``force_sine``, ...)
    scenario : the scenario that produced it
    recordings : setting label -> :class:`~palpsim.recording.Recording`
    rows : the metric rows
    tissues : setting label -> tissue rendered in that run (None: no tissue)
    extras : experiment-specific data for the report (e.g. a sensitivity table)
    """

    experiment: str
    scenario: Any
    recordings: dict[str, Any]
    rows: tuple[MetricRow, ...]
    tissues: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)


def resolve_config(cfg: DeviceConfig | None) -> DeviceConfig:
    """The configuration of a scenario: the one given, else the paper preset."""
    return preset() if cfg is None else cfg


AXES = ("x", "y", "z")


def paper_row(experiment: str, setting: str, axis: str, metric: str, value: Any, unit: str,
              note: str = "") -> MetricRow:
    """A metric row whose paper value and verdict come from the calibration targets.

    The target (``targets/takaiwa2014.toml``) is looked up by experiment,
    metric and setting; none: the paper says nothing (verdict ``n/a``). The verdict is
    :func:`palpsim.targets.verdicts.holds`, the same rule ``palpsim calibrate``
    applies; the paper value is shown only where the paper gives a number.
    """
    from ..targets import paper_target
    from ..targets.verdicts import describe, holds

    t = paper_target(experiment, metric, setting)
    if t is None:
        return MetricRow(experiment, setting, axis, metric, value, unit, None, "n/a",
                         note or "not reported")
    verdict = "agrees" if holds(t, [value]) else "differs"
    text = f"paper: {t.source}; target {describe(t)}" + ("" if t.paper_number else
                                                          " (the paper gives no number)")
    return MetricRow(experiment, setting, axis, metric, value, unit,
                     t.value if t.paper_number else None, verdict,
                     text + (f"; {note}" if note else ""))

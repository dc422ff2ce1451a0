"""Lump trace and collapse (Takaiwa 2014, Fig. 11a and 11b).

The fingertip intends a circle a few mm smaller than the virtual lump (a
2.0 cm circle, Kn = 2 N/mm, Kt = 0): inside the lump the device pushes back,
so the fingertip rides on the surface. In the collapse case (Fig. 11b) Kn is
1 N/mm over one arc of the surface. The paper reports no numbers: the
operator traces the surface and recognises the shape, and feels a collapse
in the soft area. Here the trace is measured by its distance from the
surface, the deepest penetration, a stability check, and (collapse) the
stiffness felt inside the soft arc relative to outside it, from the force
the finger applies along the surface normal against its penetration depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..operator import trace_circle
from ..params import DeviceConfig, ParameterError
from ..simulate.run import SETTLE_S, simulate_batch
from ..tissue.presets import PAPER_LUMP_RADIUS_M, paper_collapse, paper_lump
from . import detector
from . import metrics as m
from .base import MetricRow, Result, paper_row, resolve_config

CASES = {"lump": "lump_trace", "collapse": "collapse"}


@dataclass(frozen=True, slots=True)
class Scenario:
    """Settings of the lump-trace experiment.

    Parameters
    ----------
    case : ``"lump"`` (Fig. 11a) or ``"collapse"`` (Fig. 11b)
    center_m : lump centre (m)
    intended_radius_m : radius of the fingertip's intended circle (m), smaller
        than the lump's 10 mm so that the finger presses on the surface
    period_s : time per lap (s)
    laps : number of laps; shorten for a smoke run
    approach_s : radial approach from outside before the first lap (s)
    config, seed : as in :class:`palpsim.experiments.force_step.Scenario`
    """

    case: str = "lump"
    center_m: tuple[float, float] = (0.0, 0.0)
    intended_radius_m: float = 0.007
    period_s: float = 4.0
    laps: float = 2.0
    approach_s: float = 1.0
    config: DeviceConfig | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.case not in CASES:
            raise ParameterError(f"lump_trace: case must be one of {sorted(CASES)}, "
                                 f"got {self.case!r}")
        if not (0 < self.intended_radius_m and self.period_s > 0 and self.laps > 0):
            raise ParameterError("lump_trace: intended_radius_m, period_s and laps must be > 0")

    @property
    def duration_s(self) -> float:
        return self.approach_s + self.laps * self.period_s

    @property
    def experiment(self) -> str:
        return CASES[self.case]


def run(scenario: Scenario = Scenario(), progress=None) -> Result:
    """Trace the lump (or the collapse lump) and measure the trace."""
    return run_batch(scenario, [resolve_config(scenario.config)], progress)[0]


def run_batch(scenario: Scenario, cfgs, progress=None) -> list[Result]:
    """:func:`run` for many configurations at once (one batch-kernel call)."""
    n_axes = cfgs[0].n_axes
    tissue = paper_lump(scenario.center_m) if scenario.case == "lump" else \
        paper_collapse(scenario.center_m)
    op = trace_circle(scenario.center_m, scenario.intended_radius_m, scenario.period_s,
                      approach_s=scenario.approach_s, n_axes=n_axes)
    batch = simulate_batch(list(cfgs), scenario.duration_s, op, tissue, seed=scenario.seed,
                           settle_s=SETTLE_S)
    if progress is not None:
        progress(1.0)
    return [measure(batch if len(cfgs) == 1 else batch.variant(j), scenario, tissue)
            for j in range(len(cfgs))]


def measure(rec, scenario: Scenario, tissue) -> Result:
    """The result of one trace (``rec`` of one variant)."""
    name = scenario.experiment
    c, radius = np.asarray(scenario.center_m, float), PAPER_LUMP_RADIUS_M
    on = rec.window(scenario.approach_s)  # the finger means to be on the surface from here
    p = on["encoder_position_m"][:, :2]
    ok = detector.recording_stable(rec, range(min(2, rec.n_axes)),
                                   skip_s=scenario.approach_s).stable
    err = m.radius_error_mm(p, c, radius)
    setting, axis = "Kn=2 N/mm" if scenario.case == "lump" else "Kn=2/1 N/mm", "x-y"
    stab_note = ("unstable: sustained oscillation of the encoder position on x or y, "
                 f"{detector.describe_criterion()}")
    rows = [
        paper_row(name, setting, axis, "radius_error_mm", err, "mm",
                  "mean distance of the fingertip from the surface"),
        MetricRow(name, setting, axis, "max_penetration_mm",
                  m.max_penetration_mm(p, c, radius), "mm", None, "n/a", "not reported"),
        paper_row(name, setting, axis, "stable", bool(ok), "bool", stab_note),
    ]
    extras = {}
    if scenario.case == "collapse":
        region = tissue.lumps[0].soft_regions[0]
        d = p - c
        r = np.hypot(d[:, 0], d[:, 1])
        n = d / np.maximum(r, 1e-12)[:, None]
        depth = radius - r
        f_in = -np.sum(on["force_sensor_n"][:, :2] * n, axis=1)  # finger pushes inward
        ax = np.asarray(region.axis, float)[:2]
        soft = n @ (ax / np.linalg.norm(ax)) >= math.cos(region.half_angle_rad)
        ratio, ks, kh = m.felt_stiffness_ratio(depth, f_in, soft)
        rows.append(paper_row(name, setting, axis, "felt_stiffness_ratio", ratio, "1",
                              f"felt {ks / 1e3:.2f} vs {kh / 1e3:.2f} N/mm (rendered 1 vs 2)"))
        extras = {"k_soft_n_per_m": ks, "k_hard_n_per_m": kh}
    return Result(name, scenario, {setting: rec}, tuple(rows), {setting: tissue}, extras)

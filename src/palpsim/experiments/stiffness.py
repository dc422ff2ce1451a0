"""Stiffness control on one axis (Takaiwa 2014, Fig. 10).

A wall of stiffness K = 1, 2 and 3 N/mm on the x axis; the operator's
fingertip presses slowly into it and back out (:func:`push_into`), the force
measured by the force sensor between finger and platform and the displacement
by the encoder. The paper's displacement coordinate is x + 25 mm (0 at the
stroke end); the wall sits at x = -15 mm (10 mm in that coordinate). The
paper: the force-displacement slope follows K = 1 and 2 N/mm with a small
error from friction; K = 3 N/mm made the system unstable.

Stability is not asserted: :func:`palpsim.experiments.detector.detect_oscillation`
looks for a sustained oscillation of the platform position (encoder) above 3 Hz, after a
firm tap of the finger in contact (``Scenario.tap_m``). The runs render stiffnesses above
the trainer's stability guard on purpose, as the paper did; the guard is applied by the
trainer and the device layer, not by :func:`palpsim.simulate.run.simulate`. The same
press is the probe of the stiffness-limit search (:mod:`palpsim.experiments.limit`).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..operator import push_into
from ..params import DeviceConfig, ParameterError
from ..simulate.run import simulate
from ..tissue.presets import wall
from . import detector
from . import metrics as m
from .base import AXES, Result, paper_row, resolve_config

NAME = "stiffness"
PAPER_DISPLACEMENT_OFFSET_M = 0.025  # paper displacement = x + 25 mm


@dataclass(frozen=True, slots=True)
class Scenario:
    """Settings of the stiffness experiment.

    Parameters
    ----------
    stiffnesses_n_per_m : wall stiffnesses K (N/m), one run each
    wall_position_m : wall surface on x (m); the inside is x > wall
    start_m : the fingertip's starting point on x (m), in free space
    depth_m : how far the fingertip's intended position goes from ``start_m`` (m);
        the finger is compliant (``operator.finger_stiffness_n_per_m``), so the
        platform goes less deep: the default gives about 9-10 N at every K
    push_duration_s : time (s) of the press in and back out (a triangle); with
        ``depth_m`` it sets the pressing speed, on which stability depends
    hold_s, tail_s : free time before and after the press (s)
    sensitivity_push_durations_s : extra press durations (s) run for every K to
        show how stability depends on the pressing speed (empty: none)
    tap_m : a firm tap of the finger while in contact: the intended position jumps
        by this much for 30 ms at ``tap_fraction`` of the press (0: no tap). With
        friction, a smoothly pressed platform can stick while the loop is unstable;
        the tap makes the verdict one of stability against a perturbation, the way
        an operator's finger perturbs the device
    tap_fraction : when the tap comes, as a fraction of the press (in contact)
    config, seed : as in :class:`palpsim.experiments.force_step.Scenario`
    """

    stiffnesses_n_per_m: tuple[float, ...] = (1000.0, 2000.0, 3000.0)
    wall_position_m: float = -0.015
    start_m: float = -0.018
    depth_m: float = 0.041
    push_duration_s: float = 8.0
    hold_s: float = 0.5
    tail_s: float = 0.5
    sensitivity_push_durations_s: tuple[float, ...] = (4.0, 16.0)
    tap_m: float = 0.002
    tap_fraction: float = 0.3
    config: DeviceConfig | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if not (self.push_duration_s > 0 and self.depth_m > 0):
            raise ParameterError("stiffness: push_duration_s and depth_m must be > 0")
        if not self.start_m < self.wall_position_m:
            raise ParameterError("stiffness: start_m must be outside the wall (< wall_position_m)")

    @property
    def duration_s(self) -> float:
        return self.hold_s + self.push_duration_s + self.tail_s


def setting_label(k_n_per_m: float) -> str:
    return f"K={k_n_per_m / 1e3:g} N/mm"


def press_operator(cfg, scenario: Scenario, push_duration_s: float):
    """The operator of one press (with the scenario's tap)."""
    return push_into(0, scenario.start_m, scenario.depth_m, push_duration_s, cfg.n_axes,
                     hold_s=scenario.hold_s, tap_m=scenario.tap_m,
                     tap_time_s=scenario.hold_s + scenario.tap_fraction * push_duration_s)


def press(cfg, scenario: Scenario, k_n_per_m: float, push_duration_s: float):
    """One press into a wall of stiffness ``k_n_per_m``: (recording, tissue)."""
    tissue = wall(scenario.wall_position_m, 0, k_n_per_m)
    op = press_operator(cfg, scenario, push_duration_s)
    dur = scenario.hold_s + push_duration_s + scenario.tail_s
    return simulate(cfg, dur, op, tissue, seed=scenario.seed), tissue


def is_stable(rec, axis: int = 0) -> bool:
    """Sustained-oscillation detector (:mod:`.detector`) on the encoder position of ``axis``."""
    return detector.recording_stable(rec, [axis]).stable


def run(scenario: Scenario = Scenario(), progress=None) -> Result:
    """Press into each wall; measured slope and stability per K."""
    cfg = resolve_config(scenario.config)
    recs, tissues, rows = {}, {}, []
    n_runs = len(scenario.stiffnesses_n_per_m) * (1 + len(scenario.sensitivity_push_durations_s))
    done = 0
    speed = {}
    for k in scenario.stiffnesses_n_per_m:
        rec, tissue = press(cfg, scenario, k, scenario.push_duration_s)
        label = setting_label(k)
        recs[label], tissues[label] = rec, tissue
        done += 1
        if progress is not None:
            progress(done / n_runs)
        x = rec["encoder_position_m"][:, 0]
        f = rec["force_sensor_n"][:, 0]
        k_meas = m.measured_stiffness_n_per_mm(x, f, scenario.wall_position_m)
        ok = is_stable(rec)
        rows += [
            paper_row(NAME, label, AXES[0], "measured_stiffness_n_per_mm", k_meas, "N/mm",
                      "" if ok else "the run oscillates, so the slope is not a stiffness"),
            paper_row(NAME, label, AXES[0], "stable", bool(ok), "bool",
                      "unstable: sustained oscillation of the encoder position, "
                      f"{detector.describe_criterion()}"),
        ]
        for pd in scenario.sensitivity_push_durations_s:
            r2, _ = press(cfg, scenario, k, pd)
            speed.setdefault(pd, {})[label] = is_stable(r2)
            done += 1
            if progress is not None:
                progress(done / n_runs)
    speed.setdefault(scenario.push_duration_s, {})
    for k in scenario.stiffnesses_n_per_m:
        lab = setting_label(k)
        speed[scenario.push_duration_s][lab] = next(
            r.value for r in rows if r.setting == lab and r.metric == "stable")
    sensitivity = [{"push_duration_s": pd,
                    "press_speed_mm_per_s": 2 * scenario.depth_m / pd * 1e3,
                    "stable": dict(speed[pd])} for pd in sorted(speed)]
    return Result(NAME, scenario, recs, tuple(rows), tissues,
                  extras={"sensitivity": sensitivity,
                          "wall_position_m": scenario.wall_position_m})

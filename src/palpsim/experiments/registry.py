"""The paper's experiments by name, each with its full and its quick scenario.

Quick scenarios are shorter runs made through the scenarios' own parameters
(never by patching code); their metrics are for smoke tests, not for
comparison with the paper (the stiffness press keeps its speed but is
shallower, the traces do one lap, the fits use fewer periods).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..params import DeviceConfig, ParameterError
from . import disturbance, force_sine, force_step, lump_trace, stiffness


@dataclass(frozen=True)
class Experiment:
    name: str
    figure: str
    title: str
    run: Callable[..., Any]
    full: Callable[[DeviceConfig | None], Any]
    quick: Callable[[DeviceConfig | None], Any]
    run_batch: Callable[..., Any] | None = None  # (scenario, cfgs) -> one Result per cfg


EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (
    Experiment("force_step", "Fig. 7", "Step response of the generation force", force_step.run,
               lambda c: force_step.Scenario(config=c),
               lambda c: force_step.Scenario(duration_s=1.0, config=c), force_step.run_batch),
    Experiment("force_sine", "Fig. 8", "Response to a sinusoidal reference", force_sine.run,
               lambda c: force_sine.Scenario(config=c),
               lambda c: force_sine.Scenario(duration_s=3.0, skip_s=1.0, config=c),
               force_sine.run_batch),
    Experiment("disturbance", "Fig. 9", "Disturbance force rejection", disturbance.run,
               lambda c: disturbance.Scenario(config=c),
               lambda c: disturbance.Scenario(duration_s=3.0, skip_s=1.0, config=c),
               disturbance.run_batch),
    Experiment("stiffness", "Fig. 10", "Stiffness control property", stiffness.run,
               lambda c: stiffness.Scenario(config=c),
               lambda c: stiffness.Scenario(depth_m=0.0205, push_duration_s=4.0,
                                            sensitivity_push_durations_s=(), config=c)),
    Experiment("lump_trace", "Fig. 11a", "Trace on the surface of the virtual lump",
               lump_trace.run, lambda c: lump_trace.Scenario(config=c),
               lambda c: lump_trace.Scenario(laps=1.0, config=c), lump_trace.run_batch),
    Experiment("collapse", "Fig. 11b", "Trace with a low-stiffness (collapse) area",
               lump_trace.run, lambda c: lump_trace.Scenario(case="collapse", config=c),
               lambda c: lump_trace.Scenario(case="collapse", laps=1.0, config=c),
               lump_trace.run_batch),
)}


def get(name: str) -> Experiment:
    """The experiment called ``name`` (ParameterError listing the names otherwise)."""
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ParameterError(f"unknown experiment {name!r}; choose from "
                             f"{', '.join(EXPERIMENTS)}") from None

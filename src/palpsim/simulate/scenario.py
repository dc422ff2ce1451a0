"""Scenario files: operator behaviour, tissue and force reference for one run.

```toml
duration_s = 8.0
[operator]            # hold | sinusoid | force_ramp | push_into | trace_circle
kind = "trace_circle"
center_m = [0.0, 0.0]
radius_m = 0.005
period_s = 4.0
[reference]           # none | step | sine   (added to the tissue force)
kind = "none"
[[tissue.lumps]]      # see docs/tissue.md
shape = "sphere"
center_m = [0.0, 0.0]
radius_m = 0.010
normal_stiffness_n_per_m = 2000.0
```
Unknown keys are errors naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..operator import ForceRamp, Hold, Sinusoid, push_into, trace_circle
from ..params import ParameterError

_OPERATORS: dict[str, tuple[Any, set[str]]] = {
    "hold": (Hold, {"position_m", "grip"}),
    "sinusoid": (Sinusoid, {"amplitude_m", "frequency_hz", "axis", "center_m", "fade_in_s"}),
    "force_ramp": (ForceRamp, {"peak_force_n", "duration_s", "axis", "position_m"}),
    "push_into": (push_into, {"axis", "start_m", "depth_m", "duration_s", "hold_s"}),
    "trace_circle": (trace_circle, {"center_m", "radius_m", "period_s", "start_angle_rad",
                                    "approach_s"}),
}


@dataclass(frozen=True)
class Reference:
    """An external force reference (N) added to the tissue force."""

    kind: str = "none"
    amplitude_n: float = 0.0
    frequency_hz: float = 1.0
    start_s: float = 0.0
    axes: tuple[int, ...] = (0, 1)

    def __call__(self, t: np.ndarray, n_axes: int = 2) -> np.ndarray:
        out = np.zeros((len(t), n_axes))
        if self.kind == "none":
            return out
        on = t >= self.start_s
        if self.kind == "step":
            sig = np.where(on, self.amplitude_n, 0.0)
        else:
            sig = np.where(on, self.amplitude_n
                           * np.sin(2 * np.pi * self.frequency_hz * (t - self.start_s)), 0.0)
        for a in self.axes:
            if a < n_axes:
                out[:, a] = sig
        return out


@dataclass(frozen=True)
class Scenario:
    duration_s: float
    operator: Any
    tissue: Any
    reference: Reference


def _strict(table: dict, allowed: set[str], where: str) -> None:
    for k in table:
        if k not in allowed:
            allowed_s = ", ".join(sorted(allowed))
            raise ParameterError(f"{where}.{k}: unknown key (allowed: {allowed_s})")


def scenario_from_dict(d: dict, n_axes: int = 2) -> Scenario:
    from ..tissue import Tissue

    _strict(d, {"duration_s", "operator", "reference", "tissue"}, "scenario")
    dur = d.get("duration_s", 8.0)
    if isinstance(dur, bool) or not isinstance(dur, (int, float)) or not 0 < dur <= 3600:
        raise ParameterError(f"duration_s: must be a number in (0, 3600], got {dur!r}")
    op_raw = d.get("operator", {"kind": "hold"})
    if not isinstance(op_raw, dict):
        raise ParameterError(f"operator: expected a table, got {op_raw!r}")
    op_d = dict(op_raw)
    kind = op_d.pop("kind", "hold")
    if kind not in _OPERATORS:
        raise ParameterError(f"operator.kind: unknown {kind!r} (known: {', '.join(_OPERATORS)})")
    ctor, allowed = _OPERATORS[kind]
    _strict(op_d, allowed, "operator")
    for k, v in op_d.items():
        if k.endswith("_m") and isinstance(v, list) and len(v) != n_axes:
            raise ParameterError(f"operator.{k}: expected {n_axes} values (one per axis), "
                                 f"got {v!r}")
        if k == "axis" and (isinstance(v, bool) or not isinstance(v, int)
                            or not 0 <= v < n_axes):
            raise ParameterError(f"operator.axis: expected an axis index 0..{n_axes - 1}, "
                                 f"got {v!r}")
    try:
        operator = ctor(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in op_d.items()})
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"operator: {exc}") from None
    ref_raw = d.get("reference", {})
    if not isinstance(ref_raw, dict):
        raise ParameterError(f"reference: expected a table, got {ref_raw!r}")
    ref_d = dict(ref_raw)
    _strict(ref_d, {"kind", "amplitude_n", "frequency_hz", "start_s", "axes"}, "reference")
    if ref_d.get("kind", "none") not in ("none", "step", "sine"):
        raise ParameterError(f"reference.kind: unknown {ref_d['kind']!r} (none, step, sine)")
    for k in ("amplitude_n", "frequency_hz", "start_s"):
        v = ref_d.get(k, 0.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise ParameterError(f"reference.{k}: expected a finite number, got {v!r}")
    if "axes" in ref_d:
        axes = ref_d["axes"]
        if not isinstance(axes, list) or not all(
                isinstance(a, int) and not isinstance(a, bool) and 0 <= a < n_axes for a in axes):
            raise ParameterError(f"reference.axes: expected a list of axis indices 0..{n_axes - 1},"
                                 f" got {axes!r}")
        ref_d["axes"] = tuple(axes)
    reference = Reference(**ref_d)
    tissue = Tissue.from_dict(d["tissue"]) if "tissue" in d else None
    return Scenario(float(dur), operator, tissue, reference)


def load_scenario(path: str | Path, n_axes: int = 2) -> Scenario:
    from ..params.io import read_toml

    return scenario_from_dict(read_toml(path, "scenario"), n_axes)


def default_scenario() -> Scenario:
    """A finger tracing the paper's 2.0 cm lump (Kn = 2 N/mm): the demo."""
    from ..tissue import paper_lump

    return Scenario(8.0, trace_circle((0.0, 0.0), 0.006, 3.0, approach_s=1.0), paper_lump(),
                    Reference())

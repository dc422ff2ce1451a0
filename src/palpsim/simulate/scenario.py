"""Scenario files: operator behaviour, tissue and force reference for one run.

```toml
duration_s = 8.0
[operator]            # hold | sinusoid | force_ramp | push_into | trace_circle | press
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
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from ..operator import ForceRamp, Hold, Press, Sinusoid, push_into, trace_circle
from ..params import ParameterError
from ..params.schema import StrictModel, validate
from ..tissue.schema import CaseSchema

Length = Annotated[float, Field(ge=-0.1, le=0.1)]
"""A position or distance of the finger (m): the workspace is 50 mm across."""
Axes = Annotated[list[Length], Field(min_length=1, max_length=3)]
"""One value per axis (m)."""
AxisIndex = Annotated[int, Field(ge=0, le=2)]
Frequency = Annotated[float, Field(gt=0.0, le=100.0)]
"""A palpation or reference frequency (Hz): the force loop's bandwidth is a few Hz."""
Duration = Annotated[float, Field(gt=0.0, le=3600.0)]
Force = Annotated[float, Field(ge=-100.0, le=100.0)]
"""A fingertip force (N): tens of newtons at most."""


class HoldSchema(StrictModel):
    kind: Literal["hold"]
    position_m: Axes = [0.0, 0.0]
    grip: bool = True


class SinusoidSchema(StrictModel):
    kind: Literal["sinusoid"]
    amplitude_m: Length = 0.015
    frequency_hz: Frequency = 1.0
    axis: AxisIndex = 0
    center_m: Axes = [0.0, 0.0]
    fade_in_s: Annotated[float, Field(ge=0.0, le=3600.0)] = 0.5


class ForceRampSchema(StrictModel):
    kind: Literal["force_ramp"]
    peak_force_n: Force = 5.0
    duration_s: Duration = 4.0
    axis: AxisIndex = 0
    position_m: Axes = [0.0, 0.0]


class PushIntoSchema(StrictModel):
    kind: Literal["push_into"]
    axis: AxisIndex
    start_m: Length
    depth_m: Length
    duration_s: Duration
    hold_s: Annotated[float, Field(ge=0.0, le=3600.0)] = 0.5


class TraceCircleSchema(StrictModel):
    kind: Literal["trace_circle"]
    center_m: Axes
    radius_m: Annotated[float, Field(gt=0.0, le=0.1)]
    period_s: Duration
    start_angle_rad: Annotated[float, Field(ge=-100.0, le=100.0)] = float(np.pi)
    approach_s: Annotated[float, Field(ge=0.0, le=3600.0)] = 1.0


class PressSchema(StrictModel):
    """3 axes: press down into a tissue with depth (palpsim.operator.Press)."""

    kind: Literal["press"]
    position_m: Annotated[list[Length], Field(min_length=2, max_length=2)] = [0.0, 0.0]
    depths_m: Annotated[list[Annotated[float, Field(gt=0.0, le=0.03)]],
                        Field(min_length=1, max_length=20)] = [0.0035, 0.0075, 0.014]
    surface_z_m: Length = 0.0
    ramp_s: Duration = 2.0
    hold_s: Duration = 1.0
    lift_m: Annotated[float, Field(ge=0.0, le=0.02)] = 0.002
    slide_m: Annotated[float, Field(ge=-0.02, le=0.02)] = 0.0


OperatorSchema = Annotated[HoldSchema | SinusoidSchema | ForceRampSchema | PushIntoSchema
                           | TraceCircleSchema | PressSchema, Field(discriminator="kind")]

_OPERATORS = {"hold": Hold, "sinusoid": Sinusoid, "force_ramp": ForceRamp,
              "push_into": push_into, "trace_circle": trace_circle, "press": Press}
_XY_ONLY = {("press", "position_m")}  # keys that are (x, y) whatever the axes


class ReferenceSchema(StrictModel):
    kind: Literal["none", "step", "sine"] = "none"
    amplitude_n: Force = 0.0
    frequency_hz: Frequency = 1.0
    start_s: Annotated[float, Field(ge=0.0, le=3600.0)] = 0.0
    axes: Annotated[list[AxisIndex], Field(max_length=3)] = [0, 1]


class ScenarioSchema(StrictModel):
    """A scenario file (see the module docstring): structure and types."""

    duration_s: Annotated[float, Field(gt=0.0, le=3600.0)] = 8.0
    operator: OperatorSchema = HoldSchema(kind="hold")
    reference: ReferenceSchema = ReferenceSchema()
    tissue: CaseSchema | None = None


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


def scenario_from_dict(d: Any, n_axes: int = 2) -> Scenario:
    """Build a scenario from a parsed file; ParameterError naming the key on any problem."""
    from ..tissue import Tissue

    s = validate(ScenarioSchema, d)
    op = s.operator
    kw = op.model_dump(exclude={"kind"})
    if op.kind == "press" and n_axes != 3:
        raise ParameterError("operator.kind: 'press' needs the z axis (n_axes = 3 in the "
                             "configuration)")
    for k, v in kw.items():
        if (op.kind, k) in _XY_ONLY or k == "depths_m":
            continue
        if isinstance(v, list) and len(v) != n_axes:
            raise ParameterError(f"operator.{k}: expected {n_axes} values (one per axis), "
                                 f"got {v!r}")
        if k == "axis" and not v < n_axes:
            raise ParameterError(f"operator.axis: expected an axis index 0..{n_axes - 1}, "
                                 f"got {v!r}")
    if any(a >= n_axes for a in s.reference.axes):
        raise ParameterError(f"reference.axes: expected axis indices 0..{n_axes - 1}, got "
                             f"{s.reference.axes!r}")
    try:
        operator = _OPERATORS[op.kind](**{k: tuple(v) if isinstance(v, list) else v
                                          for k, v in kw.items()})
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"operator: {exc}") from None
    ref = s.reference
    reference = Reference(ref.kind, ref.amplitude_n, ref.frequency_hz, ref.start_s,
                          tuple(ref.axes))
    tissue = None
    if s.tissue is not None:
        try:
            tissue = Tissue.from_schema(s.tissue)
        except ParameterError as exc:
            raise ParameterError(f"tissue.{exc}") from None
    return Scenario(float(s.duration_s), operator, tissue, reference)


def load_scenario(path: str | Path, n_axes: int = 2) -> Scenario:
    from ..params.io import read_toml

    return scenario_from_dict(read_toml(path, "scenario"), n_axes)


def default_scenario(n_axes: int = 2) -> Scenario:
    """A finger tracing the paper's 2.0 cm lump (Kn = 2 N/mm): the demo. With 3 axes:
    three presses (light, medium, deep) over a deep carcinoma (docs/depth.md)."""
    from ..tissue import depth_case, paper_lump

    if n_axes == 3:
        op = Press()
        return Scenario(op.duration_s + 0.5, op, depth_case(), Reference(axes=()))

    return Scenario(8.0, trace_circle((0.0, 0.0), 0.006, 3.0, approach_s=1.0), paper_lump(),
                    Reference())

"""The verdict of a paper target against computed metric rows (one definition).

``palpsim calibrate`` (fit and predict), its Monte Carlo and the tests use
:func:`target_value` and :func:`holds`; the experiments' own row verdicts use the
same tolerances (``tests/calibration`` checks that the two agree on the preset).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from . import Target


def _rows_for(target: Target, rows: Iterable) -> list:
    return [r for r in rows if r.experiment == target.experiment and r.metric == target.metric
            and (target.setting is None or r.setting == target.setting)]


def target_value(target: Target, rows: Sequence) -> Any:
    """The computed value(s) a target is checked against: one value per axis and setting
    (a list), or for ``decreasing_with_tq`` the list of (Tq label, RMS) pairs."""
    sel = _rows_for(target, rows)
    if target.check == "decreasing_with_tq":
        return [(r.setting, r.value) for r in sel]
    axes = set(target.axes)
    return [r.value for r in sel if r.axis in axes or r.axis not in ("x", "y", "z")]


def _tq_ms(label: str) -> float:
    return float(label.split("=")[1].split()[0])


def holds(target: Target, value: Any) -> bool:
    """Whether the computed ``value`` (from :func:`target_value`) meets the target."""
    if target.check == "decreasing_with_tq":
        pairs = sorted(value, key=lambda p: _tq_ms(p[0]))
        v = [p[1] for p in pairs]
        return len(v) >= 2 and all(b > a for a, b in zip(v, v[1:]))
    if not value:
        return False
    ok = []
    for v in value:
        if isinstance(v, float) and not math.isfinite(v):
            ok.append(False)
            continue
        if target.check == "equals":
            ok.append(bool(v) == bool(target.value))
        elif target.check == "at_most":
            ok.append(v <= target.value)
        elif target.check == "below":
            ok.append(v < target.value)
        elif target.check == "within_abs":
            ok.append(abs(v - target.value) <= target.tolerance)
        elif target.check == "within_rel":
            ok.append(abs(v - target.value) <= target.tolerance * abs(target.value))
        else:
            raise ValueError(f"unknown check {target.check!r}")
    return all(ok)


def describe(target: Target) -> str:
    """The target's rule as text (generated from its fields)."""
    c, v, u = target.check, target.value, f" {target.unit}" if target.unit else ""
    if c == "decreasing_with_tq":
        return "strictly smaller at each smaller Tq"
    if c == "equals":
        return f"= {str(v).lower()}"
    if c == "at_most":
        return f"<= {v:g}{u}"
    if c == "below":
        return f"< {v:g}{u}"
    if c == "within_abs":
        return f"{v:g} +- {target.tolerance:g}{u}"
    return f"{v:g}{u} +- {target.tolerance * 100:g} %"


STIFFNESS_WEBER_FRACTION = 0.23
"""The smallest relative difference in stiffness that people tell apart pressing with a
finger: 0.23 (Jones & Hunter 1990, Exp. Brain Res. 79, "A perceptual analysis of
stiffness"). The one threshold of :func:`perceptible`."""


def perceptible(stiffness_contrast: float) -> bool:
    """Whether a finger tells a region apart from its surroundings by stiffness: the
    relative stiffness difference reaches :data:`STIFFNESS_WEBER_FRACTION`. The depth
    press, its report, the trainer and the tests use this one definition."""
    return bool(math.isfinite(stiffness_contrast)
                and abs(stiffness_contrast) >= STIFFNESS_WEBER_FRACTION)

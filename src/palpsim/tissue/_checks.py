"""Small validation helpers of the tissue package (one-line ParameterError messages)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from palpsim.params import ParameterError


def number(name: str, value: Any, *, gt: float | None = None, ge: float | None = None,
           le: float | None = None) -> float:
    """Return ``value`` as a float after checking it is a finite number within the range."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(f"{name}: expected a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name}: must be finite, got {value!r}")
    if gt is not None and not v > gt:
        raise ParameterError(f"{name}: must be > {gt:g}, got {value!r}")
    if ge is not None and not v >= ge:
        raise ParameterError(f"{name}: must be >= {ge:g}, got {value!r}")
    if le is not None and not v <= le:
        raise ParameterError(f"{name}: must be <= {le:g}, got {value!r}")
    return v


def vector(name: str, value: Any, *, nonzero: bool = False) -> tuple[float, ...]:
    """Return a finite 2- or 3-component vector as a tuple of floats."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ParameterError(f"{name}: expected 2 or 3 numbers, got {value!r}")
    if len(value) not in (2, 3):
        raise ParameterError(f"{name}: expected 2 or 3 components, got {len(value)}")
    out = tuple(number(f"{name}[{i}]", v) for i, v in enumerate(value))
    if nonzero and not any(out):
        raise ParameterError(f"{name}: must not be the zero vector, got {list(value)!r}")
    return out


MIN_DIRECTION_NORM = 1e-9
"""Shortest vector accepted as a direction: below it the normalised components lose
their meaning (and [1e-200, 0] squared underflows to a zero length)."""


def unit(name: str, value: Any) -> tuple[float, ...]:
    """A nonzero vector scaled to unit length (same number of components)."""
    v = vector(name, value, nonzero=True)
    n = math.hypot(*v)  # no underflow of the squares for tiny components
    if not n > MIN_DIRECTION_NORM:
        raise ParameterError(f"{name}: too short to give a direction (length {n:.3g}, "
                             f"needs > {MIN_DIRECTION_NORM:g}), got {list(value)!r}")
    return tuple(c / n for c in v)


def pad3(v: Sequence[float]) -> np.ndarray:
    """A 2- or 3-component vector as a float64 3-vector (2-D means z = 0)."""
    a = np.zeros(3)
    a[: len(v)] = v
    return a


def point(p: Any) -> np.ndarray:
    """A query point of 2 or 3 components as a float64 3-vector (z = 0 for 2-D)."""
    a = np.asarray(p, dtype=float).reshape(-1)
    if a.shape[0] == 3:
        return a
    if a.shape[0] == 2:
        return np.array([a[0], a[1], 0.0])
    raise ValueError(f"point: expected 2 or 3 components, got shape {np.shape(p)}")

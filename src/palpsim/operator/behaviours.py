"""Simulated operators: a fingertip impedance driven by an intended trajectory.

The finger rests on the breast model on the platform. With the rigid contact (the
preset) its mass moves with the platform (it is added to the moving mass in the
plant); with the silicone breast model in series it is a mass of its own on the
silicone (docs/breast_model.md). It pushes with

    f_op = f_int + k_h (x_int - x) + b_h (v_int - v)

where x_int(t) is the intended position and f_int(t) an intended force. A
behaviour turns time into those intents (and chooses k_h, b_h: a light
fingertip, or a hand that grips and holds). Behaviours are pure functions of
time: they never read a clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..layout import IN_B, IN_F, IN_K, IN_X, N_INPUT
from ..params import OperatorParams, ParameterError


def _vec(v: Sequence[float] | float, n_axes: int) -> np.ndarray:
    a = np.zeros(n_axes)
    v = np.atleast_1d(np.asarray(v, dtype=float))
    a[: min(len(v), n_axes)] = v[:n_axes]
    return a


class Behaviour:
    """Base: subclasses implement :meth:`intent` (positions and forces over time)."""

    grip: bool = False

    def intent(self, t_s: np.ndarray, n_axes: int) -> tuple[np.ndarray, np.ndarray]:
        """Intended position (m) and force (N), each of shape (len(t_s), n_axes)."""
        raise NotImplementedError

    def inputs(self, t_s: np.ndarray, n_axes: int, op: OperatorParams) -> np.ndarray:
        """Kernel input rows (len(t_s), n_axes * N_INPUT) for the operator channels."""
        x, f = self.intent(np.asarray(t_s, dtype=float), n_axes)
        out = np.zeros((len(t_s), n_axes * N_INPUT))
        k, b = self.impedance(op, n_axes)
        for ax in range(n_axes):
            out[:, ax * N_INPUT + IN_X] = x[:, ax]
            out[:, ax * N_INPUT + IN_F] = f[:, ax]
            out[:, ax * N_INPUT + IN_K] = k[ax]
            out[:, ax * N_INPUT + IN_B] = b[ax]
        return out

    def impedance(self, op: OperatorParams, n_axes: int) -> tuple[np.ndarray, np.ndarray]:
        """Finger stiffness (N/m) and damping (N s/m) per axis."""
        if self.grip:
            return (np.full(n_axes, op.grip_stiffness_n_per_m),
                    np.full(n_axes, op.grip_damping_n_s_per_m))
        return (np.full(n_axes, op.finger_stiffness_n_per_m),
                np.full(n_axes, op.finger_damping_n_s_per_m))

    def start_position_m(self, n_axes: int) -> np.ndarray:
        return self.intent(np.zeros(1), n_axes)[0][0]


@dataclass(frozen=True)
class Hold(Behaviour):
    """Hold the platform still at ``position_m`` with a gripping hand."""

    position_m: Sequence[float] = (0.0, 0.0)
    grip: bool = True

    def intent(self, t_s, n_axes):
        x = np.tile(_vec(self.position_m, n_axes), (len(t_s), 1))
        return x, np.zeros_like(x)


@dataclass(frozen=True)
class Sinusoid(Behaviour):
    """Move the platform sinusoidally along one axis (the hand drives it)."""

    amplitude_m: float = 0.015
    frequency_hz: float = 1.0
    axis: int = 0
    center_m: Sequence[float] = (0.0, 0.0)
    fade_in_s: float = 0.5
    grip: bool = True

    def __post_init__(self):
        if not (np.isfinite(self.amplitude_m) and self.frequency_hz > 0):
            raise ParameterError("Sinusoid: amplitude_m must be finite and frequency_hz > 0")

    def intent(self, t_s, n_axes):
        x = np.tile(_vec(self.center_m, n_axes), (len(t_s), 1))
        env = np.clip(t_s / self.fade_in_s, 0.0, 1.0) if self.fade_in_s > 0 else 1.0
        x[:, self.axis] += env * self.amplitude_m * np.sin(2 * np.pi * self.frequency_hz * t_s)
        return x, np.zeros_like(x)


@dataclass(frozen=True)
class ForceRamp(Behaviour):
    """Push with an intended force that ramps up to ``peak_force_n`` and back down,
    the finger otherwise compliant (fingertip impedance around ``position_m``)."""

    peak_force_n: float = 5.0
    duration_s: float = 4.0
    axis: int = 0
    position_m: Sequence[float] = (0.0, 0.0)

    def __post_init__(self):
        # a fingertip pushes with tens of newtons at most; beyond that the run is
        # a crash test of the end stops, not a palpation
        if not (np.isfinite(self.peak_force_n) and abs(self.peak_force_n) <= 100.0):
            raise ParameterError(f"ForceRamp.peak_force_n: {self.peak_force_n!r} is out of "
                                 "range, allowed -100 to 100 N")
        if not (np.isfinite(self.duration_s) and self.duration_s > 0):
            raise ParameterError(f"ForceRamp.duration_s: must be > 0, got {self.duration_s!r}")

    def intent(self, t_s, n_axes):
        x = np.tile(_vec(self.position_m, n_axes), (len(t_s), 1))
        f = np.zeros_like(x)
        tri = 1.0 - np.abs(2.0 * np.clip(t_s / self.duration_s, 0.0, 1.0) - 1.0)
        f[:, self.axis] = self.peak_force_n * tri
        return x, f


@dataclass(frozen=True)
class FollowPath(Behaviour):
    """Follow an intended path ``path(t_s) -> (len(t), n_axes)`` with the fingertip."""

    path: Callable[[np.ndarray], np.ndarray] = field(default=lambda t: np.zeros((len(t), 2)))
    grip: bool = False

    def intent(self, t_s, n_axes):
        p = np.asarray(self.path(t_s), dtype=float)
        x = np.zeros((len(t_s), n_axes))
        x[:, : min(n_axes, p.shape[1])] = p[:, :n_axes]
        return x, np.zeros_like(x)


def push_into(axis: int, start_m: float, depth_m: float, duration_s: float,
              n_axes: int = 2, hold_s: float = 0.5, tap_m: float = 0.0,
              tap_time_s: float | None = None, tap_duration_s: float = 0.03) -> FollowPath:
    """Press slowly along ``axis`` from ``start_m`` by ``depth_m`` and back (triangle),
    after ``hold_s`` at the start: the stiffness experiment's operator.

    ``tap_m`` adds a short jolt of the intended position (a firm tap of the finger,
    ``tap_duration_s`` long, at ``tap_time_s`` after the start; default: 30 % into the
    press, when the finger is in contact), so that stability is tested against a
    perturbation and not only against a smooth ramp that friction may hold still.
    """
    if not (math.isfinite(tap_m) and tap_m >= 0.0 and tap_duration_s > 0.0):
        raise ParameterError("push_into: tap_m must be >= 0 and tap_duration_s > 0")
    t_tap = hold_s + 0.3 * duration_s if tap_time_s is None else float(tap_time_s)

    def path(t: np.ndarray) -> np.ndarray:
        p = np.zeros((len(t), n_axes))
        tau = np.clip((t - hold_s) / duration_s, 0.0, 1.0)
        p[:, axis] = start_m + depth_m * (1.0 - np.abs(2.0 * tau - 1.0))
        if tap_m > 0.0:
            p[:, axis] += tap_m * ((t >= t_tap) & (t < t_tap + tap_duration_s))
        return p

    return FollowPath(path=path)


def trace_circle(center_m: Sequence[float], radius_m: float, period_s: float,
                 start_angle_rad: float = np.pi, approach_s: float = 1.0,
                 n_axes: int = 2) -> FollowPath:
    """Trace a circle of intended radius ``radius_m`` (inside a lump the device
    pushes back, so the fingertip rides on the surface), after approaching its
    start point radially from outside during ``approach_s``."""
    c = _vec(center_m, n_axes)

    def path(t: np.ndarray) -> np.ndarray:
        p = np.tile(c, (len(t), 1))
        ang = start_angle_rad + 2 * np.pi * np.clip(t - approach_s, 0.0, None) / period_s
        r0 = radius_m * 2.0  # start outside the lump, move in radially
        r = np.where(t < approach_s, r0 + (radius_m - r0) * t / approach_s, radius_m)
        p[:, 0] += r * np.cos(ang)
        if n_axes > 1:
            p[:, 1] += r * np.sin(ang)
        return p

    return FollowPath(path=path)


@dataclass(frozen=True)
class Press(Behaviour):
    """Press down (z, axis 2) at ``position_m`` (x, y) into a tissue with depth: from
    ``lift_m`` above the skin at ``surface_z_m`` to each intended indentation of
    ``depths_m`` in turn (a ramp of ``ramp_s``, a hold of ``hold_s``, back up in
    ``ramp_s``), with a gripping hand (the intent is followed stiffly). ``slide_m``
    moves the finger along x by that much during each hold (a stroke over the skin,
    for the tangential force). The pressing profile is the parameter; 3 axes only."""

    position_m: Sequence[float] = (0.0, 0.0)
    depths_m: Sequence[float] = (0.0035, 0.0075, 0.014)
    surface_z_m: float = 0.0
    ramp_s: float = 2.0
    hold_s: float = 1.0
    lift_m: float = 0.002
    slide_m: float = 0.0
    grip: bool = True

    def __post_init__(self):
        d = np.asarray(self.depths_m, dtype=float)
        if d.ndim != 1 or len(d) < 1 or not np.all(np.isfinite(d)) or np.any(d <= 0) \
                or np.any(d > 0.03):
            raise ParameterError(f"Press.depths_m: one or more depths in (0, 0.03] m, got "
                                 f"{self.depths_m!r}")
        for key in ("ramp_s", "hold_s"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"Press.{key}: must be > 0, got {v!r}")
        if not (np.isfinite(self.lift_m) and 0 <= self.lift_m <= 0.02
                and np.isfinite(self.slide_m) and abs(self.slide_m) <= 0.02):
            raise ParameterError("Press: lift_m in [0, 0.02] m and |slide_m| <= 0.02 m")

    @property
    def period_s(self) -> float:
        """Duration of one press (down, hold, up)."""
        return 2.0 * self.ramp_s + self.hold_s

    @property
    def duration_s(self) -> float:
        return self.period_s * len(self.depths_m)

    def intent(self, t_s, n_axes):
        if n_axes != 3:
            raise ParameterError("Press: needs the z axis (n_axes = 3)")
        x = np.tile(_vec(self.position_m, 3), (len(t_s), 1))
        top = self.surface_z_m + self.lift_m
        x[:, 2] = top
        for i, d in enumerate(np.asarray(self.depths_m, dtype=float)):
            tau = t_s - i * self.period_s
            down = np.clip(tau / self.ramp_s, 0.0, 1.0) \
                - np.clip((tau - self.ramp_s - self.hold_s) / self.ramp_s, 0.0, 1.0)
            on = (tau >= 0) & (tau < self.period_s)
            x[on, 2] = top - (self.lift_m + d) * down[on]
            slide = np.clip((tau - self.ramp_s) / self.hold_s, 0.0, 1.0) * (tau < self.period_s)
            x[on, 0] += self.slide_m * slide[on]
        return x, np.zeros_like(x)

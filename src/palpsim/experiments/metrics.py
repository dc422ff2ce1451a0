"""Metric functions of the paper's experiments (pure numpy, SI units in and out).

Each function takes plain arrays, so it can be tested on synthetic signals
with known answers (``tests/experiments/test_metrics.py``) and used on any
recording. Values the paper reports in mm or N/mm are converted here, at the
edge, and say so in their names (``measured_stiffness_n_per_mm``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "rise_time_10_90_s", "time_to_63_s", "overshoot_pct", "steady_state_error_n",
    "fit_sinusoid", "gain", "phase_lag_deg", "residual_force_rms_n", "residual_force_peak_n",
    "linear_slope", "measured_stiffness_n_per_mm", "highpass", "windowed_rms",
    "radius_error_mm", "max_penetration_mm", "felt_stiffness_ratio",
]


# -- step response (Fig. 7) ----------------------------------------------------------
def _first_crossing_s(t: np.ndarray, y: np.ndarray, level: float, rising: bool) -> float:
    """Time at which ``y`` first crosses ``level`` (linear interpolation); NaN if never."""
    s = (y >= level) if rising else (y <= level)
    if not s.any():
        return math.nan
    i = int(np.argmax(s))
    if i == 0:
        return float(t[0])
    y0, y1 = y[i - 1], y[i]
    frac = 0.0 if y1 == y0 else (level - y0) / (y1 - y0)
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def _step_part(t, y, t_step_s):
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    m = t >= t_step_s
    return t[m] - t_step_s, y[m]


def rise_time_10_90_s(t_s, y, t_step_s: float, initial: float, final: float) -> float:
    """10-90 % rise time (s) of a step from ``initial`` to ``final`` applied at ``t_step_s``.

    Parameters
    ----------
    t_s : array, time (s)
    y : array, response (any unit)
    t_step_s : float, time of the step (s)
    initial, final : float, the response's level before the step and its target

    Returns
    -------
    float : time between the first crossings of 10 % and 90 % of the step (NaN if
    the response never gets there). For a first-order lag of time constant T the
    value is T ln 9 = 2.197 T.
    """
    tt, yy = _step_part(t_s, y, t_step_s)
    d = final - initial
    rising = d > 0
    t10 = _first_crossing_s(tt, yy, initial + 0.1 * d, rising)
    t90 = _first_crossing_s(tt, yy, initial + 0.9 * d, rising)
    return t90 - t10


def time_to_63_s(t_s, y, t_step_s: float, initial: float, final: float) -> float:
    """Time (s) from the step to the first crossing of 63.2 % of the step (T of a 1st-order lag)."""
    tt, yy = _step_part(t_s, y, t_step_s)
    d = final - initial
    return _first_crossing_s(tt, yy, initial + (1.0 - math.exp(-1.0)) * d, d > 0)


def overshoot_pct(t_s, y, t_step_s: float, initial: float, final: float) -> float:
    """Peak overshoot beyond ``final`` after the step, in percent of the step size (>= 0)."""
    _, yy = _step_part(t_s, y, t_step_s)
    d = final - initial
    peak = yy.max() if d > 0 else yy.min()
    return max(0.0, float((peak - final) / d * 100.0))


def steady_state_error_n(t_s, y, reference: float, window_s: float = 0.2) -> float:
    """Mean of ``y`` over the last ``window_s`` seconds minus ``reference`` (signed, N)."""
    t = np.asarray(t_s, float)
    y = np.asarray(y, float)
    m = t >= t[-1] - window_s
    return float(y[m].mean() - reference)


# -- sinusoidal response (Fig. 8) ----------------------------------------------------
def fit_sinusoid(t_s, y, frequency_hz: float) -> tuple[float, float, float]:
    """Least-squares fit y ~ A sin(2 pi f t + phi) + c.

    Returns
    -------
    (amplitude, phase_rad, offset)
    """
    t = np.asarray(t_s, float)
    w = 2.0 * math.pi * frequency_hz
    m = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (a, b, c), *_ = np.linalg.lstsq(m, np.asarray(y, float), rcond=None)
    # a sin + b cos = A sin(wt + phi), A = hypot(a, b), phi = atan2(b, a)
    return float(math.hypot(a, b)), float(math.atan2(b, a)), float(c)


def gain(t_s, reference, response, frequency_hz: float) -> float:
    """Amplitude ratio response/reference of the fitted sinusoids at ``frequency_hz``."""
    ar, _, _ = fit_sinusoid(t_s, reference, frequency_hz)
    ay, _, _ = fit_sinusoid(t_s, response, frequency_hz)
    return ay / ar


def phase_lag_deg(t_s, reference, response, frequency_hz: float) -> float:
    """Phase lag (deg, positive = response behind) of the fitted sinusoids, in (-180, 180]."""
    _, pr, _ = fit_sinusoid(t_s, reference, frequency_hz)
    _, py, _ = fit_sinusoid(t_s, response, frequency_hz)
    lag = math.degrees(pr - py)
    return float(-((-lag + 180.0) % 360.0 - 180.0))


# -- disturbance rejection (Fig. 9) --------------------------------------------------
def residual_force_rms_n(force_n, reference_n) -> float:
    """RMS (N) of force minus reference."""
    r = np.asarray(force_n, float) - np.asarray(reference_n, float)
    return float(np.sqrt(np.mean(r**2)))


def residual_force_peak_n(force_n, reference_n) -> float:
    """Largest |force - reference| (N)."""
    r = np.asarray(force_n, float) - np.asarray(reference_n, float)
    return float(np.max(np.abs(r)))


# -- stiffness (Fig. 10) -------------------------------------------------------------
def linear_slope(x, y) -> float:
    """Least-squares slope dy/dx of a straight line with intercept (NaN if < 3 points)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if len(x) < 3 or np.ptp(x) == 0.0:
        return math.nan
    return float(np.polyfit(x, y, 1)[0])


def measured_stiffness_n_per_mm(displacement_m, force_n, contact_m: float,
                                min_depth_m: float = 0.5e-3) -> float:
    """Slope (N/mm) of force vs displacement over the contact part.

    Parameters
    ----------
    displacement_m : array, platform displacement (m), increasing into the wall
    force_n : array, force (N) the finger applies (force sensor), positive into the wall
    contact_m : float, displacement of the wall surface (m)
    min_depth_m : float, samples shallower than this are left out, so that the
        moment of touching (and sensor quantisation near it) does not bias the fit
    """
    d = np.asarray(displacement_m, float)
    m = d > contact_m + min_depth_m
    return linear_slope(d[m], np.asarray(force_n, float)[m]) * 1e-3


def highpass(y, dt_s: float, cutoff_hz: float) -> np.ndarray:
    """``y`` minus its centred moving average over 1/cutoff_hz (a crude high-pass, zero phase)."""
    y = np.asarray(y, float)
    n = max(3, int(round(1.0 / (cutoff_hz * dt_s))) | 1)
    pad = n // 2
    yp = np.pad(y, pad, mode="edge")
    avg = np.convolve(yp, np.ones(n) / n, mode="valid")
    return y - avg


def windowed_rms(y, n_window: int) -> np.ndarray:
    """RMS of consecutive non-overlapping windows of ``n_window`` samples."""
    y = np.asarray(y, float)
    k = len(y) // n_window
    if k == 0:
        return np.array([float(np.sqrt(np.mean(y**2)))]) if len(y) else np.zeros(0)
    return np.sqrt(np.mean(y[: k * n_window].reshape(k, n_window) ** 2, axis=1))


# -- lump trace and collapse (Fig. 11) -----------------------------------------------
def radius_error_mm(position_m, center_m, radius_m: float) -> float:
    """Mean | |p - c| - R | (mm) over the given samples (the contact part of a trace)."""
    p = np.asarray(position_m, float)[:, :2]
    r = np.hypot(p[:, 0] - center_m[0], p[:, 1] - center_m[1])
    return float(np.mean(np.abs(r - radius_m)) * 1e3)


def max_penetration_mm(position_m, center_m, radius_m: float) -> float:
    """Largest depth (mm) inside the circle (0 if the trace never enters it)."""
    p = np.asarray(position_m, float)[:, :2]
    r = np.hypot(p[:, 0] - center_m[0], p[:, 1] - center_m[1])
    return float(max(0.0, (radius_m - r.min()) * 1e3))


def felt_stiffness_ratio(depth_m, normal_force_n, soft_mask, min_depth_m: float = 0.2e-3
                         ) -> tuple[float, float, float]:
    """Felt stiffness inside the soft area over that outside it, from force vs penetration.

    Parameters
    ----------
    depth_m : array, penetration depth (m) of the finger point (> 0 inside)
    normal_force_n : array, force (N) the finger pushes inward along the surface normal
    soft_mask : bool array, samples whose nearest surface point is in the soft area
    min_depth_m : float, shallower samples are left out of both fits

    Returns
    -------
    (ratio, k_soft_n_per_m, k_hard_n_per_m) : slopes of force vs depth (least
    squares through the origin, as the law fr = Kn dl is), NaN where fewer
    than 3 samples are in contact.
    """
    d = np.asarray(depth_m, float)
    f = np.asarray(normal_force_n, float)
    s = np.asarray(soft_mask, bool)
    c = d > min_depth_m

    def k(m):
        if m.sum() < 3:
            return math.nan
        return float(np.dot(d[m], f[m]) / np.dot(d[m], d[m]))

    ks, kh = k(c & s), k(c & ~s)
    return ks / kh, ks, kh

"""The instability detector: a sustained oscillation of the platform position.

One definition, used by every experiment and by the nonlinear stability probe
(:mod:`palpsim.analysis.validate`). It works on the platform *position* (the
encoder, m), not the velocity: a velocity threshold misses small sustained
limit cycles (a 0.2 mm buzz at 6 Hz has only about 5 mm/s RMS velocity), which
an operator nevertheless feels.

Method
------
1. Voluntary motion is removed with a zero-phase Butterworth high-pass
   (order :data:`FILTER_ORDER`, corner :data:`HIGHPASS_CORNER_HZ`, second-order
   sections run forwards and backwards, :func:`scipy.signal.sosfiltfilt`);
   palpation itself is at most about 1 Hz (Takaiwa 2014). An upper corner can
   be given to make it a band-pass. At the two ends the signal is extended by
   an odd reflection about a local cubic fit (one period of the corner long),
   so that the slope and curvature of the voluntary motion at a cut do not
   ring through the filter as a false oscillation.
2. The band-limited signal's RMS is taken in a sliding window of
   :data:`WINDOW_S` centred on every sample (shortened at the two ends of the
   signal), so that the windowed RMS is a time series at the signal's own
   rate.
3. The run is UNSTABLE iff the windowed RMS stays above the threshold, without
   a break, for at least :data:`SUSTAINED_S`: at least ``sustained_s / dt_s``
   consecutive samples. A decaying contact transient drops below within well
   under a second (its windowed RMS is above for its own duration plus about
   one window); a growing or sustained oscillation does not. Equivalently:
   the *sustained level* (the largest RMS that the windowed RMS stays above
   over ``sustained_s``) exceeds the threshold.

   The windowed RMS is evaluated at every sample, not only every half window:
   on a half-window grid a run of k windows "lasts" either (k - 1) or k half
   windows or covers (k + 1) half windows, depending on the convention, and a
   large transient (2 mm at 8 Hz, decaying in 0.1 s) shows up in every window
   that touches it, so the covered-span convention calls it unstable.

The threshold
-------------
:data:`DISPLACEMENT_THRESHOLD_M` = 100 µm RMS (about 0.14 mm amplitude for a
sine): ten counts of the rig's 10 µm encoder (35 times its quantisation RMS,
10 µm / sqrt(12) = 2.9 µm) and above the device's own D/A-quantisation hunting:
one 2.44 mV count of the 12-bit D/A is about 0.8 N of static force at the valve
null, and the calibrated preset hunts at 10-60 µm RMS at rest and in contact
(measured), which the paper's operator called stable. A sub-millimetre buzz
(0.2 mm at 7 Hz: 141 µm RMS, about 6 mm/s of velocity, which a 10 mm/s velocity
rule missed) is caught; it lies well above the fingertip's vibrotactile detection
threshold at 5-40 Hz (Bolanowski, Gescheider, Verrillo and Checkosky, J. Acoust.
Soc. Am. 84, 1680-1694, 1988: roughly 10-30 µm), so a finger feels what is called
unstable.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import minimum_filter1d

__all__ = [
    "DISPLACEMENT_THRESHOLD_M", "HIGHPASS_CORNER_HZ", "BAND_HZ", "FILTER_ORDER", "WINDOW_S",
    "SUSTAINED_S", "OscillationVerdict", "detect_oscillation", "detect_oscillation_many",
    "recording_stable", "describe_criterion",
]

DISPLACEMENT_THRESHOLD_M = 100e-6
"""Band-limited displacement RMS (m) that counts as oscillating (see the module docstring)."""
HIGHPASS_CORNER_HZ = 3.0
"""High-pass corner (Hz) that removes voluntary motion (palpation is at most ~1 Hz)."""
BAND_HZ: tuple[float, float | None] = (HIGHPASS_CORNER_HZ, None)
"""Default analysis band (Hz): (lower corner, upper corner or None for a high-pass)."""
FILTER_ORDER = 4
"""Order of the Butterworth filter (run forwards and backwards: zero phase)."""
WINDOW_S = 0.5
"""Length (s) of the RMS window, centred on each sample."""
SUSTAINED_S = 1.0
"""How long (s) the windowed RMS has to stay above the threshold to be unstable."""

_EDGE_FIT_DEGREE = 3


@dataclass(frozen=True, slots=True)
class OscillationVerdict:
    """What :func:`detect_oscillation` found in one position signal.

    Attributes
    ----------
    stable : bool
        False iff the band-limited windowed RMS stayed above ``threshold_m`` for
        at least the sustained span without a break.
    sustained_rms_m : float
        The sustained level (m) that decided: the largest value that the
        band-limited windowed RMS stays above for ``sustained_s`` (the maximum,
        over runs of that length, of the run's minimum windowed RMS);
        ``stable == (sustained_rms_m <= threshold_m)``.
    peak_window_rms_m : float
        Largest windowed RMS (m) anywhere in the signal.
    dominant_frequency_hz : float
        Frequency (Hz) of the largest spectral peak of the band-limited signal
        over the analysed span (the decisive run, widened to every adjacent
        sample whose windowed RMS is at or above its level); NaN if that span is exactly zero.
    growth_ratio : float
        RMS of the last window over the first (whole windows inside the
        analysed span) (> 1: growing, ~1: sustained, < 1: decaying); NaN if the first is zero.
    threshold_m : float
        The threshold (m) the verdict was made with.
    """

    stable: bool
    sustained_rms_m: float
    peak_window_rms_m: float
    dominant_frequency_hz: float
    growth_ratio: float
    threshold_m: float


def describe_criterion(band_hz: tuple[float, float | None] = BAND_HZ,
                       threshold_m: float = DISPLACEMENT_THRESHOLD_M,
                       sustained_s: float = SUSTAINED_S) -> str:
    """The instability criterion as text, for metric notes and reports.

    >>> describe_criterion()
    'band-limited (> 3 Hz) displacement RMS > 20 µm for 1 s'
    """
    lo, hi = band_hz
    band = f"> {lo:g} Hz" if hi is None else f"{lo:g}-{hi:g} Hz"
    return (f"band-limited ({band}) displacement RMS > {threshold_m * 1e6:g} µm "
            f"for {sustained_s:g} s")


# -- input checks ------------------------------------------------------------------
def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
    return v


def _band(band_hz, dt_s: float) -> tuple[float, float | None]:
    try:
        lo, hi = band_hz
    except (TypeError, ValueError):
        raise ValueError(f"band_hz: must be a pair (low_hz, high_hz or None), "
                         f"got {band_hz!r}") from None
    lo = _positive("band_hz[0]", lo)
    nyquist_hz = 0.5 / dt_s
    if hi is not None:
        hi = _positive("band_hz[1]", hi)
        if not lo < hi:
            raise ValueError(f"band_hz: the low corner must be below the high one, "
                             f"got {band_hz!r}")
        if not hi < nyquist_hz:
            raise ValueError(f"band_hz[1]: must be below the Nyquist frequency "
                             f"{nyquist_hz:g} Hz of dt_s = {dt_s:g} s, got {hi:g}")
    if not lo < nyquist_hz:
        raise ValueError(f"band_hz[0]: must be below the Nyquist frequency {nyquist_hz:g} Hz "
                         f"of dt_s = {dt_s:g} s, got {lo:g}")
    return lo, hi


def _samples(name: str, duration_s: float, dt_s: float, at_least: int) -> int:
    n = int(round(duration_s / dt_s))
    if n < at_least:
        raise ValueError(f"{name}: must span at least {at_least} samples of dt_s = {dt_s:g} s, "
                         f"got {duration_s:g} s")
    return n


def _positions_2d(position_m, n_min: int, dt_s: float, sustained_s: float,
                  window_s: float) -> np.ndarray:
    try:
        x = np.asarray(position_m, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("position_m: must be an array of numbers") from None
    if x.ndim != 2:
        raise ValueError(f"position_m: must be 2-D (n_samples, n_signals), got shape {x.shape}")
    if x.shape[0] < n_min:
        raise ValueError(
            f"position_m: {x.shape[0]} samples ({x.shape[0] * dt_s:g} s) is shorter than the "
            f"sustained span: need at least {n_min} samples ({n_min * dt_s:g} s) for "
            f"sustained_s = {sustained_s:g} s and window_s = {window_s:g} s "
            f"at dt_s = {dt_s:g} s")
    if not np.all(np.isfinite(x)):
        bad = np.argwhere(~np.isfinite(x))[0]
        raise ValueError(f"position_m: non-finite value {x[tuple(bad)]!r} at sample {bad[0]}"
                         + (f", signal {bad[1]}" if x.shape[1] > 1 else ""))
    return x


# -- the filter ---------------------------------------------------------------------
def _edge_extension(x: np.ndarray, n_fit: int, n_pad: int) -> np.ndarray:
    """``n_pad`` samples before ``x[0]``: odd reflection about a local cubic fit.

    With p the least-squares cubic through the first ``n_fit`` samples and
    r = x - p, the extension at -k is p(-k) + 2 r(0) - r(k): continuous in
    value and slope, and the smooth part (voluntary motion) continues with its
    own curvature instead of being folded. Returns the samples in time order.
    """
    t_fit = np.arange(n_fit, dtype=float)
    deg = min(_EDGE_FIT_DEGREE, n_fit - 1)
    vander = np.vander(t_fit, deg + 1)
    coef, *_ = np.linalg.lstsq(vander, x[:n_fit], rcond=None)  # (deg+1, n_signals)
    k = np.arange(1, n_pad + 1, dtype=float)
    p_minus = np.vander(-k, deg + 1) @ coef
    p_plus = np.vander(k, deg + 1) @ coef
    r0 = x[0] - coef[-1]
    ext = p_minus + 2.0 * r0 - (x[1:n_pad + 1] - p_plus)
    return ext[::-1]


def _band_limited(x: np.ndarray, dt_s: float, band: tuple[float, float | None]) -> np.ndarray:
    """Zero-phase Butterworth band-limiting of each column of ``x`` (n_samples, n_signals)."""
    from scipy import signal as _signal  # here: scipy.signal takes a second to import

    lo, hi = band
    fs_hz = 1.0 / dt_s
    if hi is None:
        sos = _signal.butter(FILTER_ORDER, lo, btype="highpass", fs=fs_hz, output="sos")
    else:
        sos = _signal.butter(FILTER_ORDER, (lo, hi), btype="bandpass", fs=fs_hz, output="sos")
    x = x - x[:1]  # the filter removes the offset anyway; a still signal gives exact zeros
    n = x.shape[0]
    n_fit = min(n, max(_EDGE_FIT_DEGREE + 2, int(round(1.0 / (lo * dt_s)))))
    n_pad = min(n - 1, 3 * n_fit)
    head = _edge_extension(x, n_fit, n_pad)
    tail = _edge_extension(x[::-1], n_fit, n_pad)[::-1]
    xp = np.concatenate([head, x, tail], axis=0)
    y = _signal.sosfiltfilt(sos, xp, axis=0, padtype=None)
    return y[n_pad:n_pad + n]


def _moving_rms(y: np.ndarray, n_window: int) -> np.ndarray:
    """RMS over ``n_window`` samples centred on each sample, shortened at the ends."""
    n = y.shape[0]
    c = np.concatenate([np.zeros((1, y.shape[1])), np.cumsum(y * y, axis=0)], axis=0)
    start = np.clip(np.arange(n) - n_window // 2, 0, n)
    stop = np.clip(np.arange(n) - n_window // 2 + n_window, 0, n)
    ms = (c[stop] - c[start]) / (stop - start)[:, None]
    return np.sqrt(np.maximum(ms, 0.0))


def _dominant_frequency_hz(y: np.ndarray, dt_s: float, band: tuple[float, float | None]
                           ) -> float:
    """Peak of the Hann-windowed, zero-padded spectrum of ``y`` inside ``band``."""
    y = y - y.mean()
    if not np.any(y):
        return math.nan
    n_fft = max(8192, 1 << int(math.ceil(math.log2(16 * len(y)))))
    spec = np.abs(np.fft.rfft(y * np.hanning(len(y)), n_fft))
    f = np.fft.rfftfreq(n_fft, dt_s)
    lo, hi = band
    m = f >= lo if hi is None else (f >= lo) & (f <= hi)
    if not m.any():
        return math.nan
    i = int(np.argmax(np.where(m, spec, -1.0)))
    return float(f[i])


# -- the detector -------------------------------------------------------------------
def detect_oscillation_many(position_m_2d, dt_s: float, *,
                            band_hz: tuple[float, float | None] = BAND_HZ,
                            window_s: float = WINDOW_S, sustained_s: float = SUSTAINED_S,
                            threshold_m: float = DISPLACEMENT_THRESHOLD_M
                            ) -> list[OscillationVerdict]:
    """:func:`detect_oscillation` on every column of a (n_samples, n_signals) array.

    The filtering and windowing run on all columns at once (batch recordings);
    column ``j`` of the answer equals ``detect_oscillation(position_m_2d[:, j], ...)``.

    Returns
    -------
    list of :class:`OscillationVerdict`, one per column.
    """
    dt_s = _positive("dt_s", dt_s)
    window_s = _positive("window_s", window_s)
    sustained_s = _positive("sustained_s", sustained_s)
    threshold_m = _positive("threshold_m", threshold_m)
    band = _band(band_hz, dt_s)
    n_window = _samples("window_s", window_s, dt_s, 4)
    n_sustained = _samples("sustained_s", sustained_s, dt_s, 2)
    x = _positions_2d(position_m_2d, max(n_window, n_sustained), dt_s, sustained_s, window_s)
    if x.shape[1] == 0:
        return []
    y = _band_limited(x, dt_s, band)
    rms = _moving_rms(y, n_window)  # (n_samples, n_signals)
    # min of the windowed RMS over every run of n_sustained samples, run start a:
    run_min = minimum_filter1d(rms, n_sustained, axis=0)[
        n_sustained // 2:n_sustained // 2 + rms.shape[0] - n_sustained + 1]
    level = run_min.max(axis=0)
    decisive = run_min.argmax(axis=0)
    peak = rms.max(axis=0)
    out = []
    for j in range(x.shape[1]):
        r, lev, a = rms[:, j], level[j], int(decisive[j])
        below = np.flatnonzero(r < lev)  # widen the decisive run to all of it at this level
        before, after = below[below < a], below[below >= a + n_sustained]
        a = int(before[-1]) + 1 if len(before) else 0
        b = int(after[0]) if len(after) else len(r)
        first = a + n_window // 2  # centres of the first and last whole windows in [a, b)
        last = b - n_window + n_window // 2
        if last < first:
            first, last = a, b - 1
        growth = r[last] / r[first] if r[first] > 0.0 else math.nan
        out.append(OscillationVerdict(
            stable=bool(lev <= threshold_m),
            sustained_rms_m=float(lev),
            peak_window_rms_m=float(peak[j]),
            dominant_frequency_hz=_dominant_frequency_hz(y[a:b, j], dt_s, band),
            growth_ratio=float(growth),
            threshold_m=threshold_m,
        ))
    return out


def detect_oscillation(position_m, dt_s: float, *,
                       band_hz: tuple[float, float | None] = BAND_HZ,
                       window_s: float = WINDOW_S, sustained_s: float = SUSTAINED_S,
                       threshold_m: float = DISPLACEMENT_THRESHOLD_M) -> OscillationVerdict:
    """Is there a sustained oscillation in the platform position? (module docstring)

    Parameters
    ----------
    position_m : 1-D array
        Platform position (m), e.g. the encoder, sampled every ``dt_s``.
    dt_s : float
        Sample period (s), e.g. the controller's 5 ms.
    band_hz : (float, float or None)
        Analysis band (Hz): the high-pass corner that removes voluntary motion,
        and an optional upper corner (None: high-pass only).
    window_s : float
        RMS window length (s), centred on each sample.
    sustained_s : float
        Unstable iff the windowed RMS stays above ``threshold_m`` this long (s).
    threshold_m : float
        Band-limited RMS displacement (m) that counts as oscillating.

    Returns
    -------
    OscillationVerdict

    Raises
    ------
    ValueError
        Naming the argument: a signal that is not 1-D, has a non-finite value
        or is shorter than the sustained span (or than one window); a
        non-positive period, window, span or threshold; a band not below the
        Nyquist frequency.
    """
    try:
        x = np.asarray(position_m, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("position_m: must be an array of numbers") from None
    if x.ndim != 1:
        raise ValueError(f"position_m: must be 1-D, got shape {x.shape} "
                         "(use detect_oscillation_many for (n_samples, n_signals))")
    return detect_oscillation_many(x[:, None], dt_s, band_hz=band_hz, window_s=window_s,
                                   sustained_s=sustained_s, threshold_m=threshold_m)[0]


def recording_stable(rec, axes: int | Iterable[int], skip_s: float = 0.0,
                     **kw) -> OscillationVerdict:
    """The worst verdict of :func:`detect_oscillation` over the encoder axes of a recording.

    Parameters
    ----------
    rec : :class:`palpsim.recording.Recording`
        With channel ``encoder_position_m`` of shape (n_samples, n_axes).
    axes : int or iterable of int
        Axes to check.
    skip_s : float
        Only the samples with time >= ``skip_s`` are analysed (``rec.window``).
    **kw
        Passed on to :func:`detect_oscillation` (band_hz, window_s, ...).

    Returns
    -------
    OscillationVerdict : an unstable axis's verdict if any (the one with the
    largest sustained RMS), else the stable axis with the largest sustained RMS.
    """
    skip_s = float(skip_s)
    if not math.isfinite(skip_s):
        raise ValueError(f"skip_s: must be finite, got {skip_s!r}")
    axes = [axes] if isinstance(axes, (int, np.integer)) else list(axes)
    if not axes:
        raise ValueError("axes: give at least one axis")
    on = rec.window(skip_s)
    p = np.asarray(on["encoder_position_m"])
    if p.ndim != 2:
        raise ValueError(f"rec: encoder_position_m must be (n_samples, n_axes), got shape "
                         f"{p.shape} (a batch? use rec.variant(j))")
    for a in axes:
        if not (isinstance(a, (int, np.integer)) and 0 <= a < p.shape[1]):
            raise ValueError(f"axes: {a!r} is not an axis of a {p.shape[1]}-axis recording")
    t = np.asarray(on.time_s, float)
    if len(t) < 2:
        raise ValueError(f"rec: fewer than 2 samples after skip_s = {skip_s:g} s")
    dt = np.diff(t)
    dt_s = float(dt[0])
    if not np.allclose(dt, dt_s, rtol=1e-6, atol=0.0):
        raise ValueError("rec: time_s is not uniformly sampled")
    verdicts = detect_oscillation_many(p[:, axes], dt_s, **kw)
    return max(verdicts, key=lambda v: (not v.stable, v.sustained_rms_m))

"""Identification of Eq. (1) and Eq. (2) from an open-loop recording.

Two tests give recordings it fits:

- a rig's own (or the simulated device's) run of
  :class:`palpsim.control.Excitation` through the real-time loop: a small
  logarithmic chirp around the valve null on one axis, a slow position hold,
  the platform free (no hand, no force sensor): ``identify(rec, axis,
  free_platform=True)``; :func:`make_excitation_recording` makes one on the
  simulated device;
- a hand holding and moving the platform through a force sensor
  (:func:`make_test_recording` on the high-fidelity simulator).

Both equations are linear in their parameters, so they are fitted by linear
regression on *filtered derivatives*: every signal is passed through the same
zero-phase low-pass L (``cutoff_hz``) and differentiated after filtering (both
exact, in the frequency domain, :class:`_Filter`); because L commutes with the
linear model, the filtered signals obey the same equations, and quantisation
and sensor noise are suppressed.

Notes
-----
Eq. (1): Tp fg' = -fg + Kp u - Kv v  ->  fg' = th0 fg + th1 u + th2 v + th3
    with Tp = -1/th0, Kp = th1 Tp, Kv = -th2 Tp (th3 absorbs the valve null);
    th1 = Kp/Tp (the high-frequency gain the DOB's nominal model needs) is
    reported with its own interval. The recorded command u_k is held by the
    D/A over [t_k, t_k + Ts) while fg and x are samples at t_k, so the filtered
    command goes through the zero-order-hold equivalent of Eq. (1) (and of the
    valve spool's second-order response, as Eq. (1) and the linearisation take
    u as the static spool input), :func:`_held_input_response`; without it Tp
    came out 2 % long on the reduced model at 5 ms (15 standard deviations).
    The measured force is a regressor with sensor noise, so the fit is by
    instrumental variables with fg simulated from u and v
    (:func:`_eq1_instrument`).
Eq. (2): fg + f_s = m a + b v + Fc sgn(v) + c  (f_s: the force sensor between
    finger and platform, zero for a free platform; Fc a Coulomb friction
    nuisance term with a smoothed sign, c absorbs sensor bias). m and b count
    as identified only when two other friction models agree within their
    interval (:func:`_fit_eq2`).
Intervals (95 %): the residual of a filtered-derivative fit is coloured (for
    Eq. (1) it is differentiated filtered noise, with a spectrum ~ w^2 |L|^2), so
    the OLS covariance is replaced by the frequency-domain sandwich (the
    regressors' spectra weighted by the residual's smoothed periodogram, see
    :func:`_ols`), and carried to (Tp, Kp, Kv) by the delta method. They cover
    noise, not model error: a test that leaves the linear range (a large chirp)
    is biased beyond them.
Identifiability: with a hand holding the platform still, v ~ fg'/k_h and Kv
    cannot be told from Tp (only Tp + Kv/k_h): the hand must move it. With the
    platform free, fg = m a + b v + friction is small and, below b/m, nearly
    proportional to v, so Eq. (1) fixes Kp/Tp and Kv/Tp well but their common
    scale (Tp) only through the small leak fg/Tp: Tp, Kp and Kv come out some
    ten times less precise than Kp/Tp.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..params import DeviceConfig, ParameterError

FORCE_CHANNELS = ("measured_force_n", "generation_force_n")
REQUIRED = ("valve_voltage_v", "encoder_position_m")
SENSOR = "force_sensor_n"
MIN_SAMPLES = 400
FRICTION_SMOOTHING_M_PER_S = 2e-3  # smooth sign(v) for the Coulomb regressor
FRICTION_STRIBECK_M_PER_S = 5e-3  # velocity scale of the alternative Stribeck regressor
DEFAULT_CUTOFF_HZ = 15.0
EQ1_NAMES = ("time_constant_s", "gain_n_per_v", "velocity_gain_n_s_per_m",
             "gain_rate_n_per_s_v")
Z95 = 1.959963984540054
COVARIANCE_SMOOTHING_HZ = 0.5
"""Half-width (Hz) of the moving average that smooths the residual's periodogram for the
covariance (at least 2 bins)."""
IDENTIFIED_REL_CI95 = 0.25
"""An estimate counts as identified when positive with a 95 % half-width below this
fraction of its value."""
EQ1_ITERATIONS = 10  # refits of Eq. (1): the held command's response and the instrument
MAX_INTERVAL_DEVIATION = 0.2
"""Sample intervals may differ from their median by this fraction (jitter), no more
(a missed slot or a stalled read is a gap the fit cannot bridge)."""


@dataclass(frozen=True)
class Estimate:
    """A value and its 95 % confidence half-width (same unit); ``identified`` is False
    when the test does not determine it (interval too wide, non-physical value)."""

    value: float
    ci95: float
    identified: bool = True

    def contains(self, x: float) -> bool:
        """Whether ``x`` lies in the 95 % interval."""
        return abs(x - self.value) <= self.ci95


@dataclass(frozen=True)
class Identified:
    """Eq. (1)-(2) parameters of one axis identified from a recording.

    An estimate carries ``identified = False`` when the test does not determine
    it; :func:`apply_identified` then leaves the configured value (and, for m
    and b, the compensation gains) alone, and ``notes`` say why. ``start_s`` is
    the time_s of the first sample fitted, ``time_channel`` the time base of the
    samples (device_time_s in a runtime recording).
    """

    time_constant_s: Estimate
    gain_n_per_v: Estimate
    velocity_gain_n_s_per_m: Estimate
    gain_rate_n_per_s_v: Estimate
    moving_mass_kg: Estimate
    viscous_damping_n_s_per_m: Estimate
    coulomb_friction_n: Estimate
    axis: int
    n_samples: int
    force_channel: str
    fit_r2_eq1: float
    fit_r2_eq2: float
    free_platform: bool = False
    sample_period_s: float = math.nan
    time_channel: str = "time_s"
    start_s: float = 0.0
    cutoff_hz: float = math.nan
    covariance_smoothing_bins: int = 0
    spool_natural_frequency_hz: float = 0.0
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["notes"] = list(self.notes)
        return d


# --------------------------------------------------------------- signal processing
class _Filter:
    """The zero-phase low-pass L of the fit, its derivatives and the held command's
    response, applied in the frequency domain on one padded grid.

    L has the magnitude of a 4th-order Butterworth run forwards and backwards,
    |L|^2 = 1 / (1 + (f / f_c)^8), zero phase; derivatives are exact (jw)^k, so
    the filtered signals and their derivatives are those of one continuous
    signal, up to aliasing, at any cutoff below Nyquist. Each signal is extended
    at both ends by its odd reflection (value and slope continuous) over ``pad``
    samples, tapered to zero over the outer half, so the transform sees no step;
    what is left of the ends is dropped by ``skip_s``.
    """

    def __init__(self, n: int, ts: float, cutoff_hz: float, pad: int) -> None:
        from scipy.fft import next_fast_len, rfftfreq

        self.n, self.ts, self.pad = n, ts, pad
        self.m = next_fast_len(n + 2 * pad)
        self.w = 2.0 * np.pi * rfftfreq(self.m, ts)
        self.lowpass = 1.0 / (1.0 + (self.w / (2.0 * np.pi * cutoff_hz)) ** 8)
        half = pad // 2
        self._taper = np.ones(pad)
        self._taper[:half] = 0.5 - 0.5 * np.cos(np.pi * np.arange(half) / max(half, 1))

    def transform(self, y: np.ndarray) -> tuple[np.ndarray, float]:
        """The padded signal's transform and the mean taken out (for :meth:`out`)."""
        from scipy.fft import rfft

        p = self.pad
        y = np.asarray(y, dtype=float)
        mean = float(np.mean(y))
        left = (2.0 * y[0] - y[p:0:-1] - mean) * self._taper
        right = ((2.0 * y[-1] - y[-2:-p - 2:-1] - mean) * self._taper[::-1])
        return rfft(np.concatenate([left, y - mean, right]), self.m), mean

    def out(self, spec, order: int = 0, response: np.ndarray | None = None) -> np.ndarray:
        """The filtered signal (``order`` = 0) or its ``order``-th derivative, optionally
        through ``response`` (a function of ``self.w``)."""
        from scipy.fft import irfft

        y, mean = spec
        h = self.lowpass * (1j * self.w) ** order
        if response is not None:
            h = h * response
        out = irfft(y * h, self.m)[self.pad:self.pad + self.n]
        return out + mean if order == 0 else out


def _held_input_response(w: np.ndarray, ts: float, tp_s: float | None, spool_hz: float,
                         spool_zeta: float) -> np.ndarray:
    """C(w) = (1 + jw Tp) G_d(e^(jw Ts)), G_d the zero-order-hold equivalent of
    S(s) / (1 + s Tp) (S the spool, 1 without one).

    The force is a sample of the continuous response to the *held* command, so the
    sampled force obeys the sampled Eq. (1) exactly when the filtered command is
    passed through C: to first order the hold's half-period delay (and the spool's
    lag 2 zeta / wn), plus the images of the held command aliased back by sampling
    (|C| / |e^(-jw Ts/2) sinc(w Ts/2)| - 1 ~ (w Ts)^2 / 12 where w Tp >> 1: 1.2 % at
    12 Hz and 5 ms, which would bias Tp and Kp). C depends on Tp only weakly;
    ``tp_s = None`` gives the hold and the spool without the aliasing (a first guess).
    """
    from scipy.linalg import expm

    z = np.exp(1j * w * ts)
    if tp_s is None:
        h = np.exp(-0.5j * w * ts) * np.sinc(w * ts / (2.0 * np.pi))
        if spool_hz > 0.0:
            wn = 2.0 * math.pi * spool_hz
            h = h * wn * wn / (wn * wn - w * w + 2j * spool_zeta * wn * w)
        return h
    if spool_hz <= 0.0:
        a = math.exp(-ts / tp_s)
        return (1.0 + 1j * w * tp_s) * (1.0 - a) / (z - a)
    wn = 2.0 * math.pi * spool_hz
    # states [fg/Kp, s, s']: Tp fg' = -fg + Kp s;  s'' = wn^2 (u - s) - 2 zeta wn s'
    a_c = np.array([[-1.0 / tp_s, 1.0 / tp_s, 0.0], [0.0, 0.0, 1.0],
                    [0.0, -wn * wn, -2.0 * spool_zeta * wn]])
    b_c = np.array([0.0, 0.0, wn * wn])
    big = np.zeros((4, 4))
    big[:3, :3], big[:3, 3] = a_c * ts, b_c * ts
    e = expm(big)
    ad, bd = e[:3, :3], e[:3, 3]
    # G_d(z) = c (zI - Ad)^-1 bd with c = [1, 0, 0], for every z at once
    m = z[:, None, None] * np.eye(3) - ad
    g = np.linalg.solve(m, np.broadcast_to(bd, (len(z), 3))[..., None])[:, 0, 0]
    return (1.0 + 1j * w * tp_s) * g


def _residual_spectrum(r: np.ndarray, half_bins: int) -> np.ndarray:
    """Periodogram of ``r`` (one-sided bins of ``rfft``) smoothed by a moving average
    of 2 half_bins + 1 bins (Daniell), mirrored at both ends."""
    e = np.fft.rfft(r)
    per = (e.real ** 2 + e.imag ** 2) / len(r)
    b = max(1, min(half_bins, len(per) - 2))
    padded = np.concatenate([per[1:b + 1][::-1], per, per[-b - 1:-1][::-1]])
    return np.convolve(padded, np.full(2 * b + 1, 1.0 / (2 * b + 1)), mode="valid")


def _ols(x: np.ndarray, y: np.ndarray, half_bins: int, what: str,
         z: np.ndarray | None = None):
    """Least squares (or, with instruments ``z``, instrumental variables) with the
    frequency-domain sandwich covariance.

    Returns (theta, cov, R^2). Columns are scaled to unit norm for the solve.

    Notes
    -----
    theta = (Z'X)^-1 Z'y, Z = X for least squares. For a residual e that is
    stationary and independent of the instruments,
    Var(Z'e) = (1/n) sum_k conj(Z_k) Z_k^T S_e(w_k) (circular approximation),
    Z_k the DFT of the instruments and S_e the residual's spectrum, here the
    fitted residual's periodogram smoothed over 2 half_bins + 1 bins. The
    regressors' own spectra (chirp lines, the hand) enter exactly; only S_e is
    smoothed, and it is smooth: filtered sensor noise, for Eq. (1)
    differentiated (~ w^2 |L|^2, zero at DC). Newey-West (Bartlett) cannot
    follow that zero: its down-weighted lags break the cancellation of the
    residual's negative autocovariances; on the reduced model it came out
    1.6-2.5x too wide (coverage 100 % for a nominal 95 %), and the truncated
    kernel, right on average, was so noisy that it covered 80 %.
    """
    scale = np.linalg.norm(x, axis=0)
    if not np.all(scale > 0):
        raise ParameterError(f"recording: no usable excitation for {what} (a regressor is "
                             "zero throughout)")
    xs = x / scale
    cond = np.linalg.cond(xs)
    if not np.isfinite(cond) or cond > 1e8:
        raise ParameterError(f"recording: no usable excitation for {what} (regressors are "
                             f"collinear, condition number {cond:.3g})")
    if z is None:
        zs = xs
    else:
        zscale = np.linalg.norm(z, axis=0)
        zs = z / np.where(zscale > 0, zscale, 1.0)
    zx = zs.T @ xs
    ths = np.linalg.solve(zx, zs.T @ y)
    r = y - xs @ ths
    n, k = xs.shape
    s_e = _residual_spectrum(r, half_bins)
    zf = np.fft.rfft(zs, axis=0)
    w = np.full(len(s_e), 2.0)  # a one-sided bin stands for +-w ...
    w[0] = 1.0  # ... except DC
    if n % 2 == 0:
        w[-1] = 1.0  # ... and Nyquist
    meat = np.real((zf.conj().T * (w * s_e)) @ zf) / n
    inv = np.linalg.inv(zx)
    cov = inv @ meat @ inv.T * (n / max(n - k, 1))
    r2 = 1.0 - float(r @ r) / float(((y - y.mean()) ** 2).sum())
    return ths / scale, cov / np.outer(scale, scale), r2


# ------------------------------------------------------------------- the recording
def _sample_times(rec) -> tuple[np.ndarray, str]:
    """The samples' times: the device's time stamps when the recording has them (a
    runtime recording: when the sensors were read), else ``time_s``."""
    t = np.asarray(rec.time_s, dtype=float)
    if "device_time_s" in rec:
        td = np.asarray(rec["device_time_s"], dtype=float).reshape(-1)
        if len(td) == len(t) and np.all(np.isfinite(td)) and np.all(np.diff(td) > 0):
            return td, "device_time_s"
    return t, "time_s"


def _check_times(t: np.ndarray, name: str) -> float:
    dt = np.diff(t)
    if not (np.all(np.isfinite(dt)) and np.all(dt > 0)):
        raise ParameterError(f"recording: {name} must be increasing")
    med = float(np.median(dt))
    bad = np.abs(dt - med) > MAX_INTERVAL_DEVIATION * med
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ParameterError(
            f"recording: {int(bad.sum())} irregular sample interval(s) in {name} (first at "
            f"{t[i]:.4g} s: {dt[i]:.4g} s, median {med:.4g} s; missed slots?); "
            "identification needs uniform samples: cut the recording (start_s) or record "
            "again")
    return float(np.mean(dt))


def _column(rec, name: str, axis: int, n: int) -> np.ndarray:
    a = np.asarray(rec[name])
    if a.ndim != 2 or a.shape[0] != n:
        raise ParameterError(f"recording: channel {name} has shape {a.shape}, expected "
                             f"({n}, n_axes)")
    if not 0 <= axis < a.shape[1]:
        raise ParameterError(f"recording: axis {axis} not in channel {name} "
                             f"(n_axes = {a.shape[1]})")
    return a[:, axis].astype(float)


PRESSURES = ("head_pressure_pa", "rod_pressure_pa")


def _force_from_pressures(rec, axis: int, n: int) -> np.ndarray | None:
    """fg = p1 A1 - p2 A2 - p_atm A_rod of the recorded pressures, with the areas of the
    recording's configuration (:func:`palpsim.plant.hifi.piston_force_n`, the one
    formula), or None when the recording lacks either."""
    meta = getattr(rec, "meta", {}) or {}
    if not (all(p in rec for p in PRESSURES) and meta.get("config_toml")):
        return None
    from ..params import loads_config
    from ..plant.hifi import piston_force_n

    cfg = loads_config(str(meta["config_toml"]), "recording config_toml")
    cy = cfg.cylinder
    p1, p2 = (_column(rec, p, axis, n) for p in PRESSURES)
    return np.asarray(piston_force_n(p1, p2, cy.head_area_m2, cy.annulus_area_m2,
                                     cfg.pneumatic.atmospheric_pressure_pa, cy.rod_area_m2),
                      dtype=float)


def _signals(rec, axis: int, free_platform: bool, start_s: float):
    """(time base name, sample times, time_s of the first sample, {channel: samples of
    ``axis``}, force channel), cut to time_s >= start_s, every channel checked."""
    need = [c for c in REQUIRED if c not in rec]
    force = next((c for c in FORCE_CHANNELS if c in rec), None)
    if force is None and not (all(p in rec for p in PRESSURES)
                              and (getattr(rec, "meta", {}) or {}).get("config_toml")):
        need.append(" or ".join(FORCE_CHANNELS) + " (or both pressures and config_toml)")
    if not free_platform and SENSOR not in rec:
        need.append(f"{SENSOR} (or free_platform=True for a test without a hand)")
    if need:
        raise ParameterError(f"recording: missing channel(s) {', '.join(need)}; have "
                             f"{', '.join(sorted(rec.channels)) or 'none'}")
    t_all, tname = _sample_times(rec)
    n_all = len(t_all)
    time_s = np.asarray(rec.time_s, dtype=float)
    keep = time_s >= start_s
    names = [*REQUIRED] + ([force] if force else []) + ([] if free_platform else [SENSOR])
    cols = {c: _column(rec, c, axis, n_all)[keep] for c in names}
    if force is None:
        force = "head_pressure_pa, rod_pressure_pa"
        cols[force] = _force_from_pressures(rec, axis, n_all)[keep]
    t = t_all[keep]
    n = len(t)
    if n < MIN_SAMPLES:
        raise ParameterError(f"recording: too few samples ({n}"
                             f"{f' after start_s = {start_s:g} s' if start_s > -np.inf else ''}"
                             f"); need at least {MIN_SAMPLES} (a chirp test of a few seconds "
                             "at the controller rate)")
    for c, a in cols.items():
        bad = ~np.isfinite(a)
        if c == SENSOR and bad.all():
            raise ParameterError(f"recording: {SENSOR} axis {axis} is NaN throughout (no "
                                 "force sensor fitted); for a test with the platform free "
                                 "(no hand on it) say so: free_platform=True "
                                 "(palpsim identify --free-platform)")
        if bad.any():
            raise ParameterError(f"recording: channel {c} axis {axis} has {int(bad.sum())} "
                                 "NaN/inf samples")
    return tname, t, float(time_s[keep][0]), cols, force


def identify(rec, axis: int = 0, cutoff_hz: float | None = None, skip_s: float = 0.2, *,
             free_platform: bool = False, start_s: float | None = None,
             spool_natural_frequency_hz: float | None = None,
             spool_damping_ratio: float | None = None) -> Identified:
    """Fit Tp, Kp, Kv (Eq. 1) and m, b (Eq. 2) of one axis with 95 % intervals.

    Parameters
    ----------
    rec : :class:`palpsim.recording.Recording` (or anything with ``time_s``,
        ``channels``, ``meta``, ``__getitem__`` and ``__contains__``) with the
        channels valve_voltage_v (V), encoder_position_m (m), the generation
        force (measured_force_n, or head_pressure_pa and rod_pressure_pa with a
        ``config_toml``, or the simulator's generation_force_n) and, unless
        ``free_platform``, force_sensor_n (N). A runtime recording (``palpsim
        run --record``, :func:`make_excitation_recording`) is sampled at its
        device_time_s.
    axis : the axis to identify
    cutoff_hz : corner of the zero-phase low-pass applied before differentiating
        (Hz); default 1.25 x the recording's ``excitation_stop_frequency_hz``
        (an :class:`Excitation` test), else 15 Hz
    skip_s : samples at each end dropped after filtering (filter transients) (s)
    free_platform : the platform was free (no hand, no finger): the load in Eq. (2)
        is zero and force_sensor_n is not read (it is NaN on a rig without one).
        Declared, never guessed: a sensor that reads NaN does not say that
        nobody touched the platform.
    start_s : fit the samples with time_s >= start_s (s); default the recording's
        ``excitation_start_s`` attribute (the end of :class:`Excitation`'s capture
        phase), else all
    spool_natural_frequency_hz, spool_damping_ratio : the valve spool's
        second-order response (Hz, 1) between the command and the spool; 0 Hz
        takes the command as the spool input (Eq. 1 as written); default the
        valve of the recording's own configuration (``config_toml``), else 0. The
        spool's lag (2 zeta / wn, 2.2 ms at 100 Hz) would otherwise add to Tp.

    Returns
    -------
    Identified
        Each estimate flagged ``identified = False`` when not positive with a 95 %
        interval narrower than +-``IDENTIFIED_REL_CI95`` of the value, m and b
        also when another friction model moves them by more than their interval
        (:func:`_fit_eq2`); :func:`apply_identified` leaves those as configured.
    """
    meta = getattr(rec, "meta", {}) or {}
    if start_s is None:
        start_s = float(meta.get("excitation_start_s", -np.inf))
    tname, t, t0, cols, force = _signals(rec, axis, free_platform, start_s)
    ts = _check_times(t, tname)
    if cutoff_hz is None:
        f1 = meta.get("excitation_stop_frequency_hz")
        cutoff_hz = min(1.25 * float(f1), 0.39 / ts) if f1 else DEFAULT_CUTOFF_HZ
    if not 0 < cutoff_hz < 0.4 / ts:
        raise ParameterError(f"cutoff_hz: must be in (0, {0.4 / ts:g}) Hz, got {cutoff_hz!r}")
    spool = _spool(meta, spool_natural_frequency_hz, spool_damping_ratio)
    fit = _fit_equations(ts, cols, force, None if free_platform else SENSOR, cutoff_hz,
                         skip_s, spool)
    return Identified(**fit, axis=axis, force_channel=force,
                      free_platform=bool(free_platform), sample_period_s=ts, time_channel=tname,
                      start_s=t0, cutoff_hz=float(cutoff_hz),
                      spool_natural_frequency_hz=spool[0])


def _fit_equations(ts, cols, force, sensor, cutoff_hz, skip_s, spool) -> dict:
    """Filter the signals and fit Eq. (1) and Eq. (2): the fields of :class:`Identified`
    that the fit gives (estimates, R^2, samples, smoothing, notes)."""
    volt, x, fg = cols["valve_voltage_v"], cols["encoder_position_m"], cols[force]
    _check_excitation(volt, x)
    n = len(fg)
    k = int(round(skip_s / ts))
    sl = slice(k, n - k)
    if sl.stop - sl.start < MIN_SAMPLES:
        raise ParameterError(f"skip_s: {skip_s!r} leaves {sl.stop - sl.start} samples, "
                             f"need {MIN_SAMPLES}")
    pad = min(n - 2, int(round(max(0.5, 10.0 / cutoff_hz) / ts)))
    flt = _Filter(n, ts, cutoff_hz, pad)
    sp_fg, sp_x, sp_u = flt.transform(fg), flt.transform(x), flt.transform(volt)
    fgf, dfg = flt.out(sp_fg), flt.out(sp_fg, 1)
    v, a = flt.out(sp_x, 1), flt.out(sp_x, 2)
    load = fgf if sensor is None else fgf + flt.out(flt.transform(cols[sensor]))
    bins = max(2, int(round(COVARIANCE_SMOOTHING_HZ * (sl.stop - sl.start) * ts)))
    # the held command's response depends (weakly) on Tp: fit, update, refit; and the
    # force's sensor noise is taken out by instrumental variables: least squares first,
    # then the instrument simulated from the last estimate, refitted
    tp = theta = None
    for _ in range(EQ1_ITERATIONS):
        uf = flt.out(sp_u, response=_held_input_response(flt.w, ts, tp, *spool))
        inst = None if theta is None else _eq1_instrument(uf, v, theta, ts, fgf[0])
        e1, r2a, theta = _fit_eq1(fgf, dfg, uf, v, sl, bins, inst)
        done = inst is not None and tp is not None and abs(e1[0].value - tp) < 1e-6 * tp
        tp = e1[0].value
        if done:
            break
    notes = [f"{name} not identified by this test: {e.value:.4g} +- {e.ci95:.2g} "
             f"(interval wider than +-{IDENTIFIED_REL_CI95:.0%})"
             for name, e in zip(EQ1_NAMES, e1) if not e.identified]
    # a wider-band velocity for the friction regressor filtered after its nonlinearity
    wide = _Filter(n, ts, min(3.0 * cutoff_hz, 0.45 / ts), pad)
    e2, r2b, notes2 = _fit_eq2(load, v, a, flt, wide.out(wide.transform(x), 1), sl, bins)
    names = (*EQ1_NAMES, "moving_mass_kg", "viscous_damping_n_s_per_m", "coulomb_friction_n")
    return {**dict(zip(names, (*e1, *e2))), "n_samples": int(sl.stop - sl.start),
            "fit_r2_eq1": float(r2a), "fit_r2_eq2": float(r2b),
            "covariance_smoothing_bins": bins, "notes": tuple(notes + notes2)}


def _spool(meta, hz: float | None, zeta: float | None) -> tuple[float, float]:
    """The spool model: as given, else the recording's configured valve, else none."""
    if hz is None or zeta is None:
        valve = None
        if meta.get("config_toml"):
            from ..params import loads_config

            try:
                valve = loads_config(str(meta["config_toml"]), "recording config_toml").valve
            except ParameterError:
                valve = None
        hz = (valve.spool_natural_frequency_hz if valve is not None else 0.0) \
            if hz is None else hz
        zeta = (valve.spool_damping_ratio if valve is not None else 0.7) \
            if zeta is None else zeta
    if not (isinstance(hz, (int, float)) and math.isfinite(hz) and hz >= 0
            and isinstance(zeta, (int, float)) and math.isfinite(zeta) and zeta > 0):
        raise ParameterError("spool: natural frequency must be >= 0 Hz and damping ratio > 0,"
                             f" got {hz!r}, {zeta!r}")
    return float(hz), float(zeta)


def _check_excitation(volt: np.ndarray, x: np.ndarray) -> None:
    """Refuse a recording whose valve or platform was not excited."""
    if np.std(volt) < 1e-5:
        raise ParameterError("recording: no excitation (valve_voltage_v is constant); "
                             "record an open-loop chirp (palpsim.control.Excitation), e.g. "
                             "palpsim identify --make-test-recording FILE")
    if np.std(x) < 1e-6:
        raise ParameterError("recording: no excitation of the mechanics (encoder_position_m "
                             "is constant); Eq. (2) needs the platform to move")


def _estimate(value: float, var: float) -> Estimate:
    """The value with its 95 % half-width, identified when positive and that precise."""
    ci = float(Z95 * math.sqrt(max(var, 0.0)))
    return Estimate(float(value), ci, bool(value > 0 and ci < IDENTIFIED_REL_CI95 * value))


def _fit_eq1(fgf, dfg, uf, v, sl, bins, instrument=None):
    """Tp dfg/dt = -fg + Kp u - Kv v (Eq. 1) by least squares, or with ``instrument``
    (a noise-free stand-in for fg, :func:`_eq1_instrument`) by instrumental variables;
    intervals by the delta method from the regression's (th0, th1, th2) to (Tp, Kp,
    Kv); th1 = Kp / Tp is returned too (its interval straight from the regression).

    Returns ([Tp, Kp, Kv, Kp/Tp] estimates, R^2, theta).
    """
    one = np.ones(len(fgf))[sl]
    x = np.column_stack([fgf[sl], uf[sl], v[sl], one])
    z = None if instrument is None else np.column_stack([instrument[sl], uf[sl], v[sl], one])
    th, cov, r2 = _ols(x, dfg[sl], bins, "Eq. (1)", z)
    tp = -1.0 / th[0]
    kp = th[1] * tp
    kv = -th[2] * tp
    if not (tp > 0 and math.isfinite(tp)):
        raise ParameterError(f"recording: Eq. (1) fit gives a non-physical Tp = {tp:.3g} s "
                             "(too little excitation or the loop was closed)")
    jac = np.array([[1 / th[0] ** 2, 0, 0],
                    [th[1] / th[0] ** 2, -1 / th[0], 0],
                    [-th[2] / th[0] ** 2, 0, 1 / th[0]]])
    c1 = jac @ cov[:3, :3] @ jac.T
    out = [_estimate(val, var) for val, var in zip((tp, kp, kv), np.diag(c1))]
    out.append(_estimate(th[1], cov[1, 1]))
    return out, r2, th


def _eq1_instrument(uf, v, theta, ts, fg0) -> np.ndarray:
    """fg simulated by Eq. (1) with the parameters ``theta`` from the (filtered) command
    and velocity, starting at ``fg0``: correlated with the measured force, but not with
    its sensor noise.

    The measured force is a regressor of Eq. (1), and its noise biases least squares
    towards a longer Tp (errors in variables): a free platform's force is small and
    mostly explained by u and v, so the small rest that fixes 1/Tp is noisy (+4 % on
    the reduced model at 5 ms, +20 % with twice the noise). The simulated force has
    no sensor noise, so instrumental variables do not have that bias.
    """
    from scipy.signal import lfilter

    tp = -1.0 / theta[0]
    a = math.exp(-ts / tp)
    drive = tp * (theta[1] * uf + theta[2] * v + theta[3])  # Kp u - Kv v + Tp th3
    out, _ = lfilter([0.0, 1.0 - a], [1.0, -a], drive, zi=[a * fg0])
    out[0] = fg0
    return out


def _smooth_sign(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(v * v + FRICTION_SMOOTHING_M_PER_S ** 2)


def _fit_eq2(load, v, a, flt, v_wide, sl, bins) -> tuple[list[Estimate], float, list[str]]:
    """fg + f_sensor = m a + b v + Fc sgn(v) + c (Eq. 2, the finger's force measured, or
    zero for a free platform) by least squares, and its friction-model check.

    The friction's shape is not known, and where friction is as large as b v (slow
    motion, a free platform) the choice moves m and b by more than the noise
    interval. So two other friction models are fitted as well: a Stribeck term
    sgn(v) / (1 + v^2 / v_s^2) added, and the sign taken of a wider-band velocity
    and filtered after the nonlinearity (L[sgn(v)] rather than sgn(L v)). m or b
    whose value moves by more than its 95 % interval between them is not
    identified by the test.
    """
    one = np.ones(len(v))[sl]
    sgn = _smooth_sign(v)
    base = [a[sl], v[sl]]
    th, cov, r2 = _ols(np.column_stack(base + [sgn[sl], one]), load[sl], bins, "Eq. (2)")
    out = [_estimate(th[i], cov[i, i]) for i in range(3)]
    alternatives = (
        ("Coulomb + Stribeck", [sgn[sl], (sgn / (1.0 + (v / FRICTION_STRIBECK_M_PER_S) ** 2))[sl]]),
        ("Coulomb of the wide-band velocity", [flt.out(flt.transform(_smooth_sign(v_wide)))[sl]]))
    notes = []
    for i, name in enumerate(("moving_mass_kg", "viscous_damping_n_s_per_m")):
        e = out[i]
        if not e.identified:
            why = "not positive" if e.value <= 0 else \
                f"interval wider than +-{IDENTIFIED_REL_CI95:.0%}"
            notes.append(f"{name} not identified by this test: {e.value:.4g} +- {e.ci95:.2g} "
                         f"({why}); the configured value is kept")
    for label, cols in alternatives:
        tha, cova, _ = _ols(np.column_stack(base + cols + [one]), load[sl], bins, "Eq. (2)")
        for i, name in enumerate(("moving_mass_kg", "viscous_damping_n_s_per_m")):
            e = out[i]
            ci_alt = Z95 * math.sqrt(max(cova[i, i], 0.0))
            if e.identified and abs(tha[i] - e.value) > max(e.ci95, ci_alt):
                out[i] = Estimate(e.value, e.ci95, False)
                notes.append(f"{name} not identified by this test: it depends on the friction "
                             f"model more than its interval ({e.value:.4g} +- {e.ci95:.2g} "
                             f"with Coulomb friction, {tha[i]:.4g} with {label}); the "
                             "configured value is kept")
    return out, r2, notes


# ----------------------------------------------------------------- configuration
def apply_identified(cfg: DeviceConfig, ident: Identified,
                     update_compensation: bool = True) -> DeviceConfig:
    """A configuration using the identified values (only those ``identified``).

    controller.nominal_gain_n_per_v = Tpn Kp / Tp keeps the nominal model's
    high-frequency gain equal to the plant's (Tpn is a design choice and stays);
    mechanics.moving_mass_kg and viscous_damping_n_s_per_m take m and b; with
    ``update_compensation`` m_hat and b_hat take the identified m and b as in
    the paper. A value the test did not identify stays as configured.
    """
    changes = {}
    if ident.moving_mass_kg.identified:
        changes["moving_mass_kg"] = ident.moving_mass_kg.value
    if ident.viscous_damping_n_s_per_m.identified:
        changes["viscous_damping_n_s_per_m"] = ident.viscous_damping_n_s_per_m.value
    me = cfg.mechanics.replace(**changes)
    c = cfg.controller
    kw = {}
    if ident.gain_rate_n_per_s_v.identified:
        kw["nominal_gain_n_per_v"] = c.nominal_time_constant_s * ident.gain_rate_n_per_s_v.value
    if update_compensation:
        if ident.moving_mass_kg.identified:
            kw["mass_compensation_kg"] = me.moving_mass_kg
        if ident.viscous_damping_n_s_per_m.identified:
            kw["damping_compensation_n_s_per_m"] = me.viscous_damping_n_s_per_m
    return cfg.replace(mechanics=me, controller=c.replace(**kw))


def applied_keys(ident: Identified, update_compensation: bool = True) -> list[str]:
    """The configuration keys :func:`apply_identified` sets from ``ident``."""
    out = []
    if ident.gain_rate_n_per_s_v.identified:
        out.append("controller.nominal_gain_n_per_v (= Tpn Kp/Tp)")
    for est, key, comp in ((ident.moving_mass_kg, "moving_mass_kg", "mass_compensation_kg"),
                           (ident.viscous_damping_n_s_per_m, "viscous_damping_n_s_per_m",
                            "damping_compensation_n_s_per_m")):
        if est.identified:
            out.append(f"mechanics.{key}")
            if update_compensation:
                out.append(f"controller.{comp}")
    return out


ESTIMATES = (("time_constant_s", "s"), ("gain_n_per_v", "N/V"),
             ("velocity_gain_n_s_per_m", "N s/m"), ("gain_rate_n_per_s_v", "N/(V s)"),
             ("moving_mass_kg", "kg"), ("viscous_damping_n_s_per_m", "N s/m"),
             ("coulomb_friction_n", "N"))
APPLIED = ("gain_rate_n_per_s_v", "moving_mass_kg", "viscous_damping_n_s_per_m")


def estimate_lines(ident: Identified) -> list[str]:
    """One line per estimate: value, 95 % interval and, for what the configuration would
    take, whether the test identified it."""
    out = []
    for name, unit in ESTIMATES:
        e = getattr(ident, name)
        tail = "" if e.identified or name not in APPLIED else \
            "  NOT IDENTIFIED: the configured value is kept"
        out.append(f"{name:28s} {e.value:10.4g} +- {e.ci95:.2g} {unit} (95 %){tail}")
    return out


def identified_toml(cfg: DeviceConfig, ident: Identified, source: str = "") -> str:
    """A configuration TOML (loadable by ``load_config``) with the identified values
    applied, headed by comments listing every estimate, its 95 % interval, what was not
    identified and why, and what was applied."""
    from ..params import dumps_config

    test = "free platform" if ident.free_platform else "platform loaded through the force sensor"
    lines = [f"# identified by palpsim identify{' from ' + source if source else ''}"
             f" (axis {ident.axis}, {ident.n_samples} samples at {ident.sample_period_s:g} s"
             f" from t = {ident.start_s:g} s, force from {ident.force_channel}, {test})",
             "# Eq. (1): Tp dfg/dt = -fg + Kp u - Kv v;  Eq. (2): fg + f_l = m a + b v",
             f"# filter {ident.cutoff_hz:g} Hz, spool model "
             f"{ident.spool_natural_frequency_hz:g} Hz (0: none); 95 % intervals from the "
             "frequency-domain sandwich covariance"]
    lines += ["# " + s for s in estimate_lines(ident)]
    lines.append(f"# fit R^2: Eq. (1) {ident.fit_r2_eq1:.4f}, Eq. (2) {ident.fit_r2_eq2:.4f}")
    lines += ["# " + s for s in ident.notes]
    keys = applied_keys(ident)
    lines.append("# applied: " + (", ".join(keys) if keys else "nothing (the configuration "
                                  "is the base one)"))
    return "\n".join(lines) + "\n" + dumps_config(apply_identified(cfg, ident))


# ------------------------------------------------------------- test recordings
def chirp_voltage(t: np.ndarray, null_v: float, amplitude_v: float = 0.006,
                  f0_hz: float = 0.3, f1_hz: float = 12.0) -> np.ndarray:
    """Logarithmic chirp from f0 to f1 over the span of ``t`` around the valve null (V)
    (the sweep of :class:`palpsim.control.Excitation`, one way)."""
    from ..control.excitation import log_sweep_phase_rad

    dur = max(float(t[-1] - t[0]), 1e-9)
    return null_v + amplitude_v * np.sin(log_sweep_phase_rad(t - t[0], f0_hz, f1_hz, dur))


def _elastic_grip():
    """Sinusoid's gripping hand with its stiffness and no damping (see make_test_recording)."""
    from dataclasses import dataclass as _dc

    from ..operator import Sinusoid

    @_dc(frozen=True)
    class ElasticGrip(Sinusoid):
        def impedance(self, op, n_axes):
            return np.full(n_axes, op.grip_stiffness_n_per_m), np.zeros(n_axes)

    return ElasticGrip


HAND_STEP_S = 1e-3
"""The test hand's intent is resolved on ticks of at most this (s), see make_test_recording."""


def make_test_recording(cfg: DeviceConfig, duration_s: float = 12.0,
                        amplitude_v: float = 0.006, seed: int | None = None,
                        path: str | Path | None = None, hand_amplitude_m: float = 0.003,
                        hand_frequency_hz: float = 1.7):
    """An open-loop chirp test on the high-fidelity simulator, platform held by a hand.

    The voltage is a logarithmic chirp of ``amplitude_v`` (V) around the linearised
    valve null, held by the D/A over each control period, while the gripping hand
    moves the platform sinusoidally (``hand_amplitude_m`` m at ``hand_frequency_hz``
    Hz) to excite Kv and Eq. (2); returns the Recording, sampled at the control
    period, with ``cfg`` as its configuration (and writes it when ``path`` is given).

    Notes
    -----
    The simulator holds a hand's intended position linear over each of its ticks,
    which no real hand does, and two sampling artefacts of that bias the mass seen
    through force_sensor_n: a damped hand's force steps by b_h dv_int at every tick
    and is sampled just after the step (+ b_h Ts/2 m/(m + m_h): 0.04 kg at 5 ms with
    the grip's 30 N s/m, the 0.16 kg for 0.12 kg once reported), and the chord
    between ticks pulls the platform by k_h x_int'' Ts^2/12 on average while the
    sensor samples it where chord and path meet (- k_h Ts^2/12: 0.006 kg at 5 ms).
    So the test hand is elastic (the grip's stiffness, no damping) and is resolved
    on ticks of ``HAND_STEP_S`` (the valve command still held for the whole control
    period), which leaves k_h (1 ms)^2/12 = 0.0003 kg.
    """
    from ..params import dumps_config
    from ..plant.linearize import linearize
    from ..simulate.run import simulate

    ts = cfg.controller.control_period_s
    q = max(1, int(math.ceil(ts / HAND_STEP_S - 1e-9)))
    c = cfg.controller
    fine_ts = ts / q
    fine = cfg.replace(controller=c.replace(
        control_period_s=fine_ts,
        plant_step_s=fine_ts / max(1, int(round(fine_ts / c.plant_step_s)))))
    null_v = linearize(cfg).null_voltage_v
    hand = _elastic_grip()(amplitude_m=hand_amplitude_m, frequency_hz=hand_frequency_hz,
                           axis=0, center_m=(0.0,) * cfg.n_axes)
    t_end = float(duration_s)

    def held_chirp(t):  # the D/A holds each period's value
        tk = np.floor(np.asarray(t) / ts + 1e-6) * ts
        return chirp_voltage(np.concatenate([tk, [t_end]]), null_v, amplitude_v)[:-1]

    rec = simulate(fine, duration_s, hand, None, voltage_override=held_chirp, seed=seed,
                   settle_s=0.5, rec_stride=q)
    rec.meta["config_toml"] = dumps_config(cfg)
    rec.meta["identification_test"] = (
        f"open-loop chirp {amplitude_v:g} V around {null_v:.4f} V held over {ts:g} s, elastic "
        f"hand {hand_amplitude_m:g} m at {hand_frequency_hz:g} Hz resolved on {fine_ts:g} s")
    if path is not None:
        rec.save(path)
    return rec


class PacedSimClock:
    """Simulated time for the real-time loop that runs at most ``speedup`` x real time.

    Like :class:`palpsim.runtime.clock.SimClock` the loop meets every deadline
    (simulated time jumps to it: no late tick, the recorded data do not depend on
    the host), but it also sleeps so that simulated time runs no faster than
    ``speedup`` x the wall clock: the recorder's writer process then keeps up (a
    loop let loose on a busy host filled the recorder's ring).
    """

    __slots__ = ("_t_ns", "_speedup", "_wall0_ns")

    def __init__(self, speedup: float = 4.0) -> None:
        if not speedup > 0.0:
            raise ParameterError(f"speedup: must be > 0, got {speedup!r}")
        self._t_ns = 0
        self._speedup = float(speedup)
        self._wall0_ns: int | None = None

    def now_ns(self) -> int:
        return self._t_ns

    def sleep_until_ns(self, deadline_ns: int) -> None:
        import time

        if deadline_ns > self._t_ns:
            self._t_ns = deadline_ns
        wall = time.monotonic_ns()
        if self._wall0_ns is None:
            self._wall0_ns = wall - int(self._t_ns / self._speedup)
        ahead_ns = self._t_ns / self._speedup - (wall - self._wall0_ns)
        if ahead_ns > 1e6:
            time.sleep(ahead_ns / 1e9)


def make_excitation_recording(cfg: DeviceConfig, path: str | Path,
                              duration_s: float | None = None, *, excitation=None,
                              seed: int | None = None, simulated_clock: bool = True,
                              speedup: float = 4.0):
    """Run :class:`palpsim.control.Excitation` on the simulated device, free platform,
    through the real-time loop a rig uses, recording to ``path``; returns the Recording.

    The loop is :func:`palpsim.runtime.rtcheck.run_system` with the
    :class:`palpsim.device.safety.SafetySupervisor` of ``cfg``, exactly as on a
    rig; the device is :class:`palpsim.device.sim.SimDevice` with no finger on the
    platform (operator mass, stiffness and damping zero) and no force sensor.
    ``simulated_clock`` runs the loop on simulated time (:class:`PacedSimClock`, at
    most ``speedup`` x real time; deterministic, no late ticks on a busy host);
    False runs it in real time. ``duration_s`` defaults to the capture, the fade-in and
    one sweep. The file gets the excitation's attributes (``excitation_start_s``
    among them, which :func:`identify` starts from).
    """
    from ..control.excitation import Excitation
    from ..device.safety import SafetyLimits, SafetySupervisor
    from ..device.sim import SimDevice
    from ..params import free_platform as without_finger  # identify() has a flag of that name
    from ..recording import load_recording
    from ..runtime.rtcheck import run_system

    exc = Excitation(cfg) if excitation is None else excitation
    if abs(exc.period_s - cfg.controller.control_period_s) > 1e-12 or exc.n_axes != cfg.n_axes:
        raise ParameterError("excitation: built for another control period or axis count "
                             "than the configuration")
    duration = exc.duration_for_sweeps_s(1.0) if duration_s is None else duration_s
    dev = SimDevice(without_finger(cfg), seed=seed)
    sup = SafetySupervisor(dev, SafetyLimits.from_config(cfg))
    kw = {"clock": PacedSimClock(speedup), "max_lateness_s": None} if simulated_clock else {}
    summary = run_system(cfg, dev, exc, sup, duration, path, realtime=False, **kw)
    if summary["fault"]:
        raise ParameterError(f"excitation run ended early ({summary['stop_reason']}): "
                             f"{summary['fault']}")
    annotate_recording(path, {**exc.recording_attrs(),
                              "simulated_device": "SimDevice, free platform (no finger), "
                                                  "no force sensor"})
    return load_recording(path)


def annotate_recording(path: str | Path, attrs: dict) -> None:
    """Add file attributes (strings or numbers) to a closed recording, e.g. an
    :class:`Excitation`'s ``recording_attrs()`` after a rig's run."""
    import h5py

    with h5py.File(path, "a") as f:
        for k, v in attrs.items():
            f.attrs[k] = v if isinstance(v, (int, float, str)) else str(v)


def simulate_reduced_recording(plant, duration_s: float, period_s: float = 0.005,
                               amplitude_v: float = 0.006, force_noise_n: float = 0.02,
                               encoder_resolution_m: float = 1e-5,
                               sensor_noise_n: float = 0.01, seed: int = 0,
                               hand_amplitude_m: float = 0.003, hand_frequency_hz: float = 1.7):
    """Simulation of Eq. (1)-(2) + a holding hand with known parameters (ZOH-exact in the
    valve command, the moving hand resolved on 20 sub-steps per period).

    ``plant`` is a :class:`palpsim.analysis.models.PlantModel` (spool and
    accelerometer lag are ignored). Returns a Recording with the channels
    :func:`identify` reads; noise on the force channels and encoder quantisation
    (the encoder's zero drawn within one count), all from ``seed``.
    """
    from dataclasses import replace as dc_replace

    from ..recording import CHANNELS, Recording

    if plant.silicone_stiffness_n_per_m > 0.0:
        raise ParameterError("simulate_reduced_recording: the reduced Eq. (1)-(2) plant has a "
                             "rigid finger contact; the silicone breast model in series needs "
                             "the high-fidelity plant (palpsim.simulate.run)")
    p = dc_replace(plant, spool_natural_frequency_hz=0.0, accel_lag_s=0.0)
    a, b, _, _ = p.matrices()
    n = int(round(duration_s / period_s))
    t = np.arange(n) * period_s
    u = chirp_voltage(t, 0.0, amplitude_v)

    def hand(tt):
        return hand_amplitude_m * np.sin(2 * np.pi * hand_frequency_hz * tt)

    xi = hand(t)
    out = _reduced_states(p, period_s, t, u, hand)
    fg, x, v = out.T
    acc = a[2] @ out.T + b[2, 1] * xi  # dv/dt of the whole moving mass (platform + finger)
    # sensor between finger and platform: finger force minus the finger's own inertia
    fsens = p.finger_stiffness_n_per_m * (xi - x) - p.finger_damping_n_s_per_m * v \
        - p.finger_mass_kg * acc
    rng = np.random.default_rng(seed)
    # the encoder's zero lies anywhere within a count (homing), so each seed's
    # quantisation error differs as a rig's would
    off = rng.uniform(0.0, encoder_resolution_m)
    xq = np.floor((x + off) / encoder_resolution_m + 0.5) * encoder_resolution_m
    ch = {"valve_voltage_v": 5.0 + u,
          "measured_force_n": fg + force_noise_n * rng.standard_normal(n),
          "encoder_position_m": xq,
          "force_sensor_n": fsens + sensor_noise_n * rng.standard_normal(n),
          "generation_force_n": fg, "position_m": x, "velocity_m_per_s": v}
    return Recording(t, {k: c[:, None] for k, c in ch.items()},
                     {k: CHANNELS[k][0] for k in ch},
                     {"identification_test": "reduced model, known parameters"})


def _reduced_states(p, period_s, t, u, hand, substeps: int = 20) -> np.ndarray:
    """States [fg, x, v] of the linear plant ``p`` at the ticks ``t``: the valve command
    ``u`` held over each period (ZOH, exact), the hand ``hand(t)`` held over ``substeps``
    sub-steps of it (it moves smoothly), folded into one map per period,
    x[k+1] = A^S x[k] + sum_i A^(S-1-i) (b_u u[k] + b_h hand(t_k + (i + 1/2) h))."""
    from scipy.signal import cont2discrete

    a, b, c, d = p.matrices()
    ad, bd, *_ = cont2discrete((a, b, c, d), period_s / substeps, method="zoh")
    powers = [np.linalg.matrix_power(ad, substeps - 1 - i) for i in range(substeps)]
    a_per = ad @ powers[0]
    b_u = sum(powers) @ bd[:, 0]
    b_h = np.stack([pw @ bd[:, 1] for pw in powers])  # (substeps, n_states)
    mid = t[:, None] + (np.arange(substeps) + 0.5) * period_s / substeps
    force = u[:, None] * b_u + hand(mid) @ b_h
    xs = np.zeros(a.shape[0])
    out = np.zeros((len(t), 3))
    for k in range(len(t)):
        out[k] = xs[:3]
        xs = a_per @ xs + force[k]
    return out

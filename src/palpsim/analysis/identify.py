"""Identification of Eq. (1) and Eq. (2) from an open-loop recording.

Test: the valve voltage is driven open loop (``voltage_override``) with a
small chirp around the valve null while a hand holds the platform. Both
equations are linear in their parameters, so they are fitted by linear least
squares on *filtered derivatives*: every signal is passed through the same
zero-phase low-pass L (Butterworth, ``cutoff_hz``) and differentiated after
filtering; because L commutes with the linear model, the filtered signals obey
the same equations, and quantisation and sensor noise are suppressed.

Notes
-----
Eq. (1): Tp fg' = -fg + Kp u - Kv v  ->  fg' = th0 fg + th1 V + th2 v + th3
    with Tp = -1/th0, Kp = th1 Tp, Kv = -th2 Tp (th3 absorbs the valve null).
Eq. (2): fg + f_s = m a + b v + Fc sgn(v) + c  (f_s: the force sensor between
    finger and platform; Fc a Coulomb friction nuisance term with a smoothed
    sign, c absorbs sensor bias).
The hand moving the platform (``Sinusoid``) makes the velocity independent of
the force: with a still, stiffly held platform v ~ fg'/k_h and Kv cannot be
told from Tp (only Tp + Kv/k_h is identifiable).
Covariances are the OLS ones, inflated by the number of samples per
independent sample of the filtered residual (fs / (2 cutoff)), and carried to
(Tp, Kp, Kv) by the delta method; intervals are 95 % (1.96 sigma).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..params import DeviceConfig, ParameterError

FORCE_CHANNELS = ("measured_force_n", "generation_force_n")
REQUIRED = ("valve_voltage_v", "encoder_position_m", "force_sensor_n")
MIN_SAMPLES = 400
FRICTION_SMOOTHING_M_PER_S = 2e-3  # smooth sign(v) for the Coulomb regressor
Z95 = 1.96


@dataclass(frozen=True)
class Estimate:
    """A value and its 95 % confidence half-width (same unit)."""

    value: float
    ci95: float


@dataclass(frozen=True)
class Identified:
    """Eq. (1)-(2) parameters of one axis identified from a recording."""

    time_constant_s: Estimate
    gain_n_per_v: Estimate
    velocity_gain_n_s_per_m: Estimate
    moving_mass_kg: Estimate
    viscous_damping_n_s_per_m: Estimate
    coulomb_friction_n: Estimate
    axis: int
    n_samples: int
    force_channel: str
    fit_r2_eq1: float
    fit_r2_eq2: float

    def to_dict(self) -> dict:
        d = asdict(self)
        return d


def _butter_filtfilt(x: np.ndarray, cutoff_hz: float, fs_hz: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    sos = butter(4, cutoff_hz / (0.5 * fs_hz), output="sos")
    return sosfiltfilt(sos, x, axis=0)


def _check_recording(rec, axis: int) -> tuple[str, np.ndarray]:
    missing = [c for c in REQUIRED if c not in rec]
    force = next((c for c in FORCE_CHANNELS if c in rec), None)
    if force is None:
        missing.append(" or ".join(FORCE_CHANNELS))
    if missing:
        raise ParameterError(f"recording: missing channel(s) {', '.join(missing)}; have "
                             f"{', '.join(sorted(rec.channels)) or 'none'}")
    t = np.asarray(rec.time_s, dtype=float)
    n = len(t)
    if n < MIN_SAMPLES:
        raise ParameterError(f"recording: too few samples ({n}); need at least {MIN_SAMPLES}"
                             " (a chirp test of a few seconds at the controller rate)")
    for c in (*REQUIRED, force):
        a = np.asarray(rec[c])
        if a.ndim != 2 or a.shape[0] != n:
            raise ParameterError(f"recording: channel {c} has shape {a.shape}, expected "
                                 f"({n}, n_axes)")
        if not 0 <= axis < a.shape[1]:
            raise ParameterError(f"recording: axis {axis} not in channel {c} "
                                 f"(n_axes = {a.shape[1]})")
        bad = ~np.isfinite(a[:, axis])
        if bad.any():
            raise ParameterError(f"recording: channel {c} axis {axis} has {int(bad.sum())} "
                                 "NaN/inf samples")
    dt = np.diff(t)
    if not (np.all(dt > 0) and np.ptp(dt) < 1e-6 * dt.mean() + 1e-12):
        raise ParameterError("recording: time_s must be uniformly increasing")
    return force, t


def _ols(x: np.ndarray, y: np.ndarray, inflate: float, what: str):
    cond = np.linalg.cond(x / np.linalg.norm(x, axis=0))
    if not np.isfinite(cond) or cond > 1e8:
        raise ParameterError(f"recording: no usable excitation for {what} (regressors are "
                             f"collinear, condition number {cond:.3g})")
    theta, *_ = np.linalg.lstsq(x, y, rcond=None)
    r = y - x @ theta
    dof = max(len(y) - x.shape[1], 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.inv(x.T @ x) * inflate
    r2 = 1.0 - float(r @ r) / float(((y - y.mean()) ** 2).sum())
    return theta, cov, r2


def identify(rec, axis: int = 0, cutoff_hz: float = 15.0, skip_s: float = 0.2) -> Identified:
    """Fit Tp, Kp, Kv (Eq. 1) and m, b (Eq. 2) of one axis with 95 % intervals.

    Parameters
    ----------
    rec : :class:`palpsim.recording.Recording` (or anything with
        ``time_s``, ``channels``, ``__getitem__`` and ``__contains__``) with the
        channels valve_voltage_v (V), measured_force_n or generation_force_n (N),
        encoder_position_m (m) and force_sensor_n (N)
    axis : the axis to identify
    cutoff_hz : corner of the zero-phase low-pass applied before differentiating (Hz)
    skip_s : samples at each end dropped after filtering (filter transients) (s)
    """
    force, t = _check_recording(rec, axis)
    ts = float(np.mean(np.diff(t)))
    fs = 1.0 / ts
    if not 0 < cutoff_hz < 0.4 * fs:
        raise ParameterError(f"cutoff_hz: must be in (0, {0.4 * fs:g}) Hz, got {cutoff_hz!r}")
    volt, fg, x, fsens = _excited_signals(rec, axis, force)
    lf = lambda s: _butter_filtfilt(s, cutoff_hz, fs)  # noqa: E731
    fgf, vf, xf, sf = lf(fg), lf(volt), lf(x), lf(fsens)
    v = np.gradient(xf, ts)
    k = int(round(skip_s / ts))
    sl = slice(k, len(t) - k)
    inflate = max(1.0, fs / (2.0 * cutoff_hz))
    e1, r2a = _fit_eq1(fgf, vf, v, ts, sl, inflate)
    e2, r2b = _fit_eq2(fgf, sf, v, ts, sl, inflate)
    return Identified(*e1, *e2, axis=axis, n_samples=int(sl.stop - sl.start),
                      force_channel=force, fit_r2_eq1=float(r2a), fit_r2_eq2=float(r2b))


def _excited_signals(rec, axis: int, force: str) -> tuple[np.ndarray, ...]:
    """(valve voltage, generation force, encoder position, force sensor) of one axis,
    refused when the valve or the platform was not excited."""
    volt = np.asarray(rec["valve_voltage_v"])[:, axis].astype(float)
    fg = np.asarray(rec[force])[:, axis].astype(float)
    x = np.asarray(rec["encoder_position_m"])[:, axis].astype(float)
    fsens = np.asarray(rec["force_sensor_n"])[:, axis].astype(float)
    if np.std(volt) < 1e-5:
        raise ParameterError("recording: no excitation (valve_voltage_v is constant); "
                             "record an open-loop chirp, e.g. palpsim identify "
                             "--make-test-recording FILE")
    if np.std(x) < 1e-6:
        raise ParameterError("recording: no excitation of the mechanics (encoder_position_m "
                             "is constant); Eq. (2) needs the platform to move")
    return volt, fg, x, fsens


def _fit_eq1(fgf, vf, v, ts, sl, inflate) -> tuple[list[Estimate], float]:
    """Tp dfg/dt = -fg + Kp u - Kv v (Eq. 1) by least squares; intervals by the delta
    method from the regression's (th0, th1, th2) to (Tp, Kp, Kv)."""
    dfg = np.gradient(fgf, ts)
    one = np.ones(len(fgf))[sl]
    th, cov, r2 = _ols(np.column_stack([fgf[sl], vf[sl], v[sl], one]), dfg[sl], inflate,
                       "Eq. (1)")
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
    return [Estimate(float(val), float(Z95 * math.sqrt(max(var, 0.0))))
            for val, var in zip((tp, kp, kv), np.diag(c1))], r2


def _fit_eq2(fgf, sf, v, ts, sl, inflate) -> tuple[list[Estimate], float]:
    """fg + f_sensor = m a + b v + Fc sgn(v) (Eq. 2 with the finger's force) by least squares."""
    a = np.gradient(v, ts)
    one = np.ones(len(fgf))[sl]
    sgn = v / np.sqrt(v * v + FRICTION_SMOOTHING_M_PER_S ** 2)
    th, cov, r2 = _ols(np.column_stack([a[sl], v[sl], sgn[sl], one]), (fgf + sf)[sl],
                       inflate, "Eq. (2)")
    return [Estimate(float(th[i]), float(Z95 * math.sqrt(max(cov[i, i], 0.0))))
            for i in range(3)], r2


def apply_identified(cfg: DeviceConfig, ident: Identified,
                     update_compensation: bool = True) -> DeviceConfig:
    """A configuration using the identified values.

    mechanics.moving_mass_kg and viscous_damping_n_s_per_m take m and b;
    controller.nominal_gain_n_per_v = Tpn Kp / Tp keeps the nominal model's
    high-frequency gain equal to the plant's (Tpn is a design choice and stays);
    with ``update_compensation`` m_hat and b_hat take m and b as in the paper.
    """
    me = cfg.mechanics.replace(moving_mass_kg=ident.moving_mass_kg.value,
                               viscous_damping_n_s_per_m=max(
                                   ident.viscous_damping_n_s_per_m.value, 0.0))
    c = cfg.controller
    kw = {"nominal_gain_n_per_v": c.nominal_time_constant_s * ident.gain_n_per_v.value
          / ident.time_constant_s.value}
    if update_compensation:
        kw["mass_compensation_kg"] = me.moving_mass_kg
        kw["damping_compensation_n_s_per_m"] = me.viscous_damping_n_s_per_m
    return cfg.replace(mechanics=me, controller=c.replace(**kw))


def identified_toml(cfg: DeviceConfig, ident: Identified, source: str = "") -> str:
    """A configuration TOML (loadable by ``load_config``) with the identified values
    applied, headed by comments listing every estimate and its 95 % interval."""
    from ..params import dumps_config

    lines = [f"# identified by palpsim identify{' from ' + source if source else ''}"
             f" (axis {ident.axis}, {ident.n_samples} samples, force from {ident.force_channel})",
             "# Eq. (1): Tp dfg/dt = -fg + Kp u - Kv v;  Eq. (2): fg + f_l = m a + b v"]
    for name in ("time_constant_s", "gain_n_per_v", "velocity_gain_n_s_per_m",
                 "moving_mass_kg", "viscous_damping_n_s_per_m"):
        e = getattr(ident, name)
        lines.append(f"# {name} = {e.value:.6g} +- {e.ci95:.3g} (95 %)")
    lines.append(f"# fit R^2: Eq. (1) {ident.fit_r2_eq1:.4f}, Eq. (2) {ident.fit_r2_eq2:.4f}")
    lines.append("# applied: mechanics.moving_mass_kg, mechanics.viscous_damping_n_s_per_m, "
                 "controller.nominal_gain_n_per_v = Tpn Kp/Tp, m_hat, b_hat")
    return "\n".join(lines) + "\n" + dumps_config(apply_identified(cfg, ident))


# ------------------------------------------------------------- test recordings
def chirp_voltage(t: np.ndarray, null_v: float, amplitude_v: float = 0.006,
                  f0_hz: float = 0.3, f1_hz: float = 12.0) -> np.ndarray:
    """Logarithmic chirp around the valve null voltage (V)."""
    from scipy.signal import chirp

    dur = max(float(t[-1] - t[0]), 1e-9)
    return null_v + amplitude_v * chirp(t - t[0], f0_hz, dur, f1_hz, method="logarithmic")


def make_test_recording(cfg: DeviceConfig, duration_s: float = 12.0,
                        amplitude_v: float = 0.006, seed: int | None = None,
                        path: str | Path | None = None, hand_amplitude_m: float = 0.003,
                        hand_frequency_hz: float = 1.7):
    """An open-loop chirp test on the high-fidelity simulator, platform held by a hand.

    The voltage is a logarithmic chirp of ``amplitude_v`` (V) around the linearised
    valve null while the gripping hand moves the platform sinusoidally
    (``hand_amplitude_m`` m at ``hand_frequency_hz`` Hz) to excite Kv and Eq. (2);
    returns the Recording (and writes it when ``path`` is given).
    """
    from ..operator import Sinusoid
    from ..plant.linearize import linearize
    from ..simulate.run import simulate

    null_v = linearize(cfg).null_voltage_v
    hand = Sinusoid(amplitude_m=hand_amplitude_m, frequency_hz=hand_frequency_hz, axis=0,
                    center_m=(0.0,) * cfg.n_axes)
    rec = simulate(cfg, duration_s, hand, None,
                   voltage_override=lambda t: chirp_voltage(t, null_v, amplitude_v),
                   seed=seed, settle_s=0.5)
    rec.meta["identification_test"] = f"open-loop chirp {amplitude_v:g} V around {null_v:.4f} V"
    if path is not None:
        rec.save(path)
    return rec


def simulate_reduced_recording(plant, duration_s: float, period_s: float = 0.005,
                               amplitude_v: float = 0.006, force_noise_n: float = 0.02,
                               encoder_resolution_m: float = 1e-5,
                               sensor_noise_n: float = 0.01, seed: int = 0,
                               hand_amplitude_m: float = 0.003, hand_frequency_hz: float = 1.7):
    """Simulation of Eq. (1)-(2) + a holding hand with known parameters (ZOH-exact in the
    valve command, the moving hand resolved on 20 sub-steps per period).

    ``plant`` is a :class:`palpsim.analysis.models.PlantModel` (spool and
    accelerometer lag are ignored). Returns a Recording with the channels
    :func:`identify` reads; noise on the force channels and encoder quantisation.
    """
    from dataclasses import replace as dc_replace

    from scipy.signal import cont2discrete

    from ..recording import Recording

    p = dc_replace(plant, spool_natural_frequency_hz=0.0, accel_lag_s=0.0)
    a, b, c, d = p.matrices()
    # the valve command is held over the period (ZOH, exact); the hand moves smoothly,
    # so it is held only over sub-steps of period / substeps
    substeps = 20
    ad, bd, *_ = cont2discrete((a, b, c, d), period_s / substeps, method="zoh")
    n = int(round(duration_s / period_s))
    t = np.arange(n) * period_s
    u = chirp_voltage(t, 0.0, amplitude_v)

    def hand(tt):
        return hand_amplitude_m * np.sin(2 * np.pi * hand_frequency_hz * tt)

    xi = hand(t)
    xs = np.zeros(a.shape[0])
    out = np.zeros((n, 3))
    for k in range(n):
        out[k] = xs
        for i in range(substeps):
            xs = ad @ xs + bd[:, 0] * u[k] + bd[:, 1] * hand(t[k] + (i + 0.5) * period_s
                                                              / substeps)
    fg, x, v = out.T
    acc = a[2] @ out.T + b[2, 1] * xi  # dv/dt of the whole moving mass (platform + finger)
    # sensor between finger and platform: finger force minus the finger's own inertia
    fsens = p.finger_stiffness_n_per_m * (xi - x) - p.finger_damping_n_s_per_m * v \
        - p.finger_mass_kg * acc
    rng = np.random.default_rng(seed)
    xq = np.floor(x / encoder_resolution_m + 0.5) * encoder_resolution_m
    ch = {"valve_voltage_v": (5.0 + u)[:, None],
          "measured_force_n": (fg + force_noise_n * rng.standard_normal(n))[:, None],
          "encoder_position_m": xq[:, None],
          "force_sensor_n": (fsens + sensor_noise_n * rng.standard_normal(n))[:, None],
          "generation_force_n": fg[:, None], "position_m": x[:, None],
          "velocity_m_per_s": v[:, None]}
    units = {"valve_voltage_v": "V", "measured_force_n": "N", "encoder_position_m": "m",
             "force_sensor_n": "N", "generation_force_n": "N", "position_m": "m",
             "velocity_m_per_s": "m/s"}
    return Recording(t, ch, units, {"identification_test": "reduced model, known parameters"})

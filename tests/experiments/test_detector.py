"""The instability detector (palpsim.experiments.detector) on synthetic encoder signals.

Every signal is sampled at the controller's 5 ms, has a slow voluntary motion
(0.5 Hz, 10 mm) added, and is quantised to the rig's 10 µm encoder counts.
"""

import math

import numpy as np
import pytest

from palpsim.experiments import detector as d
from palpsim.recording import Recording

DT_S = 0.005
T_S = np.arange(0.0, 4.0, DT_S)
ENCODER_COUNT_M = 1e-5
THR_M = d.DISPLACEMENT_THRESHOLD_M
# Only the tests marked "(threshold)" depend on the value of THR_M; the others
# scale their signals with it.


def voluntary_m(t_s=T_S, phase_rad=0.0):
    return 0.01 * np.sin(2 * np.pi * 0.5 * t_s + phase_rad)


def quantised(x_m):
    return np.round(x_m / ENCODER_COUNT_M) * ENCODER_COUNT_M


def encoder_m(oscillation_m, phase_rad=0.0):
    """Voluntary motion plus ``oscillation_m``, quantised to encoder counts."""
    return quantised(voluntary_m(T_S, phase_rad) + oscillation_m)


def sine_m(amplitude_m, frequency_hz, t_s=T_S):
    return amplitude_m * np.sin(2 * np.pi * frequency_hz * t_s)


def sine_rms_m(rms_m, frequency_hz, t_s=T_S):
    return sine_m(rms_m * math.sqrt(2), frequency_hz, t_s)


def decaying_m(amplitude_m, frequency_hz, decay_s, t0_s):
    tt = T_S - t0_s
    return np.where(tt >= 0, amplitude_m * np.exp(-tt / decay_s)
                    * np.sin(2 * np.pi * frequency_hz * tt), 0.0)


def old_rule_stable(velocity_m_per_s, dt_s=DT_S, threshold_m_per_s=0.01, cutoff_hz=3.0,
                    window_s=0.25, sustained_s=1.0):
    """The detector this module replaced (metrics.stable): velocity minus its centred
    moving average over 1/cutoff, RMS of non-overlapping windows > 0.01 m/s for 1 s."""
    v = np.asarray(velocity_m_per_s, float)
    n = max(3, int(round(1.0 / (cutoff_hz * dt_s))) | 1)
    avg = np.convolve(np.pad(v, n // 2, mode="edge"), np.ones(n) / n, mode="valid")
    h = v - avg
    nw = int(round(window_s / dt_s))
    k = len(h) // nw
    rms = np.sqrt(np.mean(h[: k * nw].reshape(k, nw) ** 2, axis=1))
    need = int(math.ceil(sustained_s / window_s))
    run = 0
    for above in rms > threshold_m_per_s:
        run = run + 1 if above else 0
        if run >= need:
            return False
    return True


# -- (a) a decaying contact transient is stable -------------------------------------
@pytest.mark.parametrize("t0_s", [1.0, 1.37, 2.11])
def test_decaying_contact_transient_is_stable(t0_s):
    v = d.detect_oscillation(encoder_m(decaying_m(2e-3, 8.0, 0.1, t0_s)), DT_S)
    assert v.stable
    assert v.sustained_rms_m <= THR_M
    assert v.peak_window_rms_m > 0.3e-3  # a big bump, but it dies out
    assert v.growth_ratio < 1.0


# -- (b) a growing oscillation is unstable -------------------------------------------
def test_growing_oscillation_is_unstable():
    x = encoder_m(20e-6 * np.exp(1.0 * T_S) * np.sin(2 * np.pi * 6.5 * T_S))
    v = d.detect_oscillation(x, DT_S)
    assert not v.stable
    assert v.sustained_rms_m > THR_M
    assert v.growth_ratio > 1.2
    assert v.dominant_frequency_hz == pytest.approx(6.5, abs=0.5)


# -- (c) a small sustained buzz is unstable; the old velocity rule missed it (threshold)
def test_small_sustained_buzz_is_unstable_and_the_old_rule_missed_it():
    buzz_m = sine_m(0.2e-3, 7.0)
    v = d.detect_oscillation(encoder_m(buzz_m), DT_S)
    assert not v.stable
    assert v.sustained_rms_m == pytest.approx(0.2e-3 / math.sqrt(2), rel=0.1)
    assert v.dominant_frequency_hz == pytest.approx(7.0, abs=0.5)
    # the old rule on the platform velocity: about 6 mm/s RMS, below its 10 mm/s
    velocity = np.gradient(voluntary_m() + buzz_m, DT_S)
    buzz_velocity_rms = 0.2e-3 * 2 * np.pi * 7.0 / math.sqrt(2)
    assert buzz_velocity_rms == pytest.approx(6.2e-3, rel=0.02)
    assert old_rule_stable(velocity)


# -- (d) voluntary motion, quantisation and sensor noise alone are stable -----------
@pytest.mark.parametrize("phase_rad", [0.0, 1.3, 2.5, 4.0])
def test_voluntary_motion_with_quantisation_and_noise_is_stable(phase_rad):
    noise_m = np.random.default_rng(7).normal(0.0, 0.5e-6, len(T_S))
    v = d.detect_oscillation(encoder_m(noise_m, phase_rad), DT_S)
    assert v.stable
    # about the quantisation RMS (10 µm / sqrt(12) = 2.9 µm), far below the threshold
    assert v.sustained_rms_m < 0.25 * THR_M
    assert v.peak_window_rms_m < 0.5 * THR_M


def test_a_still_platform_is_stable():
    v = d.detect_oscillation(np.full(len(T_S), 0.003), DT_S)
    assert v.stable and v.sustained_rms_m == 0.0 and v.peak_window_rms_m == 0.0
    assert math.isnan(v.dominant_frequency_hz) and math.isnan(v.growth_ratio)


# -- (e) the threshold is bounded both ways (threshold) -----------------------------
@pytest.mark.parametrize(("rms_m", "stable"), [(200e-6, False), (50e-6, True)])
def test_sustained_oscillation_at_15_hz_bounds_the_threshold(rms_m, stable):
    v = d.detect_oscillation(encoder_m(sine_rms_m(rms_m, 15.0)), DT_S)
    assert v.stable is stable
    assert v.sustained_rms_m == pytest.approx(rms_m, rel=0.15)
    assert v.threshold_m == THR_M
    assert v.growth_ratio == pytest.approx(1.0, abs=0.1)


def test_sustained_means_sustained_s_without_a_break():
    def burst(duration_s, rms_m):
        on = (T_S >= 1.0) & (T_S < 1.0 + duration_s)
        return encoder_m(np.where(on, sine_rms_m(rms_m, 12.0), 0.0))

    assert d.detect_oscillation(burst(0.4, 5 * THR_M), DT_S).stable  # big but short
    assert not d.detect_oscillation(burst(1.5, 2 * THR_M), DT_S).stable
    gap = encoder_m(np.where(np.abs(T_S - 2.0) < 0.3, 0.0, sine_rms_m(2 * THR_M, 12.0)))
    gap_v = d.detect_oscillation(gap[: int(3.4 / DT_S)], DT_S, sustained_s=2.0)
    assert gap_v.stable  # 1.7 s on, a 0.6 s break, 1.1 s on: never 2 s in one run
    assert not d.detect_oscillation(gap, DT_S, sustained_s=1.5).stable
    # a looser threshold or a longer span is honoured
    assert d.detect_oscillation(burst(1.5, 2 * THR_M), DT_S, threshold_m=3 * THR_M).stable
    assert d.detect_oscillation(burst(1.5, 2 * THR_M), DT_S, sustained_s=2.0).stable


def test_a_signal_exactly_one_sustained_span_long_is_judged():
    n = int(round(d.SUSTAINED_S / DT_S))
    x = encoder_m(sine_rms_m(2 * THR_M, 15.0))[:n]
    assert not d.detect_oscillation(x, DT_S).stable
    with pytest.raises(ValueError, match="position_m.*shorter than the sustained span"):
        d.detect_oscillation(x[:-1], DT_S)


# -- (f) dominant frequency ------------------------------------------------------------
@pytest.mark.parametrize("frequency_hz", [4.5, 7.0, 11.3, 15.0, 31.0])
def test_dominant_frequency_within_half_a_hertz(frequency_hz):
    v = d.detect_oscillation(encoder_m(sine_rms_m(2 * THR_M, frequency_hz)), DT_S)
    assert not v.stable
    assert v.dominant_frequency_hz == pytest.approx(frequency_hz, abs=0.5)


def test_band_pass_ignores_what_is_outside_the_band():
    x = encoder_m(sine_rms_m(10 * THR_M, 40.0) + sine_rms_m(2 * THR_M, 9.0))
    assert d.detect_oscillation(x, DT_S).dominant_frequency_hz == pytest.approx(40.0, abs=0.5)
    v = d.detect_oscillation(x, DT_S, band_hz=(3.0, 20.0))
    assert v.dominant_frequency_hz == pytest.approx(9.0, abs=0.5)
    assert v.sustained_rms_m == pytest.approx(2 * THR_M, rel=0.15)


def assert_same_verdict(a, b):
    assert a.stable == b.stable
    for field in ("sustained_rms_m", "peak_window_rms_m", "dominant_frequency_hz",
                  "growth_ratio", "threshold_m"):
        assert getattr(a, field) == pytest.approx(getattr(b, field), rel=1e-9, abs=1e-15,
                                                  nan_ok=True), field


# -- (g) the batch form equals the 1-D form ---------------------------------------------
def test_batch_equals_one_dimensional_column_by_column():
    cols = [encoder_m(decaying_m(2e-3, 8.0, 0.1, 1.2)),
            encoder_m(sine_rms_m(3 * THR_M, 7.0)),
            encoder_m(np.random.default_rng(1).normal(0, 0.5e-6, len(T_S)), 2.0),
            encoder_m(sine_rms_m(2 * THR_M, 15.0)),
            encoder_m(20e-6 * np.exp(T_S) * np.sin(2 * np.pi * 6.5 * T_S))]
    batch = d.detect_oscillation_many(np.column_stack(cols), DT_S)
    assert len(batch) == len(cols)
    assert [v.stable for v in batch] == [True, False, True, False, False]
    for x, vb in zip(cols, batch):
        assert_same_verdict(vb, d.detect_oscillation(x, DT_S))
    assert d.detect_oscillation_many(np.zeros((len(T_S), 0)), DT_S) == []


# -- recordings ------------------------------------------------------------------------
def recording(x_axis0_m, x_axis1_m):
    pos = np.column_stack([x_axis0_m, x_axis1_m])
    return Recording(T_S.copy(), {"encoder_position_m": pos}, {"encoder_position_m": "m"})


def test_recording_stable_returns_the_worst_axis_and_honours_skip():
    quiet = encoder_m(0.0)
    buzz = encoder_m(sine_rms_m(3 * THR_M, 7.0))
    rec = recording(quiet, buzz)
    worst = d.recording_stable(rec, [0, 1])
    assert not worst.stable
    assert_same_verdict(worst, d.detect_oscillation(buzz, DT_S))
    assert d.recording_stable(rec, 0).stable
    # of two stable axes the one with the larger sustained RMS is reported
    rec2 = recording(quiet, encoder_m(sine_rms_m(0.5 * THR_M, 15.0)))
    v2 = d.recording_stable(rec2, (0, 1))
    assert v2.stable and v2.sustained_rms_m == pytest.approx(0.5 * THR_M, rel=0.15)
    # a buzz that stops at 1.5 s is not seen after skip_s = 2 s
    early = encoder_m(np.where(T_S < 1.5, sine_rms_m(3 * THR_M, 7.0), 0.0))
    rec3 = recording(early, quiet)
    assert not d.recording_stable(rec3, [0]).stable
    assert d.recording_stable(rec3, [0], skip_s=2.0).stable
    assert_same_verdict(d.recording_stable(rec3, [0], skip_s=2.0),
                        d.detect_oscillation(early[T_S >= 2.0], DT_S))


# -- (h) bad inputs --------------------------------------------------------------------
def test_bad_inputs_are_refused_naming_the_argument():
    good = encoder_m(0.0)
    with_nan = good.copy()
    with_nan[100] = np.nan
    with_inf = good.copy()
    with_inf[5] = np.inf
    cases = [
        (lambda: d.detect_oscillation(with_nan, DT_S), "position_m: non-finite"),
        (lambda: d.detect_oscillation(with_inf, DT_S), "position_m: non-finite"),
        (lambda: d.detect_oscillation(good[:150], DT_S), "position_m.*shorter"),
        (lambda: d.detect_oscillation([], DT_S), "position_m.*shorter"),
        (lambda: d.detect_oscillation(np.column_stack([good, good]), DT_S), "position_m.*1-D"),
        (lambda: d.detect_oscillation(["a"] * 900, DT_S), "position_m"),
        (lambda: d.detect_oscillation_many(good, DT_S), "position_m.*2-D"),
        (lambda: d.detect_oscillation(good, 0.0), "dt_s"),
        (lambda: d.detect_oscillation(good, -DT_S), "dt_s"),
        (lambda: d.detect_oscillation(good, math.nan), "dt_s"),
        (lambda: d.detect_oscillation(good, DT_S, band_hz=(150.0, None)), r"band_hz\[0\]"),
        (lambda: d.detect_oscillation(good, DT_S, band_hz=(3.0, 100.0)), r"band_hz\[1\]"),
        (lambda: d.detect_oscillation(good, DT_S, band_hz=(10.0, 5.0)), "band_hz"),
        (lambda: d.detect_oscillation(good, DT_S, band_hz=(0.0, None)), r"band_hz\[0\]"),
        (lambda: d.detect_oscillation(good, DT_S, band_hz=3.0), "band_hz"),
        (lambda: d.detect_oscillation(good, DT_S, window_s=0.01), "window_s"),
        (lambda: d.detect_oscillation(good, DT_S, window_s=-1.0), "window_s"),
        (lambda: d.detect_oscillation(good, DT_S, sustained_s=0.0), "sustained_s"),
        (lambda: d.detect_oscillation(good, DT_S, threshold_m=0.0), "threshold_m"),
        (lambda: d.detect_oscillation(good, DT_S, threshold_m=math.inf), "threshold_m"),
        (lambda: d.detect_oscillation(good, DT_S, sustained_s=5.0), "position_m.*shorter"),
        (lambda: d.recording_stable(recording(good, good), [2]), "axes"),
        (lambda: d.recording_stable(recording(good, good), []), "axes"),
        (lambda: d.recording_stable(recording(good, good), [0], skip_s=3.5),
         "position_m.*shorter"),
        (lambda: d.recording_stable(recording(good, good), [0], skip_s=math.nan), "skip_s"),
    ]
    for call, match in cases:
        with pytest.raises(ValueError, match=match):
            call()


# -- the threshold's meaning (threshold) ------------------------------------------
def test_threshold_constants_and_description():
    assert THR_M == 100e-6
    quantisation_rms_m = ENCODER_COUNT_M / math.sqrt(12)
    assert THR_M / quantisation_rms_m == pytest.approx(34.6, rel=0.02)
    assert THR_M / ENCODER_COUNT_M == pytest.approx(10.0)
    assert d.describe_criterion() == "band-limited (> 3 Hz) displacement RMS > 100 µm for 1 s"
    assert d.describe_criterion((3.0, 20.0), 40e-6, 2.0) == (
        "band-limited (3-20 Hz) displacement RMS > 40 µm for 2 s")

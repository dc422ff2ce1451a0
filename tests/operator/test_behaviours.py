"""Simulated fingers: the scripted behaviours' intents, and the fingertip impedance
acting on the simulated device in closed loop."""

import numpy as np
import pytest

from palpsim.layout import IN_B, IN_F, IN_K, IN_X, N_INPUT
from palpsim.operator import FollowPath, ForceRamp, Hold, Sinusoid, push_into, trace_circle
from palpsim.params import ParameterError, preset
from palpsim.simulate.run import simulate

T = np.linspace(0.0, 4.0, 801)


def test_hold_grips_at_its_position():
    op = preset().operator
    u = Hold(position_m=(0.003, -0.002)).inputs(T, 2, op)
    assert u.shape == (len(T), 2 * N_INPUT)
    np.testing.assert_allclose(u[:, IN_X], 0.003)
    np.testing.assert_allclose(u[:, N_INPUT + IN_X], -0.002)
    assert np.all(u[:, IN_F] == 0.0)
    assert np.all(u[:, IN_K] == op.grip_stiffness_n_per_m)
    assert np.all(u[:, IN_B] == op.grip_damping_n_s_per_m)


def test_sinusoid_fades_in_to_its_amplitude_on_one_axis():
    x, f = Sinusoid(amplitude_m=0.004, frequency_hz=1.0, axis=1, fade_in_s=1.0).intent(T, 2)
    assert np.max(np.abs(x[T < 1.0, 1])) < 0.004
    assert np.max(np.abs(x[T > 2.0, 1])) == pytest.approx(0.004, rel=1e-3)
    assert np.all(x[:, 0] == 0.0) and np.all(f == 0.0)


def test_force_ramp_is_a_triangle_with_a_compliant_finger():
    op = preset().operator
    r = ForceRamp(peak_force_n=3.0, duration_s=4.0, axis=0)
    x, f = r.intent(T, 2)
    assert f[:, 0].max() == pytest.approx(3.0)
    assert T[np.argmax(f[:, 0])] == pytest.approx(2.0, abs=0.01)
    assert f[0, 0] == 0.0 and f[-1, 0] == pytest.approx(0.0, abs=1e-12)
    assert np.all(f[:, 1] == 0.0)
    k, _ = r.impedance(op, 2)
    assert np.all(k == op.finger_stiffness_n_per_m)  # a fingertip, not a grip
    with pytest.raises(ParameterError, match="peak_force_n"):
        ForceRamp(peak_force_n=1e6)


def test_follow_path_and_helpers():
    path = FollowPath(path=lambda t: np.stack([0.001 * t, -0.002 * t], axis=1))
    x, _ = path.intent(T, 2)
    np.testing.assert_allclose(x[-1], [0.004, -0.008])
    p, _ = push_into(axis=0, start_m=0.0, depth_m=0.005, duration_s=2.0, hold_s=0.5).intent(T, 2)
    assert p[:, 0].max() == pytest.approx(0.005, rel=1e-3)
    assert T[np.argmax(p[:, 0])] == pytest.approx(1.5, abs=0.01)
    c, _ = trace_circle((0.001, 0.0), 0.006, period_s=2.0, approach_s=1.0).intent(T, 2)
    r = np.hypot(c[:, 0] - 0.001, c[:, 1])
    np.testing.assert_allclose(r[T >= 1.0], 0.006, rtol=1e-9)
    assert r[0] == pytest.approx(0.012)  # the approach starts outside


def test_fingertip_impedance_on_the_device():
    """A finger pushing with an intended force on a device that renders nothing
    (force reference 0) meets only the device's own small resistance: the platform
    follows the finger. Held by a gripping hand against a 2 N generation force,
    the platform hardly moves: 2 N over the grip stiffness."""
    cfg = preset()
    op = cfg.operator
    rec = simulate(cfg, 1.0, Hold(), force_reference=lambda t: np.ones_like(t)[:, None]
                   * np.array([2.0, 0.0]), settle_s=0.3)
    x_end = rec["position_m"][-20:, 0].mean()
    assert x_end == pytest.approx(2.0 / op.grip_stiffness_n_per_m, rel=0.15)
    free = simulate(cfg, 1.0, ForceRamp(peak_force_n=1.0, duration_s=2.0), settle_s=0.0)
    # the finger moved the platform in the direction it pushed
    assert free["position_m"][-1, 0] > 1e-3

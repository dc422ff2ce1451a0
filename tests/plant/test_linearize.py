import numpy as np
import pytest

from palpsim.operator import Hold
from palpsim.params import preset
from palpsim.plant.linearize import linearize
from palpsim.simulate.run import simulate


def test_linearisation_has_physics_notes_order():
    lin = linearize(preset())
    assert 0.1 < lin.time_constant_s < 0.45
    assert 150 < lin.gain_n_per_v < 650
    assert 55 < lin.velocity_gain_n_s_per_m < 215
    assert lin.gain_rate_n_per_s_v == pytest.approx(1500, rel=0.15)


def test_linearisation_predicts_small_signal_step_of_nonlinear_model():
    """A small valve step on the clamped platform: the nonlinear fg follows Eq. (1)."""
    cfg = preset()
    # the clamp is a stiff mode (about 8900 1/s): RK4 needs a 0.1 ms step for it
    cfg = cfg.replace(operator=cfg.operator.replace(grip_stiffness_n_per_m=1e6,
                                                    grip_damping_n_s_per_m=2000.0),
                      controller=cfg.controller.replace(plant_step_s=1e-4))
    lin = linearize(cfg)
    du = 0.002  # V: ~0.65 N
    ts = cfg.controller.control_period_s
    dur = 1.2
    n = int(round(dur / ts)) + 1
    t = np.arange(n) * ts
    volt = np.where(t >= 0.1, lin.null_voltage_v + du, lin.null_voltage_v)
    rec = simulate(cfg, dur, Hold(), voltage_override=volt, settle_s=0.0)
    fg = rec["generation_force_n"][:, 0]
    fg0 = fg[np.searchsorted(rec.time_s, 0.09)]
    tt = rec.time_s - 0.1
    pred = lin.gain_n_per_v * du * (1 - np.exp(-np.clip(tt, 0, None) / lin.time_constant_s))
    m = tt > 0.02
    err = np.max(np.abs((fg - fg0)[m] - pred[m]))
    assert err < 0.1 * lin.gain_n_per_v * du

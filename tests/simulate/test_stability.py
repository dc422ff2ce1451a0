"""The plant step must be inside RK4's stability region for every fast mode the plant
reaches (simulate.stability); the check refuses a step where the kernel really fails."""

import numpy as np
import pytest

import palpsim.simulate.run as run_mod
from palpsim.experiments.accuracy import with_plant_step
from palpsim.params import ParameterError, free_platform, preset
from palpsim.simulate.run import simulate
from palpsim.simulate.stability import check_plant_step, fast_modes, rk4_stable


def test_rk4s_own_bounds():
    assert rk4_stable(2.78e-3, [-1000.0]) and not rk4_stable(2.79e-3, [-1000.0])
    assert rk4_stable(2.82e-3, [1000j]) and not rk4_stable(2.84e-3, [1000j])


def test_the_default_step_is_stable_and_a_longer_one_is_refused_naming_the_mode():
    cfg = preset()
    check_plant_step(cfg)
    names = [n for n, _ in fast_modes(cfg)]
    assert "chamber in the valve's laminar band" in names and "valve spool" in names
    for h in (5e-4, 1e-3):
        with pytest.raises(ParameterError, match=r"laminar band.*use 0\.000\d+ s or less"):
            simulate(with_plant_step(cfg, h), 0.05)


def _open_valve_pressure(h: float, monkeypatch) -> np.ndarray:
    monkeypatch.setattr("palpsim.simulate.stability.check_plant_step", lambda cfg: None)
    cfg = with_plant_step(free_platform(preset()), h)
    rec = simulate(cfg, 0.6, voltage_override=lambda t: np.full(len(t), 10.0), settle_s=0.0)
    return np.asarray(rec["true_head_pressure_pa"])[:, 0]


def test_the_refused_step_really_fails_in_the_laminar_band(monkeypatch):
    """Valve held fully open: the chamber fills to the supply pressure. At the default
    step p1 ends where the reference (0.01 ms) ends; at 1 ms (the check bypassed) RK4
    oscillates from step to step inside the laminar band and, seen at the ticks, p1
    settles hundreds of Pa off."""
    assert run_mod  # the check is imported where the runs are built
    ps = preset().pneumatic.supply_pressure_pa
    ref = _open_valve_pressure(1e-5, monkeypatch)
    ok = _open_valve_pressure(preset().controller.plant_step_s, monkeypatch)
    bad = _open_valve_pressure(1e-3, monkeypatch)
    assert abs(ref[-1] - ps) < 1.0
    assert abs(ok[-1] - ref[-1]) < 1.0
    assert abs(bad[-1] - ref[-1]) > 100.0

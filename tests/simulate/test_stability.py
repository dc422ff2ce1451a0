"""The plant step must be inside RK4's stability region for every fast mode RK4 steps
(simulate.stability); the check refuses a step where the kernel really fails, and the
exponential step of the head pressure holds where RK4 fails."""

from decimal import Decimal, getcontext

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import palpsim.simulate.run as run_mod
from palpsim.experiments.accuracy import with_plant_step
from palpsim.params import ParameterError, free_platform, preset
from palpsim.plant.hifi import chamber_dp1_dt, chamber_slope, etd_coefficients, plant_consts
from palpsim.simulate.run import simulate
from palpsim.simulate.stability import (
    CHAMBER_MODE,
    _laminar_lambdas,
    check_plant_step,
    checked_modes,
    fast_modes,
    rk4_stable,
)
from palpsim.targets import apply_values

pytestmark = pytest.mark.slow  # simulates RK4 against the exponential step


def test_rk4s_own_bounds():
    assert rk4_stable(2.78e-3, [-1000.0]) and not rk4_stable(2.79e-3, [-1000.0])
    assert rk4_stable(2.82e-3, [1000j]) and not rk4_stable(2.84e-3, [1000j])


def _rk4(cfg):
    return cfg.replace(controller=cfg.controller.replace(plant_integrator="rk4"))


def test_the_default_step_is_stable_and_a_longer_rk4_step_is_refused_naming_the_mode():
    cfg = preset()
    assert cfg.controller.plant_integrator == "etdrk4"
    check_plant_step(cfg)
    names = [n for n, _ in fast_modes(cfg)]
    assert CHAMBER_MODE in names and "valve spool" in names
    # the exponential step is exact for the chamber's mode: not checked; the rest are
    assert [n for n, _ in checked_modes(cfg)] == [n for n in names if n != CHAMBER_MODE]
    assert [n for n, _ in checked_modes(_rk4(cfg))] == names
    for h in (5e-4, 1e-3):
        with pytest.raises(ParameterError, match=r"laminar band.*use 0\.000\d+ s or less "
                                                 r"or controller\.plant_integrator = 'etdrk4'"):
            simulate(with_plant_step(_rk4(cfg), h), 0.05)
    # the modes RK4 still steps bound the exponential integrator as well: 5 ms is
    # outside RK4's region for the grip and end stop
    with pytest.raises(ParameterError, match=r"grip and end stop"):
        simulate(with_plant_step(cfg, 5e-3), 0.05)


STIFFEST_CORNER = {  # of the calibration's assumed ranges: the chamber's fastest mode
    "valve.sonic_conductance_m3_per_s_pa": 4.7e-09, "cylinder.dead_volume_m3": 1e-07,
    "pneumatic.tube_volume_m3": 1e-06, "valve.underlap": 0.01}


def _open_valve_pressure(cfg, h: float, volt: float, monkeypatch) -> np.ndarray:
    monkeypatch.setattr("palpsim.simulate.stability.check_plant_step", lambda cfg: None)
    cfg = with_plant_step(free_platform(cfg), h)
    rec = simulate(cfg, 0.6, voltage_override=lambda t: np.full(len(t), volt), settle_s=0.0)
    return np.asarray(rec["true_head_pressure_pa"])[:, 0]


@pytest.mark.parametrize("volt", [10.0, 0.0], ids=["filling", "venting"])
@pytest.mark.parametrize("corner", [False, True], ids=["preset", "stiffest-corner"])
def test_rk4_fails_in_the_laminar_band_where_the_exponential_step_is_exact(
        volt, corner, monkeypatch):
    """Valve held fully open: the chamber fills to the supply pressure (or vents to
    atmosphere). At 1 ms RK4 (the check bypassed) oscillates from step to step inside
    the laminar band and, seen at the ticks, p1 settles hundreds of Pa off the reference
    (0.01 ms); the default, the exponential step at 1 ms, settles where the reference
    does, at the preset and at the assumed ranges' stiffest corner, and stays within
    1 kPa of it over the whole fill (a 400 kPa swing in about 0.1 s)."""
    assert run_mod  # the check is imported where the runs are built
    cfg = apply_values(preset(), STIFFEST_CORNER) if corner else preset()
    rk4 = _rk4(cfg)
    assert np.max(np.abs(_laminar_lambdas(cfg))) * 1e-3 > 7.0  # far outside RK4's region
    ref = _open_valve_pressure(rk4, 1e-5, volt, monkeypatch)
    end = cfg.pneumatic.supply_pressure_pa if volt > 5 else cfg.pneumatic.atmospheric_pressure_pa
    assert abs(ref[-1] - end) < 1.0
    ok = _open_valve_pressure(cfg, preset().controller.plant_step_s, volt, monkeypatch)
    bad = _open_valve_pressure(rk4, 1e-3, volt, monkeypatch)
    assert abs(ok[-1] - ref[-1]) < 1.0
    assert np.max(np.abs(ok - ref)) < 1e3
    assert abs(bad[-1] - ref[-1]) > 100.0


def _branch_points():
    cfg = preset()
    vp, pn = cfg.valve, cfg.pneumatic
    ps, pa, rl, b = (pn.supply_pressure_pa, pn.atmospheric_pressure_pa,
                     vp.laminar_pressure_ratio, vp.critical_pressure_ratio)
    # forward and reverse flow through the supply edge (p1 below / above ps) and the
    # exhaust edge (p1 above / below pa): laminar and choked boundaries
    return ps, pa, rl, [ps, pa, ps * rl, ps / rl, ps * b, pa / rl, pa * rl, pa / b]


_PS, _PA, _RL, _KINKS = _branch_points()


def _slope_and_difference(p, s, x, v):
    cfg = preset()
    pc = plant_consts(cfg)[:, None]
    dp = 1e-3
    num = (chamber_dp1_dt(pc, 0, p + dp, s, x, v) - chamber_dp1_dt(pc, 0, p - dp, s, x, v)) \
        / (2.0 * dp)
    return chamber_slope(pc, 0, p, s, x, v), num


@pytest.mark.parametrize("p, s", [
    (0.5 * (_PS * _RL + _PS), 1.0),    # filling, the supply edge's laminar band
    (0.5 * (_PS + _PS / _RL), 1.0),    # reverse: p1 above the supply, laminar
    (0.5 * (_PA / _RL + _PA), -1.0),   # venting, the exhaust edge's laminar band
    (0.5 * (_PA * _RL + _PA), -1.0),   # reverse: p1 below atmosphere, laminar
    (0.3e6, 1.0), (0.3e6, -1.0),       # turbulent on each edge
    (1.5e5, -1.0),                     # venting, choked (p1 above pa / b)
    (2.0e5, 0.0),                      # both edges partly open (the underlap)
], ids=["fill-laminar", "reverse-supply-laminar", "vent-laminar",
        "reverse-exhaust-laminar", "fill-turbulent", "vent-turbulent", "vent-choked",
        "null"])
def test_the_chambers_slope_on_every_branch(p, s):
    """Each branch of both edges, laminar ones included (narrow bands a random draw
    rarely hits), against a central difference of the model's own equation."""
    got, num = _slope_and_difference(p, s, -0.004, 0.05)
    assert got == pytest.approx(num, rel=1e-5, abs=1e-3)
    assert got < 0.0


@settings(max_examples=200, deadline=None)
@given(p=st.floats(0.9e5, 5.2e5), s=st.floats(-1.0, 1.0), x=st.floats(-0.01, 0.01),
       v=st.floats(-0.2, 0.2))
def test_the_chambers_slope_is_the_derivative_of_its_rate(p, s, x, v):
    """hifi.chamber_slope (the exponential step's lambda) against a central difference
    of hifi.chamber_dp1_dt, the model's own equation, away from the branch points
    (the two edges' laminar and choked boundaries and p1 = supply or atmosphere)."""
    assume(all(abs(p - k) > 1e-2 for k in _KINKS))
    got, num = _slope_and_difference(p, s, x, v)
    assert got == pytest.approx(num, rel=1e-5, abs=1e-3)


def test_the_exponential_coefficients_are_the_phi_functions():
    """etd_coefficients against the phi functions in 50-digit decimal arithmetic, on
    both sides of the series/closed-form switch; at z = 0 they are RK4's weights."""
    getcontext().prec = 50

    def ref(z):
        z = Decimal(z)
        if z == 0:
            return (1, 1, Decimal(1) / 6, Decimal(1) / 6, Decimal(1) / 6)
        e = z.exp()
        p1, p2, p3 = (e - 1) / z, (e - 1 - z) / z ** 2, (e - 1 - z - z ** 2 / 2) / z ** 3
        w = z / 2
        return (w.exp(), (w.exp() - 1) / w, p1 - 3 * p2 + 4 * p3, p2 - 2 * p3, 4 * p3 - p2)

    assert etd_coefficients(0.0) == (1.0, 1.0, 1.0 / 6.0, 1.0 / 6.0, 1.0 / 6.0)
    for z in (-1e-9, -1e-3, -0.3, -0.4999, -0.5, -0.5001, -1.0, -7.6, -14.2, -60.0, -700.0):
        for got, want in zip(etd_coefficients(z), ref(z)):
            assert got == pytest.approx(float(want), rel=1e-13, abs=1e-300)

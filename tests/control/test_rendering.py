"""The rendering methods in the compiled controller tick, against an independent slow
reference written here (issue 15): the paper's law, the contact damper, the virtual
coupling and the time-domain passivity observer and controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpsim.control import ForceController
from palpsim.layout import ACCELERATION, HEAD_PRESSURE, POSITION, ROD_PRESSURE
from palpsim.messages import Measurement
from palpsim.params import ParameterError, loads_config, preset
from palpsim.tissue import Lump, Sphere, Tissue

CENTER = np.array([0.0, 0.0])
RADIUS_M = 0.01
K_N_PER_M = 3000.0


def _config(method, period_s=0.005, **rendering):
    cfg = preset()
    return cfg.replace(controller=cfg.controller.replace(control_period_s=period_s),
                       rendering=cfg.rendering.replace(method=method, **rendering))


def _lump():
    return Tissue(lumps=(Lump(Sphere((0.0, 0.0), RADIUS_M), K_N_PER_M, 0.0),))


def _measurements(n, seed=3):
    """A finger path in and out of the lump (x-y), with pressures and accelerations that
    wander so that the generation force and the port's power change sign."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.005
    r = RADIUS_M + 0.002 * np.sin(2 * np.pi * 1.3 * t) - 0.0005  # in and out of contact
    ang = 0.8 * t
    x = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    x += rng.normal(0.0, 2e-5, x.shape)  # a jittery encoder: velocities of both signs
    cy, pn = preset().cylinder, preset().pneumatic
    p_null = (pn.rod_pressure_pa * cy.annulus_area_m2
              + pn.atmospheric_pressure_pa * cy.rod_area_m2) / cy.head_area_m2  # fg = 0
    p1 = p_null + 5.0e4 * rng.standard_normal((n, 2))
    acc = rng.normal(0.0, 0.5, (n, 2))
    return x, p1, acc


def _run_compiled(cfg, x, p1, acc):
    ctl = ForceController(cfg, tissue=_lump(), override_stiffness_limit=True)
    m = Measurement(2)
    m.data[ROD_PRESSURE] = cfg.pneumatic.rod_pressure_pa
    fr, fg = [], []
    for k in range(len(x)):
        m.data[HEAD_PRESSURE] = p1[k]
        m.data[POSITION] = x[k]
        m.data[ACCELERATION] = acc[k]
        ctl.step(m)
        fr.append(ctl.reference_force_n.copy())
        fg.append(ctl.force_n.copy())
    return np.array(fr), np.array(fg)


def _reference(cfg, x, fg, acc):
    """The rendering part of the tick, in plain Python from the method's definition
    (params.RENDERING_METHODS), on the generation forces the compiled tick measured."""
    ct, rd = cfg.controller, cfg.rendering
    ts = ct.control_period_s
    al_v = 1 - math.exp(-2 * math.pi * ct.velocity_filter_hz * ts)
    al_r = 1 - math.exp(-2 * math.pi * rd.velocity_filter_hz * ts)
    x_prev, vf, vr, e = x[0].copy(), np.zeros(2), np.zeros(2), 0.0
    out, active, capped = [], 0, 0
    for k in range(len(x)):
        v_raw = (x[k] - x_prev) / ts
        vf = vf + al_v * (v_raw - vf)
        vr = vr + al_r * (v_raw - vr)
        x_prev = x[k].copy()
        d = x[k] - CENTER
        dist = float(np.hypot(*d))
        pen = RADIUS_M - dist
        f = np.zeros(2)
        if pen > 0:
            n = d / dist
            kn, b = K_N_PER_M, 0.0
            if rd.method == "damped":
                b = rd.contact_damping_n_s_per_m
            if rd.method == "coupling":
                kc = rd.coupling_stiffness_n_per_m
                b = rd.coupling_damping_n_s_per_m * kn / (kn + kc)
                kn = kn * kc / (kn + kc)
            f = kn * pen * n - b * float(n @ vr) * n
        if rd.method == "passivity":
            if pen <= 0:
                e = 0.0
            else:
                f_dev = fg[k] - ct.mass_compensation_kg * acc[k] \
                    - ct.damping_compensation_n_s_per_m * vf
                e -= float(f_dev @ vr) * ts
                v2 = float(vr @ vr)
                if e < 0 and v2 > 0:
                    alpha = -e / (ts * v2)
                    active += 1
                    if alpha > rd.passivity_max_damping_n_s_per_m:
                        alpha = rd.passivity_max_damping_n_s_per_m
                        capped += 1
                    f = f - alpha * vr  # its energy: observed when it is measured
        out.append(f)
    return np.array(out), active, capped


@pytest.mark.parametrize("method", ["paper", "damped", "coupling", "passivity"])
def test_the_compiled_tick_renders_each_method_as_defined(method):
    cfg = _config(method, passivity_max_damping_n_s_per_m=40.0)
    x, p1, acc = _measurements(600)
    fr, fg = _run_compiled(cfg, x, p1, acc)
    ref, active, capped = _reference(cfg, x, fg, acc)
    inside = np.hypot(x[:, 0], x[:, 1]) < RADIUS_M
    assert 100 < inside.sum() < 500  # in and out of contact
    np.testing.assert_allclose(fr, ref, rtol=1e-9, atol=1e-9)
    if method == "passivity":  # the variable damper acted, and hit its cap
        assert active > 10 and 5 < capped < active, (active, capped)
        assert np.abs(fr - _reference(_config("paper"), x, fg, acc)[0]).max() > 0.05


def test_the_methods_differ_where_they_should():
    """Outside the lump every method renders nothing; inside, the damper and the
    coupling change the force, so the comparison above cannot pass by all being Eq. 5."""
    x, p1, acc = _measurements(600)
    paper, _ = _run_compiled(_config("paper"), x, p1, acc)
    out = np.hypot(x[:, 0], x[:, 1]) >= RADIUS_M
    for m in ("damped", "coupling", "passivity"):
        fr, _ = _run_compiled(_config(m), x, p1, acc)
        assert not np.any(fr[out])
        assert np.abs(fr - paper).max() > 0.05, m


def test_virtual_coupling_static_stiffness_is_the_series_spring():
    """At rest inside a lump the coupling renders Kn kc / (Kn + kc); an infinitely stiff
    lump renders kc."""
    from palpsim.tissue.kernel import contact_force

    for kn, kc in ((3000.0, 5000.0), (2000.0, 8000.0), (1e12, 4613.0)):
        t = Tissue(lumps=(Lump(Sphere((0.0, 0.0), RADIUS_M), kn, 0.0),))
        lumps, regions = t.pack()
        out = np.zeros(3)
        depth = 1e-3
        n = contact_force(lumps, regions, RADIUS_M - depth, 0.0, 0.0, 0.0, 0.0, 0.0, 55.0,
                          kc, out)
        assert n == 1
        assert out[0] == pytest.approx(kn * kc / (kn + kc) * depth, rel=1e-9)
        # moving inward at 10 mm/s: the damper sees the proxy's share of the velocity
        contact_force(lumps, regions, RADIUS_M - depth, 0.0, 0.0, -0.01, 0.0, 0.0, 55.0, kc,
                      out)
        assert out[0] == pytest.approx(kn * kc / (kn + kc) * depth + 55.0 * 0.01 * kn /
                                       (kn + kc), rel=1e-9)


def test_passivity_observer_integrates_the_port_power():
    """A known signal: constant generation force against a constant velocity into the
    lump, no compensation: after the velocity filter settled the observer's energy grows
    by -f v Ts per tick (closed form), and no damper acts while it is positive; the same
    force with the motion (the device pushing the finger: active) drains it by as much
    plus what the capped damper takes back."""
    cfg = _config("passivity")
    cfg = cfg.replace(controller=cfg.controller.replace(mass_compensation_kg=0.0,
                                                        damping_compensation_n_s_per_m=0.0))
    ts, v = 0.005, -0.004  # moving toward the centre at 4 mm/s
    n = 200
    x = np.stack([RADIUS_M - 0.0002 + v * ts * np.arange(n), np.zeros(n)], axis=1)
    p1 = np.full((n, 2), 4.0e5)  # fg > 0: the device pushes back, against the motion
    ctl = ForceController(cfg, tissue=_lump(), override_stiffness_limit=True)
    m = Measurement(2)
    m.data[ROD_PRESSURE] = cfg.pneumatic.rod_pressure_pa
    m.data[ACCELERATION] = 0.0
    energies = []
    from palpsim.layout import CS_ENERGY
    for k in range(n):
        m.data[HEAD_PRESSURE] = p1[k]
        m.data[POSITION] = x[k]
        ctl.step(m)
        energies.append(float(ctl._cs[0, CS_ENERGY, 0]))
    fg = float(ctl.force_n[0])
    assert fg > 0
    de = np.diff(energies)[-50:]  # the filter has long settled (200 Hz corner)
    np.testing.assert_allclose(de, -fg * v * ts, rtol=1e-6)
    assert energies[-1] > 0
    # with a positive energy the damper is off: fr is the paper's law
    pen = RADIUS_M - x[-1, 0]
    assert ctl.reference_force_n[0] == pytest.approx(K_N_PER_M * pen, rel=1e-9)
    # now the platform moves out with the device's push: power flows out of the device
    cap = cfg.rendering.passivity_max_damping_n_s_per_m
    e_prev = energies[-1]
    for k in range(1, 400):
        m.data[POSITION] = x[-1] - np.array([v * ts * k, 0.0])
        ctl.step(m)
        e = float(ctl._cs[0, CS_ENERGY, 0])
        if e < 0:
            break
        if k > 3:  # after the filter's turn-around (a 200 Hz corner: a tick or two)
            assert e - e_prev == pytest.approx(fg * v * ts, rel=1e-6)
        e_prev = e
    assert e < 0 and k > 20
    # below zero the damper acts at its cap (the deficit is far more than one tick can
    # take back at 4 mm/s); the observer counts only what the pressures measure (here
    # held: the damper's force never arrives, and the deficit grows on)
    e1 = e
    m.data[POSITION] = x[-1] - np.array([v * ts * (k + 1), 0.0])
    ctl.step(m)
    e2 = float(ctl._cs[0, CS_ENERGY, 0])
    assert e2 == pytest.approx(e1 + fg * v * ts, rel=1e-6)
    pen = RADIUS_M - (x[-1, 0] - v * ts * (k + 1))
    assert ctl.reference_force_n[0] == pytest.approx(K_N_PER_M * pen - cap * (-v), rel=1e-6)


def test_a_new_method_starts_with_an_empty_port():
    from palpsim.layout import CS_ENERGY

    cfg = _config("passivity")
    ctl = ForceController(cfg, tissue=_lump(), override_stiffness_limit=True)
    x, p1, acc = _measurements(200)
    m = Measurement(2)
    m.data[ROD_PRESSURE] = cfg.pneumatic.rod_pressure_pa
    for k in range(len(x)):
        m.data[HEAD_PRESSURE], m.data[POSITION], m.data[ACCELERATION] = p1[k], x[k], acc[k]
        ctl.step(m)
        if ctl._cs[0, CS_ENERGY, 0] != 0.0:
            break
    assert ctl._cs[0, CS_ENERGY, 0] != 0.0
    ctl.set_rendering(_config("paper").rendering)
    ctl.set_rendering(_config("passivity").rendering)
    assert ctl._cs[0, CS_ENERGY, 0] == 0.0


def test_set_rendering_rewrites_the_constants_in_place():
    cfg = _config("paper")
    ctl = ForceController(cfg, tissue=_lump(), override_stiffness_limit=True)
    held = ctl.reference_force_n
    x, p1, acc = _measurements(300)
    ref_paper, _ = _run_compiled(cfg, x, p1, acc)
    ctl.set_rendering(_config("damped").rendering)
    assert ctl.config.rendering.method == "damped"
    assert np.shares_memory(held, ctl.reference_force_n)
    m = Measurement(2)
    m.data[ROD_PRESSURE] = cfg.pneumatic.rod_pressure_pa
    out = []
    for k in range(len(x)):
        m.data[HEAD_PRESSURE], m.data[POSITION], m.data[ACCELERATION] = p1[k], x[k], acc[k]
        ctl.step(m)
        out.append(held.copy())
    ref_damped, _ = _run_compiled(_config("damped"), x, p1, acc)
    np.testing.assert_allclose(out, ref_damped, atol=1e-12)
    assert np.abs(ref_damped - ref_paper).max() > 0.05


@pytest.mark.parametrize("text, needle", [
    ('[rendering]\nmethod = "spring"', "rendering.method: 'spring' is not one of paper, "
     "damped, passivity, coupling"),
    ("[rendering]\nmethod = 2", "rendering.method: expected a string (one of paper"),
    ("[rendering]\nvelocity_filter_hz = 0.0", "rendering.velocity_filter_hz: 0.0 is out of "
     "range"),
    ("[rendering]\ncontact_damping_n_s_per_m = -1.0", "rendering.contact_damping_n_s_per_m"),
    ('[rendering]\nmethodd = "paper"', "rendering.methodd: unknown key"),
])
def test_the_rendering_key_is_validated_with_a_clear_error(text, needle):
    with pytest.raises(ParameterError) as exc:
        loads_config(text)
    assert needle in str(exc.value)


def test_a_configuration_file_selects_the_method():
    cfg = loads_config('[rendering]\nmethod = "damped"\ncontact_damping_n_s_per_m = 80.0')
    assert cfg.rendering.method == "damped"
    assert cfg.rendering.contact_damping_n_s_per_m == 80.0
    assert cfg.rendering.velocity_filter_hz == preset().rendering.velocity_filter_hz

"""The trainer's finger and stiffness guard, without a server: palpsim.ui.guard and the session."""

import time

import pytest

from palpsim.analysis.stability import stiffness_limit
from palpsim.assemble import sim_system
from palpsim.params import ParameterError, preset
from palpsim.tissue import Tissue, paper_lump, save_tissue
from palpsim.ui.guard import CAP, STABILITY, stiffness_guard
from palpsim.ui.session import TrainerSession

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


@pytest.fixture(scope="module")
def cfg():
    return preset()


@pytest.fixture(scope="module")
def k_stab(cfg):
    return stiffness_limit(cfg)


def _with_cap(cfg, cap):
    return cfg.replace(controller=cfg.controller.replace(max_stiffness_n_per_m=cap))


def _lump(kn, kt=0.0, regions=(), name="a"):
    d = paper_lump().to_dict()
    lump = d["lumps"][0]
    lump.update(name=name, normal_stiffness_n_per_m=kn, tangential_stiffness_n_per_m=kt)
    if regions:
        lump["soft_regions"] = [{"axis": [0.0, 1.0], "half_angle_rad": 0.7,
                                 "normal_stiffness_n_per_m": k} for k in regions]
    return Tissue.from_dict(d)


def test_guard_is_the_computed_limit_below_the_cap(cfg, k_stab):
    assert k_stab > 0
    c = _with_cap(cfg, 10.0 * k_stab)
    g = stiffness_guard(c)
    assert g.binding == STABILITY
    assert g.limit_n_per_m == pytest.approx(stiffness_limit(c), rel=1e-9)
    assert g.limit_n_per_m == pytest.approx(k_stab, rel=1e-9)  # the cap is not an input
    assert g.cap_n_per_m == 10.0 * k_stab
    assert f"{k_stab / 1000:.3g} N/mm" in g.source and "Ts = 5 ms" in g.source
    if cfg.controller.max_stiffness_n_per_m > k_stab:  # the preset as it is
        assert stiffness_guard(cfg).limit_n_per_m == pytest.approx(k_stab, rel=1e-9)


def test_guard_is_the_cap_when_the_cap_is_lower(cfg, k_stab):
    cap = 0.5 * k_stab
    g = stiffness_guard(_with_cap(cfg, cap))
    assert g.binding == CAP and g.limit_n_per_m == cap
    assert g.stability_limit_n_per_m == pytest.approx(k_stab, rel=1e-9)
    assert "controller.max_stiffness_n_per_m" in g.source
    with pytest.raises(ParameterError) as exc:
        g.check(_lump(0.6 * k_stab))
    msg = str(exc.value)
    assert f"{cap / 1000:.3g} N/mm" in msg and "configured cap" in msg
    assert "controller.max_stiffness_n_per_m" in msg


def test_refusal_names_the_stiffness_the_limit_and_why(cfg, k_stab):
    g = stiffness_guard(_with_cap(cfg, 10.0 * k_stab))
    lim = f"{k_stab / 1000:.3g} N/mm"
    g.check(_lump(0.5 * k_stab))  # below: accepted
    g.check(None)
    for tissue, what in [(_lump(2.0 * k_stab), "lump 'a' Kn = "),
                         (_lump(0.5 * k_stab, regions=[2.0 * k_stab]), "soft region 0 Kn"),
                         (_lump(0.5 * k_stab, kt=3.0 * k_stab), "lump 'a' Kt = ")]:
        with pytest.raises(ParameterError) as exc:
            g.check(tissue)
        msg = str(exc.value)
        assert what in msg and lim in msg, msg
        assert "stability limit of this configuration" in msg
        assert "sampled force loop" in msg and "oscillate" in msg
        assert f"{cfg.operator.finger_damping_n_s_per_m:g} N s/m" in msg


def test_session_finger_is_the_configuration_finger(cfg):
    s = TrainerSession(sim_system(cfg, watchdog_s=2.0))
    op = cfg.operator
    assert (s.finger_mass_kg, s.finger_stiffness_n_per_m, s.finger_damping_n_s_per_m) == (
        op.finger_mass_kg, op.finger_stiffness_n_per_m, op.finger_damping_n_s_per_m)
    s.start()
    try:
        time.sleep(0.1)
        # what the simulated device renders (SimDevice's finger impedance)
        assert list(s.device._k) == [op.finger_stiffness_n_per_m] * cfg.n_axes
        assert list(s.device._b) == [op.finger_damping_n_s_per_m] * cfg.n_axes
    finally:
        s.stop()


def test_session_follows_another_configuration(cfg):
    c = cfg.replace(operator=cfg.operator.replace(finger_damping_n_s_per_m=12.0,
                                                  finger_stiffness_n_per_m=250.0))
    s = TrainerSession(sim_system(c, watchdog_s=2.0))
    assert s.finger_damping_n_s_per_m == 12.0 and s.finger_stiffness_n_per_m == 250.0
    assert s.guard.limit_n_per_m == pytest.approx(stiffness_guard(c).limit_n_per_m)
    assert "12 N s/m" in s.guard.source and "250 N/m" in s.guard.source


def test_session_refuses_a_case_above_the_guard_and_keeps_running(cfg):
    s = TrainerSession(sim_system(cfg, watchdog_s=2.0))
    lim = s.stiffness_limit_n_per_m
    assert lim == s.guard.limit_n_per_m == stiffness_guard(cfg).limit_n_per_m
    ok = _lump(0.5 * lim)
    s.set_tissue(ok)
    s.start()
    try:
        with pytest.raises(ParameterError, match=f"{lim / 1000:.3g} N/mm"):
            s.set_tissue(_lump(1.5 * lim))
        time.sleep(0.3)
        assert s.running and s.fault is None and s.tissue is ok
        assert s.controller.tissue is ok
    finally:
        s.stop()


def test_build_app_refuses_a_case_file_above_the_guard(cfg, tmp_path):
    from palpsim.ui.app import build_app
    c = _with_cap(cfg, 400.0)
    p = tmp_path / "stiff.toml"
    save_tissue(_lump(500.0), p)
    with pytest.raises(ParameterError, match=r"--case .*0\.4 N/mm"):
        build_app(config=c, case=p)
    # the default case (the paper's 2 N/mm lump) is not loaded, and the tabs are told why
    web = build_app(config=c)
    assert web.session.tissue is None
    assert len(web.notices) == 1 and "0.4 N/mm" in web.notices[0]
    assert web._init_message()["notices"] == list(web.notices)


def test_a_pointer_jump_to_the_edge_does_not_fault_the_light_finger(cfg):
    """The preset's light finger (no damping override) follows a pointer that jumps to the
    edge of the workspace without crossing the soft limit: the intent is rate-limited
    (an instant jump of the intent overshot to 23.04 mm > 23 mm and faulted)."""
    from palpsim.ui.session import FINGER_MAX_SPEED_M_PER_S

    s = TrainerSession(sim_system(cfg, watchdog_s=2.0))
    s.set_tissue(None)
    s.start()
    try:
        time.sleep(0.3)
        x_edge, _ = s.set_finger([1.0, 0.0])  # clamped to the finger limit
        assert x_edge == pytest.approx(s.finger_limit_m)
        peak, t_end = -1.0, time.monotonic() + x_edge / FINGER_MAX_SPEED_M_PER_S + 1.5
        while time.monotonic() < t_end:
            snap = s.snapshot()
            if snap is not None:
                peak = max(peak, float(snap["position_m"][0]))
            time.sleep(0.005)
        assert s.fault is None and s.running
        assert x_edge - 0.5e-3 < peak < s.finger_limit_m + 2e-3  # reached, inside the margin
    finally:
        s.stop()

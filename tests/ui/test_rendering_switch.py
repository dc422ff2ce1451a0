"""The trainer switches the rendering method: the guard follows it (issue 15)."""

import time

import pytest

from palpsim.assemble import sim_system
from palpsim.params import ParameterError, preset
from palpsim.tissue import Tissue, paper_lump
from palpsim.ui.guard import stiffness_guard
from palpsim.ui.session import TrainerSession

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def _lump(kn):
    d = paper_lump().to_dict()
    d["lumps"][0].update(name="a", normal_stiffness_n_per_m=kn)
    return Tissue.from_dict(d)


def _n_per_mm(k):
    return f"{k / 1000:.3g} N/mm"


def test_switching_the_method_moves_the_guard_and_the_controller():
    cfg = preset()
    s = TrainerSession(sim_system(cfg, watchdog_s=2.0))
    paper = s.guard.limit_n_per_m
    g = s.set_rendering("damped")
    assert g is s.guard and g.limit_n_per_m > 1.8 * paper
    damped_cfg = cfg.replace(rendering=cfg.rendering.replace(method="damped"))
    assert g.limit_n_per_m == stiffness_guard(damped_cfg).limit_n_per_m
    assert s.controller.config.rendering.method == "damped"  # not running: applied now
    assert "'damped' (contact damping 55 N s/m)" in g.source
    # the case editor: above the damped limit refused, naming it; between the two accepted
    with pytest.raises(ParameterError) as exc:
        s.set_tissue(_lump(1.2 * g.limit_n_per_m))
    assert _n_per_mm(g.limit_n_per_m) in str(exc.value) and "'damped'" in str(exc.value)
    s.set_tissue(_lump(4000.0))
    # back to the paper's law with a 4 N/mm lump in use: refused, nothing changes
    with pytest.raises(ParameterError) as exc:
        s.set_rendering("paper")
    msg = str(exc.value)
    assert msg.startswith("rendering 'paper' refused for the case in use: too stiff for this "
                          f"device: lower lump 'a' Kn to at most {_n_per_mm(paper)}.")
    assert "Why: lump 'a' Kn = 4 N/mm exceeds" in msg
    assert _n_per_mm(paper) in msg
    assert s.config.rendering.method == "damped" and s.guard is g
    assert s.controller.config.rendering.method == "damped"


def test_a_running_loop_takes_the_new_method_between_ticks():
    s = TrainerSession(sim_system(preset(), watchdog_s=2.0), tissue=_lump(1000.0))
    s.start()
    try:
        s.set_rendering("coupling")
        t_end = time.monotonic() + 5.0
        while s.controller.config.rendering.method != "coupling":
            assert time.monotonic() < t_end, "the loop never applied the method"
            time.sleep(0.01)
        time.sleep(0.2)
        assert s.running and s.fault is None
    finally:
        s.stop()


def test_a_controller_that_cannot_switch_is_refused():
    class Fixed:
        def __getattr__(self, name):
            raise AttributeError(name)

    s = TrainerSession(sim_system(preset(), watchdog_s=2.0))
    s.controller = Fixed()
    with pytest.raises(ParameterError, match="cannot switch its rendering method"):
        s.set_rendering("damped")
    assert s.config.rendering.method == "paper"


def test_each_methods_guard_says_what_it_rests_on():
    """passivity: the simulator's limit (nonlinear; here below the paper law's linear one,
    so a linear guard would admit lumps that oscillate); coupling: the cap, with the felt
    ceiling kc in its sentence."""
    s = TrainerSession(sim_system(preset(), watchdog_s=2.0))
    paper = s.guard_for("paper")
    passivity = s.guard_for("passivity")
    assert passivity.source.startswith("simulated stability limit of this configuration")
    assert passivity.stability_limit_n_per_m < paper.stability_limit_n_per_m
    with pytest.raises(ParameterError, match="the simulator's stability limit"):
        passivity.check(_lump(0.5 * paper.limit_n_per_m + 1000.0))
    coupling = s.guard_for("coupling")
    assert coupling.binding == "cap"
    assert "a lump is felt at most as stiff as kc" in coupling.source
    assert "stable up to the analysis' ceiling" in coupling.source
    assert s.guard_for("coupling") is coupling  # computed once

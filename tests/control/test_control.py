"""Controller behaviour: DOB disturbance rejection, anti-windup, compensation."""

import math

import numpy as np
import pytest

from palpsim.control import ForceController
from palpsim.control.dob import controller_consts, dob_command, dob_observe
from palpsim.device.sim import SimDevice
from palpsim.layout import CC_INV_KPN, CS_DHAT, CS_U_PREV, N_CONTROL_STATE
from palpsim.operator import Hold, Sinusoid
from palpsim.params import preset
from palpsim.simulate.run import simulate


def _dob_on_nominal_plant(disturbance_v, fd_n=2.0, n=200):
    """Discrete plant equal to the nominal model plus an input disturbance d[k]."""
    cfg = preset()
    ct = cfg.controller
    cc = controller_consts(cfg)[:, None]
    cs = np.zeros((1, N_CONTROL_STATE, 1))
    a = math.exp(-ct.control_period_s / ct.nominal_time_constant_s)
    bn = ct.nominal_gain_n_per_v * (1 - a)
    fg = 0.0
    out = []
    for k in range(n):
        dob_observe(cc, cs, 0, 0, fg)
        u = dob_command(cc, cs, 0, 0, fd_n)
        cs[0, CS_U_PREV, 0] = u
        fg = a * fg + bn * (u + disturbance_v[k])
        out.append(fg)
    return np.array(out), cfg


def test_dob_rejects_constant_disturbance():
    n = 200
    fg, _ = _dob_on_nominal_plant(np.full(n, 0.5), n=n)
    # without the observer a 0.5 V input disturbance would add Kpn * 0.5 = 14.5 N
    assert abs(fg[-1] - 2.0) < 1e-3
    assert abs(fg[-60:] - 2.0).max() < 1e-2


def test_dob_ramp_disturbance_leaves_bounded_error():
    """A ramp d = r t leaves a constant error of about Kpn r (Tq + Ts) instead of growing."""
    n = 400
    cfg = preset()
    ts = cfg.controller.control_period_s
    r = 1.0  # V/s
    fg, cfg = _dob_on_nominal_plant(r * ts * np.arange(n), n=n)
    ct = cfg.controller
    predicted = ct.nominal_gain_n_per_v * r * (ct.q_time_constant_s + ts)
    err = fg[-100:] - 2.0
    assert np.ptp(err) < 0.05 * predicted  # settled, not growing
    assert abs(err.mean()) == pytest.approx(predicted, rel=0.35)
    assert abs(err.mean()) < 1.5  # N: the error the issue states as acceptable


def test_unreachable_request_is_clamped_and_recovers_quickly():
    """30 N cannot be generated (the cylinder gives <= 15 N): the demand is clamped to the
    cylinder's range, so dropping to 2 N recovers within 0.15 s. (The valve does not
    saturate here; the D/A saturation is the next test's.)"""
    cfg = preset()

    def ref(t):
        return np.where(t < 1.0, 30.0, 2.0)[:, None] * np.ones(2)

    rec = simulate(cfg, 1.6, Hold(), force_reference=ref)
    fg = rec["generation_force_n"][:, 0]
    t = rec.time_s
    assert fg[(t > 0.6) & (t < 1.0)].max() < 15.5  # saturated, not beyond physics
    after = (t > 1.15) & (t < 1.6)
    assert np.all(np.abs(fg[after] - 2.0) < 0.4), fg[after]


def _apparent_mass_damping(cfg):
    rec = simulate(cfg, 3.0, Sinusoid(amplitude_m=0.005, frequency_hz=2.0, fade_in_s=0.3))
    w = rec.window(1.0)
    ts = cfg.controller.control_period_s
    v = w["velocity_m_per_s"][:, 0]
    acc = np.gradient(v, ts)
    f = w["operator_force_n"][:, 0] - cfg.operator.finger_mass_kg * acc  # force on the platform
    coef, *_ = np.linalg.lstsq(np.column_stack([acc, v]), f, rcond=None)
    return coef


def test_compensation_makes_the_platform_feel_lighter():
    """Each compensation term removes what it targets from the feel: m_hat lowers the
    apparent mass, b_hat the apparent damping. (Through the lagged force loop a
    velocity term b v(t - tau) also adds about b tau of mass: measured, not hidden.)"""
    cfg = preset()

    def with_comp(m_hat, b_hat):
        return cfg.replace(controller=cfg.controller.replace(
            mass_compensation_kg=m_hat, damping_compensation_n_s_per_m=b_hat))

    m_hat = cfg.mechanics.moving_mass_kg
    b_hat = cfg.mechanics.viscous_damping_n_s_per_m
    m_off, b_off = _apparent_mass_damping(with_comp(0.0, 0.0))
    m_mc, _ = _apparent_mass_damping(with_comp(m_hat, 0.0))
    _, b_bc = _apparent_mass_damping(with_comp(0.0, b_hat))
    assert m_mc < m_off - 0.5 * m_hat
    # the 5 Hz velocity filter (a design rule: compensate in the palpation band, roll off
    # before the contact mode) leaves part of b at the identification's frequencies:
    # measured 0.66 b_off with the calibrated preset, 0.0 would be full compensation
    assert b_bc < 0.75 * b_off


def _run_with_narrow_da(windup: bool):
    """ForceController on the simulated device with the D/A narrowed to 5 +- 0.03 V,
    12 N for 1 s then 2 N. ``windup`` = a broken variant whose observer is fed the
    command it computed instead of the one the D/A applied."""
    cfg = preset()
    cfg = cfg.replace(dac=cfg.dac.replace(min_voltage_v=4.97, max_voltage_v=5.03))
    dev, ctl = SimDevice(cfg), ForceController(cfg)
    dev.open()
    ts = cfg.controller.control_period_s
    ref = np.zeros(cfg.n_axes)
    t, volt, fg, u_prev = [], [], [], []
    for k in range(int(round(1.6 / ts))):
        ref[:] = 12.0 if k * ts < 1.0 else 2.0
        cmd = ctl.step(dev.read(), ref)
        if windup:
            cc, cs = ctl._cc, ctl._cs
            cs[:, CS_U_PREV, 0] = ctl.force_demand_n * cc[CC_INV_KPN, 0] - cs[:, CS_DHAT, 0]
        t.append(k * ts)
        volt.append(cmd.valve_voltage_v[0])
        fg.append(ctl.force_n[0])
        u_prev.append(ctl._cs[0, CS_U_PREV, 0])
        dev.write(cmd)
    return cfg, np.array(t), np.array(volt), np.array(fg), np.array(u_prev)


def test_anti_windup_with_the_da_saturated():
    """With the D/A saturated for a long stretch of the rise, the observer is fed the
    applied (clipped) command: the force settles on the request without overshoot and
    the command leaves the rail at the first tick after the request drops. A variant fed
    the computed command winds up: it overshoots by more than 1 N and holds the rail."""
    cfg, t, volt, fg, u_prev = _run_with_narrow_da(windup=False)
    vmax, vmin, vn = cfg.dac.max_voltage_v, cfg.dac.min_voltage_v, cfg.valve.neutral_voltage_v
    lsb = cfg.dac.lsb_v
    rise = (t > 0.05) & (t < 1.0)
    on_rail = np.abs(volt[rise] - vmax) <= lsb
    assert on_rail.mean() > 0.2  # saturated: the case the anti-windup exists for
    np.testing.assert_allclose(u_prev, volt - vn, atol=1e-12)  # the applied command
    phase1 = (t > 0.8) & (t < 1.0)
    assert np.all(np.abs(fg[phase1] - 12.0) < 0.1), fg[phase1]
    first_after = int(np.searchsorted(t, 1.0))
    assert volt[first_after] == pytest.approx(vmin, abs=lsb)

    _, _, volt_w, fg_w, _ = _run_with_narrow_da(windup=True)
    assert fg_w[phase1].max() > 13.0  # the broken variant overshoots ...
    assert np.all(np.abs(volt_w[first_after:first_after + 10] - vmax) <= 0.02)  # ... and holds


def test_a_new_tissue_keeps_the_arrays_a_running_loop_holds():
    """The trainer changes the case while the loop runs; the loop bound force_n, the
    reference and the command once: after set_tissue they must still be the live arrays
    (a reallocated workspace froze the trainer's force readout and its lump)."""
    from palpsim.device.sim import SimDevice
    from palpsim.tissue import paper_lump

    cfg = preset()
    ctl = ForceController(cfg)
    dev = SimDevice(cfg)
    dev.open()
    held_force, held_ref = ctl.force_n, ctl.reference_force_n
    cmd = ctl.step(dev.read())
    assert not np.any(held_ref)
    ctl.set_tissue(paper_lump())  # the platform is at the centre, inside the lump
    cmd2 = ctl.step(dev.read())
    assert cmd2 is cmd
    assert np.shares_memory(held_ref, ctl.reference_force_n)
    assert np.shares_memory(held_force, ctl.force_n)
    assert np.shares_memory(cmd.valve_voltage_v, ctl._out)
    # the platform starts inside the lump: the held reference shows its reaction force
    # (which then pushes the platform out)
    assert np.any(held_ref != 0.0)
    np.testing.assert_array_equal(held_ref, ctl.reference_force_n)


def test_a_tissue_changed_in_place_renders_all_its_lumps_and_only_them():
    """The compiled step visits only the lump rows in use (the padding is skipped). A case
    changed in place from three lumps to one and back must render exactly the lumps of the
    current case (a stale row count would drop a lump or keep an old one), checked against
    the pure-Python reference ``Tissue.force_n``."""
    from palpsim.messages import Measurement
    from palpsim.tissue import Lump, Sphere, Tissue

    centres = ((-0.012, 0.0), (0.0, 0.012), (0.012, -0.004))
    lumps = tuple(Lump(Sphere(c, 0.006), 1000.0 * (i + 1), 0.0, name=f"l{i}")
                  for i, c in enumerate(centres))
    three, one = Tissue(lumps=lumps), Tissue(lumps=lumps[2:])
    probes = [(cx + 0.002, cy - 0.001) for cx, cy in centres] + [(0.0, -0.02)]
    ctl = ForceController(preset())
    meas = Measurement(2)
    meas.data[:] = 0.0
    meas.data[0], meas.data[1] = 3.0e5, 2.0e5  # any pressures: fr does not depend on them
    seen = 0
    for tissue in (three, one, three, None, one):
        ctl.set_tissue(tissue)
        for p in probes:
            ctl.reset()  # first step after reset: zero velocity, so no contact damping
            meas.data[2] = p
            ctl.step(meas)
            want = tissue.force_n(p)[:2] if tissue is not None else np.zeros(2)
            np.testing.assert_allclose(ctl.reference_force_n, want, rtol=1e-12, atol=1e-12)
            seen += bool(np.any(want))
    assert seen == 3 + 1 + 3 + 0 + 1  # every probe inside a current lump felt it


def test_the_step_by_address_equals_the_array_kernel_as_arrays_come_and_go():
    """ForceController.step hands the kernel addresses it checked once per array. Against
    the array kernel (``controller_tick_packed``, which unboxes every array it is given)
    on its own copy of the workspace: a lump rendered, a reference switched on and off,
    the measurement coming in two alternating objects and a fresh one, a repacked
    workspace. A stale address (an old measurement, reference or workspace) differs."""
    from palpsim.control.dob import controller_tick_packed
    from palpsim.messages import Measurement
    from palpsim.tissue import paper_lump

    cfg = preset()
    ctl = ForceController(cfg, tissue=paper_lump())
    dev = SimDevice(cfg)
    dev.open()
    ws = ctl._ws.copy()
    refs = [np.array([0.5, -0.25]), np.array([-1.0, 2.0])]
    spare = [Measurement(2), Measurement(2)]
    for k in range(120):
        m = dev.read()
        src = spare[k % 2] if k % 3 else Measurement(2)
        src.data[:] = m.data
        ref = None if k % 4 == 0 else refs[(k // 4) % 2]
        ref_copy = np.zeros(2) if ref is None else ref.copy()
        if k == 60:  # a new workspace (as a tissue beyond the padded size makes one)
            ctl._pack(ctl._lumps.copy(), ctl._regions.copy())
        controller_tick_packed(ws, src.data.copy(), ref_copy)
        cmd = ctl.step(src, ref)
        np.testing.assert_array_equal(ctl._ws, ws)
        dev.write(cmd)
        refs[0] += 0.01  # the same reference object, changed in place, is read anew


def test_priming_computes_the_next_step_on_a_copy_and_leaves_the_controller_unchanged():
    """ForceController.prime runs the compiled tick on a scratch copy of the workspace with
    the last measurement and reference. Against a twin controller that is never primed,
    given the same measurements and references: the primed one's workspace stays equal
    bit for bit (a prime that wrote into the real state differs), and the scratch copy
    holds what the array kernel computes from the workspace before the prime (a prime
    that did nothing, or ran on other inputs, differs), also after the workspace grew."""
    from palpsim.control.dob import controller_tick_packed
    from palpsim.tissue import paper_lump

    cfg = preset()
    primed, twin = (ForceController(cfg, tissue=paper_lump()) for _ in range(2))
    primed.prime()  # before the first step: nothing to prime from
    assert not primed._scratch_at[0].any()
    dev = SimDevice(cfg)
    dev.open()
    ref = np.array([0.5, -0.25])
    last = last_r = None  # the measurement and reference of the step before
    for k in range(90):
        if k == 45:  # a larger workspace (a tissue beyond the padded size): a new scratch
            for c in (primed, twin):
                c._pack(np.vstack([c._lumps, np.zeros_like(c._lumps[:4])]), c._regions.copy())
        before = primed._ws.copy()
        if k:  # as in the loop: primed before the deadline, then the read and the step
            primed.prime()
            expect = before.copy()
            controller_tick_packed(expect, last.copy(), np.zeros(2) if last_r is None
                                   else last_r.copy())
            np.testing.assert_array_equal(primed._scratch_at[0], expect)
            np.testing.assert_array_equal(primed._ws, before)
        m = dev.read()
        r = None if k % 3 == 0 else ref
        cmd = primed.step(m, r)
        twin.step(m, r)
        np.testing.assert_array_equal(primed._ws, twin._ws)
        last, last_r = m.data.copy(), r
        ref += 0.01
        dev.write(cmd)


def test_the_priming_kernel_refuses_a_scratch_smaller_than_the_workspace():
    """``controller_prime_at`` copies as much as the workspace's header says: into a
    scratch too small it copies nothing and says so (False), and the memory after the
    scratch is untouched."""
    from palpsim.control.dob import controller_prime_at

    ctl = ForceController(preset())
    dev = SimDevice(preset())
    dev.open()
    m = dev.read()
    ctl.step(m)
    ws = ctl._ws
    buf = np.full(ws.size + 8, -7.0)
    ref = np.zeros(2)
    for size, done in ((ws.size - 1, False), (ws.size, True)):
        buf[:] = -7.0
        assert controller_prime_at(buf.ctypes.data, size, ws.ctypes.data, m.data.ctypes.data,
                                   ref.ctypes.data) is done
        assert (buf[ws.size:] == -7.0).all()
        assert bool((buf[:ws.size] == -7.0).all()) == (not done)


def test_the_step_refuses_arrays_it_cannot_hand_over_by_address():
    from palpsim.messages import Measurement
    from palpsim.params import ParameterError

    ctl = ForceController(preset())
    meas = Measurement(2)
    meas.data[:] = 0.0
    for bad in (np.zeros(3), np.zeros(2, np.float32), np.zeros(4)[::2], [0.0, 0.0]):
        with pytest.raises(ParameterError, match="force_reference_n"):
            ctl.step(meas, bad)
    meas.data = np.zeros((2, 5)).T  # right shape, not C-ordered
    with pytest.raises(ParameterError, match="meas.data"):
        ctl.step(meas)


def test_f64_at_without_the_compiler_is_a_view_of_the_same_memory(monkeypatch):
    """The NUMBA_DISABLE_JIT form of ``palpsim._jit.f64_at`` reads and writes the memory at
    the address, like the compiled one."""
    from numba import config

    from palpsim import _jit

    monkeypatch.setattr(config, "DISABLE_JIT", True)
    f64_at = _jit._make_f64_at()
    a = np.arange(6.0)
    v = f64_at(a.ctypes.data, (2, 3))
    np.testing.assert_array_equal(v, a.reshape(2, 3))
    v[1, 2] = -1.0
    assert a[5] == -1.0


_STEPS = """
import sys
import numpy as np
from palpsim.control import ForceController
from palpsim.messages import Measurement
from palpsim.params import preset
from palpsim.tissue import paper_lump
ctl = ForceController(preset(), tissue=paper_lump())
meas, ref = Measurement(2), np.array([0.3, -0.2])
out = []
for k in range(40):
    meas.data[:] = 0.0
    meas.data[0], meas.data[1] = 3.0e5 + 1e3 * k, 2.0e5
    meas.data[2] = (0.002 * np.sin(0.3 * k), -0.001 * k / 40)
    out.append(ctl.step(meas, ref if k % 2 else None).valve_voltage_v.copy())
    before = ctl._ws.copy()
    ctl.prime()  # its scratch voltage row: what the next step would command, same inputs
    assert np.array_equal(ctl._ws, before)
    row = (ctl._cmd.valve_voltage_v.ctypes.data - ctl._ws.ctypes.data) // 8
    out.append(ctl._scratch_at[0][row:row + 2].copy())
np.save(sys.argv[1], np.array(out))
"""


def test_the_step_without_the_compiler_equals_the_compiled_step(tmp_path):
    """Under NUMBA_DISABLE_JIT the step and the prime run the same code as plain Python
    (the addresses through ctypes views): the same commands as compiled, to rounding."""
    import os
    import subprocess
    import sys

    out = {}
    for name, jit_off in (("py", "1"), ("jit", "0")):
        path = tmp_path / f"{name}.npy"
        subprocess.run([sys.executable, "-c", _STEPS, str(path)], check=True, timeout=300,
                       env=dict(os.environ, NUMBA_DISABLE_JIT=jit_off))
        out[name] = np.load(path)
    assert np.ptp(out["jit"]) > 0.01  # the commands move
    np.testing.assert_allclose(out["py"], out["jit"], rtol=0, atol=1e-9)

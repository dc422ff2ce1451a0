import contextlib

import numpy as np
import pytest

from palpsim.control import ForceController
from palpsim.device.contract import Command, Device
from palpsim.device.sim import SimDevice
from palpsim.operator import Hold
from palpsim.params import ParameterError, in_series, preset
from palpsim.simulate.run import simulate

DEVICE_FACTORIES = [lambda: SimDevice(preset(), Hold()), lambda: SimDevice(preset())]


@pytest.mark.parametrize("make_device", DEVICE_FACTORIES)
def test_device_contract(make_device):
    with contextlib.closing(make_device()) as dev:
        assert isinstance(dev, Device)
        dev.open()
        m = dev.read()
        assert m.data.shape == (5, dev.n_axes)
        assert np.all(np.isfinite(m.head_pressure_pa))
        assert np.all(np.isfinite(m.position_m))
        assert np.all(np.isnan(m.force_sensor_n))  # the rig has no force sensor
        dev.write(Command.safe(dev.n_axes, dev.neutral_voltage_v))
        assert dev.read().time_s == pytest.approx(preset().controller.control_period_s)
        with pytest.raises(ParameterError):
            dev.write(Command(np.zeros(dev.n_axes + 1)))


def test_read_is_the_sensors_and_truth_is_separate():
    """A reading is what the rig's sensors give: the encoder quantised to its
    resolution, the pressure with the configured noise; ground truth is exact."""
    cfg = preset()
    dev = SimDevice(cfg, Hold())
    safe = Command.safe(dev.n_axes, dev.neutral_voltage_v)
    res = cfg.sensors.encoder_resolution_m
    dp, dx = [], []
    for _ in range(400):
        m = dev.read()
        truth = dev.truth()
        dp.append(m.head_pressure_pa - truth["head_pressure_pa"])
        dx.append(m.position_m - truth["position_m"])
        q = m.position_m / res
        np.testing.assert_allclose(q, np.round(q), atol=1e-6)  # on the encoder's grid
        dev.write(safe)
    dp, dx = np.array(dp), np.array(dx)
    assert np.all(np.abs(dx) <= res / 2 + 1e-12)  # quantisation, nothing more
    sd = dp.std(axis=0)
    np.testing.assert_allclose(sd, cfg.sensors.pressure_noise_pa, rtol=0.15)  # 400 draws
    assert np.all(np.abs(dp.mean(axis=0)) < 4 * cfg.sensors.pressure_noise_pa / 20)


def test_sim_device_with_controller_matches_kernel_simulation():
    """Running ForceController against SimDevice equals the kernel's closed loop
    (same dynamics; the noise streams differ, so compare settled values)."""
    cfg = preset()
    dev = SimDevice(cfg, Hold())
    ctl = ForceController(cfg)
    ref = np.zeros(2)
    fg = []
    for k in range(300):
        ref[:] = 3.0 if k >= 60 else 0.0
        dev.write(ctl.step(dev.read(), ref))
        fg.append(dev.truth()["generation_force_n"].copy())
    fg = np.array(fg)
    rec = simulate(cfg, 1.5, Hold(),
                   force_reference=lambda t: np.where(t >= 0.3, 3.0, 0.0)[:, None] * np.ones(2),
                   settle_s=0.0)
    np.testing.assert_allclose(fg[-50:].mean(0), rec["generation_force_n"][-50:].mean(0),
                               atol=0.1)
    assert fg[-50:].mean() == pytest.approx(3.0, abs=0.2)


def test_seeded_determinism():
    def run(seed):
        dev = SimDevice(preset(), Hold(), seed=seed)
        ctl = ForceController(preset())
        out = []
        for _ in range(50):
            m = dev.read()
            out.append(m.data.copy())
            dev.write(ctl.step(m))
        return np.array(out)

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_controller_rejects_too_stiff_tissue():
    from palpsim.tissue import paper_lump

    cfg = preset()
    stiff = paper_lump()
    lump = stiff.lumps[0]
    import dataclasses

    limit = cfg.controller.max_stiffness_n_per_m
    too = dataclasses.replace(lump, normal_stiffness_n_per_m=10 * limit)
    from palpsim.tissue import Tissue

    with pytest.raises(ParameterError):
        ForceController(cfg, Tissue([too]))
    ctl = ForceController(cfg, Tissue([too]), override_stiffness_limit=True)
    assert ctl.tissue.lumps[0].normal_stiffness_n_per_m == 10 * limit


def test_nan_command_is_refused_not_read_as_closed_loop():
    from palpsim.device.contract import DeviceError

    dev = SimDevice(preset(), Hold())
    with pytest.raises(DeviceError, match="finite"):
        dev.write(Command(np.array([np.nan, 5.0])))
    assert dev.time_s == 0.0  # nothing was advanced
    with pytest.raises(ParameterError, match="seed"):
        SimDevice(preset(), seed=-5)


@pytest.mark.parametrize("contact", ["rigid", "silicone"])
def test_optional_force_sensor_reads_the_operator_force(contact):
    """With the force sensor fitted, a gripping hand holding the platform against
    a 1 N generation force reads -1 N on that axis (and the recording of the
    kernel agrees), with the finger on the platform or on the silicone."""
    cfg = preset() if contact == "rigid" else in_series()
    cfg = cfg.replace(sensors=cfg.sensors.replace(force_sensor_noise_n=0.0))
    dev = SimDevice(cfg, Hold(), force_sensor=True)
    ctl = ForceController(cfg)
    ref = np.array([1.0, 0.0])
    for _ in range(200):  # 1 s: settled
        dev.write(ctl.step(dev.read(), ref))
    f = dev.read().force_sensor_n
    assert f[0] == pytest.approx(-1.0, abs=0.1)
    assert f[1] == pytest.approx(0.0, abs=0.1)
    rec = simulate(cfg, 1.0, Hold(), force_reference=lambda t: np.ones_like(t)[:, None] * ref,
                   settle_s=0.0)
    np.testing.assert_allclose(f, rec["force_sensor_n"][-1], atol=0.1)


def test_truth_intent_follows_a_scripted_operator():
    from palpsim.operator import Sinusoid

    cfg = preset()
    op = Sinusoid(amplitude_m=0.005, frequency_hz=2.0, fade_in_s=0.0)
    dev = SimDevice(cfg, op)
    for _ in range(25):  # 0.125 s: a quarter period, intent at its crest
        dev.write(Command.safe(2, dev.neutral_voltage_v))
    assert dev.truth()["intent_position_m"][0] == pytest.approx(0.005, rel=1e-6)


def test_force_sensor_under_the_silicone_follows_the_kernel_tick_by_tick():
    """The device's sensor read (device.sim.read_sensors, from the states the kernel
    scatters back after each tick) and the kernel's recording (simulate.kernel._record,
    from its block buffer) reach the silicone's force by two paths (both through
    plant.hifi.silicone_force_n): under a moving finger they agree at every tick, and
    differ from the rigid contact's."""
    from palpsim.operator import Sinusoid

    op = Sinusoid(amplitude_m=0.004, frequency_hz=3.0, fade_in_s=0.0)
    out = {}
    for contact, cfg in (("rigid", preset()), ("silicone", in_series())):
        cfg = cfg.replace(sensors=cfg.sensors.replace(force_sensor_noise_n=0.0))
        dev = SimDevice(cfg, op, force_sensor=True)
        ctl = ForceController(cfg)
        got = []
        for _ in range(100):
            m = dev.read()
            got.append(m.force_sensor_n.copy())
            dev.write(ctl.step(m, np.zeros(2)))
        rec = simulate(cfg, 0.5, op, settle_s=0.0)
        np.testing.assert_allclose(np.array(got), rec["force_sensor_n"][:100], atol=1e-6)
        out[contact] = np.array(got)
    assert np.max(np.abs(out["silicone"] - out["rigid"])) > 0.02

"""NI-DAQmx backend against a stand-in of nidaqmx that enforces the driver's rules.

The stand-in (fake_nidaqmx.py) is installed into ``sys.modules`` per test; the
last test runs against a real card and is skipped without one.
"""

from __future__ import annotations

import importlib
import math
import os
import sys
import tomllib

import fake_nidaqmx
import numpy as np
import pytest
from fake_nidaqmx import AcquisitionType, DaqError, EncoderType, TerminalConfiguration

from palpsim.device import nidaq_backend
from palpsim.device.contract import Command, Device, DeviceError
from palpsim.device.nidaq_backend import NidaqDevice
from palpsim.params import ParameterError, preset
from palpsim.params.rig import NidaqSection, RigConfig, dumps_rig, load_rig, loads_rig

N_TICKS = 100


@pytest.fixture
def cfg():
    return preset()


@pytest.fixture
def card(monkeypatch):
    c = fake_nidaqmx.FakeCard(devices={"Dev1": {"ai": 32, "ao": 4, "ctr": 4},
                                       "Dev2": {"ai": 16, "ao": 2, "ctr": 4}})
    return fake_nidaqmx.install(monkeypatch, c)


def opened(cfg, section=None, **kw) -> NidaqDevice:
    dev = NidaqDevice(cfg, section, **kw)
    dev.open()
    return dev


def neutral(cfg) -> list[float]:
    return [cfg.valve.neutral_voltage_v] * cfg.n_axes


HW_SOURCE = NidaqSection(sample_clock_source="/Dev1/PFI0")
HW_ONBOARD = NidaqSection(hardware_timed=True)


# -- tasks started once ------------------------------------------------------------------

@pytest.mark.parametrize("section", [None, HW_SOURCE, HW_ONBOARD],
                         ids=["on-demand", "hw-timed-pfi", "hw-timed-onboard"])
def test_tasks_start_once_in_open_and_ticks_never_stop_or_start_them(card, cfg, section):
    dev = opened(cfg, section)
    assert isinstance(dev, Device)
    assert len(card.tasks) == 4  # AI, one CI per encoder, AO
    calls_after_open = len(card.calls)
    for _ in range(N_TICKS):
        dev.read()
        dev.write(Command(np.array([4.0, 6.0])))
    ticks = card.calls[calls_after_open:]
    assert {m for _, m, _ in ticks} == {"read", "write"}
    for t in card.tasks:
        assert card.count("start", t) == 1 and card.count("stop", t) == 0
        assert t.is_running
    assert card.implicit_starts == 0
    ai, ci0, ci1, ao = (card.task_of(c) for c in ("Dev1/ai0", "Dev1/ctr0", "Dev1/ctr1",
                                                  "Dev1/ao0"))
    for t in (ai, ci0, ci1):
        assert card.count("read", t) == N_TICKS
    assert card.count("write", ao) == N_TICKS + 1  # + neutral in open
    assert card.outputs == {"Dev1/ao0": 4.0, "Dev1/ao1": 6.0}
    dev.close()


def test_open_writes_neutral_right_after_the_valve_task_starts(card, cfg):
    dev = opened(cfg)
    ao = card.task_of("Dev1/ao0")
    log = [(t, m) for t, m, _ in card.calls]
    i = log.index((ao.name, "start"))
    assert log[i + 1] == (ao.name, "write")
    assert card.calls[i + 1][2]["data"] == neutral(cfg)
    # the valves run before anything else starts: their outputs are safe first
    assert [m for t, m in log[:i] if m == "start"] == []
    dev.close()


def test_hardware_timing_clocks_ai_and_ao_at_the_control_rate(card, cfg):
    dev = opened(cfg, HW_SOURCE)
    timed = [(t, kw) for t, m, kw in card.calls if m == "cfg_samp_clk_timing"]
    ai, ao = card.task_of("Dev1/ai0"), card.task_of("Dev1/ao0")
    assert [t for t, _ in timed] == [ai.name, ao.name]
    for _, kw in timed:
        assert kw["rate"] == pytest.approx(1.0 / cfg.controller.control_period_s)
        assert kw["source"] == "/Dev1/PFI0"
        assert kw["sample_mode"] is AcquisitionType.HW_TIMED_SINGLE_POINT
    assert dev.hardware_timed
    dev.close()


def test_onboard_hardware_clock_and_on_demand(card, cfg):
    dev = opened(cfg, HW_ONBOARD)
    assert {kw["source"] for _, m, kw in card.calls if m == "cfg_samp_clk_timing"} == {""}
    dev.close()
    card.calls.clear()
    dev = opened(cfg)
    assert card.count("cfg_samp_clk_timing") == 0 and not dev.hardware_timed
    dev.close()


# -- channel map and scales ---------------------------------------------------------------

MAP = NidaqSection(
    head_pressure=["Dev2/ai3", "Dev2/ai7"], rod_pressure=["Dev2/ai0", "Dev2/ai1"],
    acceleration=["Dev2/ai10", "Dev2/ai11"], force_sensor=["Dev2/ai14", "Dev2/ai15"],
    encoder=["Dev2/ctr2", "Dev2/ctr3"], valve=["Dev2/ao1", "Dev2/ao0"],
    ai_terminal_config="DIFF", ai_min_v=-5.0, ai_max_v=5.0, encoder_m_per_tick=2.5e-6,
    pressure_pa_per_v=200e3, pressure_offset_v=0.5, atmospheric_pressure_pa=100e3,
    accel_m_per_s2_per_v=4.0, accel_offset_v=1.0, force_n_per_v=3.0, force_offset_v=-0.5)


def _added(card, method):
    return [kw for _, m, kw in card.calls if m == method]


def test_the_channel_map_reaches_the_add_chan_calls(card, cfg):
    dev = opened(cfg, MAP)
    ai = _added(card, "add_ai_voltage_chan")
    assert [kw["physical_channel"] for kw in ai] == [
        *MAP.head_pressure, *MAP.rod_pressure, *MAP.acceleration, *MAP.force_sensor]
    assert all(kw["terminal_config"] is TerminalConfiguration.DIFF for kw in ai)
    assert {(kw["min_val"], kw["max_val"]) for kw in ai} == {(-5.0, 5.0)}
    ci = _added(card, "add_ci_lin_encoder_chan")
    assert [kw["physical_channel"] for kw in ci] == MAP.encoder
    assert all(kw["decoding_type"] is EncoderType.X_4 and kw["dist_per_pulse"] == 2.5e-6
               for kw in ci)
    ao = _added(card, "add_ao_voltage_chan")
    assert [kw["physical_channel"] for kw in ao] == MAP.valve
    assert {(kw["min_val"], kw["max_val"]) for kw in ao} == {
        (cfg.dac.min_voltage_v, cfg.dac.max_voltage_v)}
    assert not any(ch.startswith("dev1") for ch in card.reserved)
    dev.write(Command(np.array([3.0, 7.0])))
    assert card.outputs == {"Dev2/ao1": 3.0, "Dev2/ao0": 7.0}  # axis order = map order
    dev.close()


def test_scales_and_homing_offset_give_si_values(card, cfg):
    offsets = [0.012, -0.004]
    dev = opened(cfg, MAP, position_offset_m=offsets)
    v = {"Dev2/ai3": 2.5, "Dev2/ai7": 4.0, "Dev2/ai0": 0.5, "Dev2/ai1": 1.5,
         "Dev2/ai10": 1.0, "Dev2/ai11": 3.5, "Dev2/ai14": 1.5, "Dev2/ai15": -0.5}
    card.voltages.update(v)
    card.encoder_ticks.update({"Dev2/ctr2": 4800, "Dev2/ctr3": -1600})
    m = dev.read()
    np.testing.assert_allclose(m.head_pressure_pa, [(2.5 - 0.5) * 200e3 + 100e3,
                                                    (4.0 - 0.5) * 200e3 + 100e3])
    np.testing.assert_allclose(m.rod_pressure_pa, [100e3, 1.0 * 200e3 + 100e3])
    np.testing.assert_allclose(m.acceleration_m_per_s2, [0.0, 2.5 * 4.0])
    np.testing.assert_allclose(m.force_sensor_n, [2.0 * 3.0, 0.0])
    # raw 4800 * 2.5 um = 12 mm is mid-stroke on axis 0: x = 0 there
    np.testing.assert_allclose(m.position_m, [0.0, -1600 * 2.5e-6 + 0.004], atol=1e-15)
    dev.close()


def test_no_force_sensor_reads_nan_and_no_homing_means_raw_position(card, cfg):
    dev = opened(cfg)
    card.encoder_ticks.update({"Dev1/ctr0": 100, "Dev1/ctr1": -200})
    m = dev.read()
    assert np.isnan(m.force_sensor_n).all()
    np.testing.assert_allclose(m.position_m, [100e-5, -200e-5])
    assert card.count("add_ai_voltage_chan") == 3 * cfg.n_axes
    dev.close()


def test_time_stamps_are_host_time_since_open_and_strictly_increasing(card, cfg, monkeypatch):
    now = [100.0]
    monkeypatch.setattr(nidaq_backend, "_clock", lambda: now[0])
    dev = opened(cfg)
    stamps = [dev.read().time_s for _ in range(3)]  # a clock that does not move
    assert stamps[0] == 0.0 and stamps[0] < stamps[1] < stamps[2]
    now[0] = 100.25
    assert dev.read().time_s == pytest.approx(0.25)
    dev.close()


# -- strict construction ----------------------------------------------------------------

@pytest.mark.parametrize("key, channels", [
    ("head_pressure", ["Dev1/ai0"]),
    ("rod_pressure", ["Dev1/ai2", "Dev1/ai3", "Dev1/ai9"]),
    ("acceleration", []),
    ("encoder", ["Dev1/ctr0"]),
    ("valve", ["Dev1/ao0", "Dev1/ao1", "Dev1/ao2"]),
    ("force_sensor", ["Dev1/ai6"]),  # 1 force channel on 2 axes
    ("force_sensor", ["Dev1/ai6", "Dev1/ai7", "Dev1/ai8"]),
])
def test_wrong_channel_counts_raise_naming_the_key(cfg, key, channels):
    section = NidaqSection(**{key: channels})
    with pytest.raises(DeviceError, match=rf"^nidaq\.{key}: needs") as err:
        NidaqDevice(cfg, section)
    assert "\n" not in str(err.value)


def test_a_channel_listed_twice_is_refused(cfg):
    with pytest.raises(DeviceError, match=r"nidaq\.force_sensor: channel 'Dev1/ai0' .* "
                                          r"nidaq\.head_pressure"):
        NidaqDevice(cfg, NidaqSection(force_sensor=["Dev1/ai0", "Dev1/ai7"]))


@pytest.mark.parametrize("offsets", [[0.01], [0.0, 0.0, 0.0], [math.nan, 0.0],
                                     [0.0, math.inf], ["a", "b"], None])
def test_position_offset_is_empty_or_one_finite_value_per_axis(cfg, offsets):
    with pytest.raises(DeviceError, match=r"^position_offset_m: "):
        NidaqDevice(cfg, position_offset_m=offsets)


def test_channels_must_be_a_section(cfg):
    with pytest.raises(DeviceError, match="NidaqSection"):
        NidaqDevice(cfg, {"valve": ["Dev1/ao0"]})


def test_the_assemble_call_keeps_working(card, cfg):
    from palpsim.assemble import open_device

    dev = open_device("nidaq", cfg)
    assert isinstance(dev, NidaqDevice) and dev.channels == NidaqSection()
    dev.open()
    dev.close()


# -- failures ---------------------------------------------------------------------------

def _all_closed_once(card):
    for t in card.tasks:
        assert t.is_closed, t.name
        assert card.count("close", t) == 1, t.name
    assert card.reserved == {}


@pytest.mark.parametrize("method, channel, section", [
    ("add_ai_voltage_chan", "Dev1/ai4", None),
    ("add_ci_lin_encoder_chan", "Dev1/ctr1", None),
    ("add_ao_voltage_chan", "Dev1/ao1", None),
    ("cfg_samp_clk_timing", "Dev1/ao0", HW_SOURCE),
    ("start", "Dev1/ao0", None),
    ("start", "Dev1/ctr1", None),
    ("start", "Dev1/ai0", HW_SOURCE),
    ("write", "Dev1/ao0", None),
])
def test_open_failure_closes_what_was_created(card, cfg, method, channel, section):
    card.fail_next(method, channel)
    dev = NidaqDevice(cfg, section)
    with pytest.raises(DeviceError, match=rf"^nidaq: open failed \(injected failure of "
                                          rf"{method}\)$"):
        dev.open()
    assert card.tasks
    _all_closed_once(card)
    ao_ran = (method, channel) not in {("start", "Dev1/ao0")} and not method.startswith(
        ("add_", "cfg_"))
    if ao_ran:  # the valves were driven: they are left at neutral
        assert card.outputs == dict(zip(["Dev1/ao0", "Dev1/ao1"], neutral(cfg), strict=True))
    else:       # a valve task that never ran is not written to
        assert card.count("write") == 0
    with pytest.raises(DeviceError, match="not open"):
        dev.read()
    dev.close()  # still idempotent
    assert all(card.count("close", t) == 1 for t in card.tasks)
    dev.open()  # the card is free again
    dev.close()


def test_a_channel_that_does_not_exist_fails_open_and_closes_the_rest(card, cfg):
    dev = NidaqDevice(cfg, NidaqSection(encoder=["Dev1/ctr0", "Dev1/ctr9"]))
    with pytest.raises(DeviceError, match="does not exist"):
        dev.open()
    assert len(card.tasks) == 3  # AI, ctr0, ctr9; the AO task was never created
    _all_closed_once(card)
    assert card.outputs == {}  # nothing was written to valves never configured


def test_a_second_device_on_the_same_channels_gets_resource_reserved(card, cfg):
    first = opened(cfg)
    second = NidaqDevice(cfg)
    with pytest.raises(DeviceError, match="resource is reserved"):
        second.open()
    second_tasks = card.tasks[4:]
    assert second_tasks and all(t.is_closed for t in second_tasks)
    first.read()
    first.write(Command(np.array([5.0, 5.0])))
    first.close()


def test_read_and_write_failures_are_device_errors(card, cfg):
    dev = opened(cfg)
    card.fail_next("read", "Dev1/ctr1")
    with pytest.raises(DeviceError, match="^nidaq: read failed"):
        dev.read()
    card.fail_next("write", "Dev1/ao0")
    with pytest.raises(DeviceError, match="^nidaq: write failed"):
        dev.write(Command(np.array([5.0, 5.0])))
    dev.read()
    dev.close()


def test_missing_nidaqmx_package_gives_device_error(cfg, monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # import nidaqmx -> ImportError
    dev = NidaqDevice(cfg)
    with pytest.raises(DeviceError, match="nidaqmx package is not installed"):
        dev.open()
    dev.close()


def test_read_and_write_before_open_raise(cfg):
    dev = NidaqDevice(cfg)
    with pytest.raises(DeviceError, match="not open"):
        dev.read()
    with pytest.raises(DeviceError, match="not open"):
        dev.write(Command.safe(2))


# -- write and close -------------------------------------------------------------------

@pytest.mark.parametrize("bad", [[math.nan, 5.0], [5.0, math.inf], [5.0], [5.0, 5.0, 5.0],
                                 [1 + 2j, 5.0], ["5", "5"], [True, False]])
def test_a_refused_command_writes_neutral(card, cfg, bad):
    dev = opened(cfg)
    dev.write(Command(np.array([2.0, 8.0])))
    with pytest.raises(DeviceError, match="command refused, valves to neutral"):
        dev.write(Command(np.array(bad)))
    assert card.outputs == dict(zip(["Dev1/ao0", "Dev1/ao1"], neutral(cfg), strict=True))
    dev.close()


def test_write_clips_to_the_da_range(card, cfg):
    dev = opened(cfg)
    dev.write(Command(np.array([-3.0, 20.0])))
    assert card.outputs == {"Dev1/ao0": cfg.dac.min_voltage_v, "Dev1/ao1": cfg.dac.max_voltage_v}
    dev.close()


@pytest.mark.parametrize("section", [None, HW_SOURCE], ids=["on-demand", "hw-timed"])
def test_close_writes_neutral_stops_and_closes_every_task_once(card, cfg, section):
    dev = opened(cfg, section)
    dev.write(Command(np.array([1.0, 9.0])))
    ao = card.task_of("Dev1/ao0")
    n_calls = len(card.calls)
    dev.close()
    closing = card.calls[n_calls:]
    assert closing[0][:2] == (ao.name, "write") and closing[0][2]["data"] == neutral(cfg)
    assert list(card.outputs.values()) == neutral(cfg)
    if section is not None:  # the neutral value is generated at the next clock edge
        assert closing[1][:2] == (ao.name, "wait_for_next_sample_clock")
    for t in card.tasks:
        assert card.count("stop", t) == 1 and card.count("close", t) == 1
        assert card.calls.index((t.name, "stop", {})) < card.calls.index((t.name, "close", {}))
    _all_closed_once(card)
    n_calls = len(card.calls)
    dev.close()
    assert len(card.calls) == n_calls
    with pytest.raises(DeviceError, match="not open"):
        dev.write(Command.safe(2))


# -- the rig file ------------------------------------------------------------------------

def test_the_nidaq_section_round_trips_through_the_rig_file():
    rig = RigConfig(nidaq=MAP.model_copy(update={"sample_clock_source": "/Dev2/PFI3"}))
    back = loads_rig(tomllib.loads(dumps_rig(rig)))
    assert back == rig and back.nidaq.is_hardware_timed


@pytest.mark.parametrize("table, key", [
    ({"ai_min_v": 2.0, "ai_max_v": 2.0}, "rig.nidaq.ai_max_v"),
    ({"hardware_timed": 1}, "rig.nidaq.hardware_timed"),
    ({"ai_terminal_config": "single"}, "rig.nidaq.ai_terminal_config"),
    ({"sample_clock_source": "/Dev1/PFI0 "}, "rig.nidaq.sample_clock_source"),
])
def test_the_nidaq_section_is_strict(table, key):
    with pytest.raises(ParameterError, match=rf"^{key}: "):
        loads_rig({"nidaq": table})


# -- the stand-in enforces the driver's rules ----------------------------------------------

def test_the_fake_enforces_the_rules_the_backend_relies_on(card, monkeypatch):
    import nidaqmx
    from nidaqmx.constants import AcquisitionType as AT

    assert nidaqmx.errors.DaqError is DaqError
    one, many = nidaqmx.Task(), nidaqmx.Task()
    one.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-10.0, max_val=10.0)
    many.ai_channels.add_ai_voltage_chan("Dev1/ai1:3", min_val=-10.0, max_val=10.0)
    card.voltages.update({"Dev1/ai0": 1.5, "Dev1/ai2": 20.0})
    assert one.read() == 1.5                       # one channel: a float
    assert many.read() == [0.0, 10.0, 0.0]         # k channels: k floats, saturated
    assert card.implicit_starts == 2               # on demand, not started: start/stop
    many.start()
    with pytest.raises(DaqError) as err:           # channels only before start
        many.ai_channels.add_ai_voltage_chan("Dev1/ai4")
    assert err.value.error_code == fake_nidaqmx.TASK_RUNNING
    clash = nidaqmx.Task()
    clash.ai_channels.add_ai_voltage_chan("Dev1/ai2")
    with pytest.raises(DaqError) as err:           # one physical channel, two tasks
        clash.start()
    assert err.value.error_code == fake_nidaqmx.RESOURCE_RESERVED
    many.stop()
    clash.start()                                  # released at stop
    hw = nidaqmx.Task()
    hw.ai_channels.add_ai_voltage_chan("Dev1/ai5")
    hw.timing.cfg_samp_clk_timing(1000.0, sample_mode=AT.HW_TIMED_SINGLE_POINT)
    with pytest.raises(DaqError, match="never started"):
        hw.read()
    with pytest.raises(AttributeError):            # enums, not strings
        nidaqmx.Task().ai_channels.add_ai_voltage_chan("Dev1/ai6", terminal_config="RSE")
    ctr = nidaqmx.Task()
    ctr.ci_channels.add_ci_lin_encoder_chan("Dev1/ctr0", dist_per_pulse=1e-6)
    with pytest.raises(DaqError, match="one counter"):
        ctr.ci_channels.add_ci_lin_encoder_chan("Dev1/ctr1")
    with pytest.raises(DaqError, match="does not exist"):
        nidaqmx.Task().ao_channels.add_ao_voltage_chan("Dev1/ai0")
    ao = nidaqmx.Task()
    ao.ao_channels.add_ao_voltage_chan("Dev1/ao0:1", min_val=0.0, max_val=10.0)
    with pytest.raises(DaqError, match="auto_start=False"):
        ao.write([1.0, 2.0], auto_start=False)
    ao.start()
    for bad in ([1.0], [1.0, 11.0], [1.0, math.nan]):
        with pytest.raises(DaqError):
            ao.write(bad, auto_start=False)
    ao.write([1.0, 2.0], auto_start=False)
    assert card.outputs == {"Dev1/ao0": 1.0, "Dev1/ao1": 2.0}
    ao.close()
    with pytest.raises(DaqError) as err:
        ao.write([1.0, 2.0])
    assert err.value.error_code == fake_nidaqmx.INVALID_TASK


# -- a real card ----------------------------------------------------------------------

def _real_card_present() -> bool:
    """The real nidaqmx imports and sees a device (checked at collection: no fake yet)."""
    try:
        nidaqmx = importlib.import_module("nidaqmx")
        return len(nidaqmx.system.System.local().devices) > 0
    except Exception:  # noqa: BLE001 - no package, no driver, no card
        return False


@pytest.mark.hardware
@pytest.mark.skipif(not _real_card_present(), reason="needs nidaqmx and an NI-DAQmx card")
def test_open_read_write_neutral_close_on_a_real_card(cfg):
    """Supply pressure OFF. Channel map from the rig file in $PALPSIM_RIG (else defaults)."""
    rig = load_rig(os.environ.get("PALPSIM_RIG") or None)
    dev = NidaqDevice(cfg, rig.nidaq, position_offset_m=rig.homing.position_offset_m)
    dev.open()
    try:
        for _ in range(10):
            m = dev.read()
            assert np.isfinite(m.head_pressure_pa).all() and np.isfinite(m.position_m).all()
            dev.write(Command.safe(cfg.n_axes, cfg.valve.neutral_voltage_v))
    finally:
        dev.close()
    dev.close()


def test_the_rig_file_reaches_the_nidaq_device_through_open_device(card, cfg, tmp_path):
    """`--rig FILE` -> palpsim.assemble.open_device: the [nidaq] channel map and the
    [homing] offsets are what the device opens and reports with."""
    from palpsim.assemble import open_device
    from palpsim.params.rig import dumps_rig, load_rig, loads_rig

    f = tmp_path / "rig.toml"
    f.write_text(dumps_rig(loads_rig({"nidaq": MAP.model_dump(),
                                      "homing": {"position_offset_m": [0.012, -0.004]}})))
    dev = open_device("nidaq", cfg, rig=load_rig(f))
    dev.open()
    card.encoder_ticks.update({"Dev2/ctr2": 4800, "Dev2/ctr3": -1600})
    np.testing.assert_allclose(dev.read().position_m, [0.0, -1600 * 2.5e-6 + 0.004],
                               atol=1e-15)
    assert dev.channels == MAP
    dev.close()

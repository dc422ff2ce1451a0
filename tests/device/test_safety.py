"""SafetySupervisor: every fault cause leads to the safe state with the right cause;
latching; reset; the wrapper satisfies the Device contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpsim.device.contract import Command, Device, DeviceError, Measurement
from palpsim.device.safety import Fault, FaultCause, SafetyLimits, SafetySupervisor
from palpsim.layout import ACCELERATION, FORCE_SENSOR, HEAD_PRESSURE, POSITION, ROD_PRESSURE
from palpsim.params import DeviceConfig, ParameterError

LIMITS = SafetyLimits()
P2 = 301325.0
# Head pressure giving fg = 0 with the default areas.
P1_ZERO = (P2 * LIMITS.annulus_area_m2 + LIMITS.atmospheric_pressure_pa * LIMITS.rod_area_m2) \
    / LIMITS.head_area_m2


class FakeDevice:
    """Returns a settable sample; records every command; can be told to fail."""

    def __init__(self, n_axes: int = 2, neutral_voltage_v: float = 5.0) -> None:
        self.n_axes = n_axes
        self.neutral_voltage_v = neutral_voltage_v
        self.m = Measurement(n_axes)
        self.m.data[HEAD_PRESSURE] = P1_ZERO
        self.m.data[ROD_PRESSURE] = P2
        self.m.data[POSITION] = 0.0
        self.m.data[ACCELERATION] = 0.0
        self.writes: list[np.ndarray] = []
        self.fail_read = False
        self.fail_write = False
        self.opened = self.closed = False

    def open(self) -> None:
        self.opened = True

    def read(self) -> Measurement:
        if self.fail_read:
            raise DeviceError("DAQ timeout")
        return self.m

    def write(self, command: Command) -> None:
        if self.fail_write:
            raise DeviceError("DAQ refused the command")
        self.writes.append(np.array(command.valve_voltage_v, copy=True))

    def close(self) -> None:
        self.closed = True

    @property
    def last(self) -> np.ndarray:
        return self.writes[-1]


def make(**limit_overrides):
    dev = FakeDevice()
    sup = SafetySupervisor(dev, SafetyLimits(**limit_overrides) if limit_overrides else LIMITS)
    sup.open()
    return dev, sup


def assert_safe(dev: FakeDevice, sup: SafetySupervisor, cause: FaultCause) -> Fault:
    assert sup.faulted
    assert sup.fault.cause is cause, sup.fault
    assert "\n" not in sup.fault.message
    np.testing.assert_array_equal(dev.last, [5.0, 5.0])  # valve at neutral
    # Latched: a valid command is replaced by the safe one.
    sup.write(Command(np.array([7.0, 3.0])))
    np.testing.assert_array_equal(dev.last, [5.0, 5.0])
    return sup.fault


def test_supervisor_is_a_device_and_passes_normal_traffic():
    dev, sup = make()
    assert isinstance(sup, Device)
    assert sup.unwrapped is dev and dev.opened
    for k in range(10):
        sup.tick(k * 0.005)
        m = sup.read()
        assert m is dev.m
        sup.write(Command(np.array([5.1, 4.9])))
    assert not sup.faulted and sup.fault is None
    np.testing.assert_array_equal(dev.last, [5.1, 4.9])
    sup.close()
    assert dev.closed
    np.testing.assert_array_equal(dev.last, [5.0, 5.0])


@pytest.mark.parametrize("row, value, cause", [
    (HEAD_PRESSURE, math.nan, FaultCause.SENSOR_NAN),
    (ROD_PRESSURE, math.nan, FaultCause.SENSOR_NAN),
    (POSITION, math.nan, FaultCause.SENSOR_NAN),
    (ACCELERATION, math.nan, FaultCause.SENSOR_NAN),
    (HEAD_PRESSURE, 2e6, FaultCause.SENSOR_RANGE),
    (ROD_PRESSURE, 1e3, FaultCause.SENSOR_RANGE),
    (HEAD_PRESSURE, math.inf, FaultCause.SENSOR_RANGE),
    (POSITION, 0.5, FaultCause.SENSOR_RANGE),
    (FORCE_SENSOR, math.inf, FaultCause.SENSOR_RANGE),
    (ACCELERATION, 2147.483647, FaultCause.SENSOR_RANGE),  # the int32 wire maximum
    (ACCELERATION, 1e300, FaultCause.SENSOR_RANGE),
    (ACCELERATION, -math.inf, FaultCause.SENSOR_RANGE),
    (HEAD_PRESSURE, P1_ZERO + 16.0 / LIMITS.head_area_m2, FaultCause.FORCE_LIMIT),
    (ROD_PRESSURE, P2 + 16.0 / LIMITS.annulus_area_m2, FaultCause.FORCE_LIMIT),
])
def test_sensor_faults(row, value, cause):
    dev, sup = make()
    sup.read()
    assert not sup.faulted
    dev.m.data[row, 1] = value
    sup.read()  # never raises
    fault = assert_safe(dev, sup, cause)
    assert fault.tick == 2
    assert "[1]" in fault.message


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_stroke_soft_limit(direction):
    dev, sup = make()
    for k in range(25):  # 1 mm per tick: no jump fault
        dev.m.data[POSITION, 1] = direction * k * 1e-3
        sup.read()
        assert sup.faulted == (k * 1e-3 > LIMITS.soft_limit_m)
    fault = assert_safe(dev, sup, FaultCause.STROKE_LIMIT)
    assert fault.tick == 25 and "position_m[1]" in fault.message


def test_nan_force_sensor_means_absent_and_is_fine():
    dev, sup = make()
    dev.m.data[FORCE_SENSOR] = math.nan
    sup.read()
    assert not sup.faulted


def test_position_jump():
    dev, sup = make(soft_limit_m=0.023)
    dev.m.data[POSITION, 0] = -0.010
    sup.read()
    dev.m.data[POSITION, 0] = -0.006  # 4 mm: plausible
    sup.read()
    assert not sup.faulted
    dev.m.data[POSITION, 0] = 0.002  # 8 mm in one tick
    sup.read()
    assert_safe(dev, sup, FaultCause.POSITION_JUMP)


def test_force_limit_ticks_filters_single_spikes():
    dev, sup = make(force_limit_ticks=3)
    high = P1_ZERO + 16.0 / LIMITS.head_area_m2
    for value in (high, P1_ZERO, high, high):
        dev.m.data[HEAD_PRESSURE, 0] = value
        sup.read()
    assert not sup.faulted
    sup.read()
    assert sup.fault.cause is FaultCause.FORCE_LIMIT


@pytest.mark.parametrize("volts, text", [
    ([math.nan, 5.0], "is NaN"),
    ([5.0, 10.5], "outside [0, 10] V"),
    ([-0.1, 5.0], "outside"),
    ([5.0, 5.0, 5.0], "shape (2,)"),
])
def test_invalid_command(volts, text):
    dev, sup = make()
    sup.write(Command(np.array(volts)))
    fault = assert_safe(dev, sup, FaultCause.COMMAND_INVALID)
    assert text in fault.message
    # The invalid command never reached the device.
    assert all(w.shape == (2,) and np.all(np.isfinite(w)) for w in dev.writes)


def test_command_at_the_range_edges_is_valid():
    dev, sup = make()
    sup.write(Command(np.array([0.0, 10.0])))
    assert not sup.faulted


def test_watchdog():
    dev, sup = make(watchdog_timeout_s=0.02)
    t = 0.0
    for _ in range(5):
        sup.tick(t)
        sup.read()
        t += 0.005
    assert not sup.faulted
    # The loop keeps ticking but reads stop succeeding (e.g. garbage values).
    assert not sup.tick(t + 0.015)
    assert sup.tick(t + 0.03)  # 0.035 s since the last good read
    fault = assert_safe(dev, sup, FaultCause.WATCHDOG)
    assert fault.time_s == pytest.approx(t + 0.03)
    assert "no successful read" in fault.message


def test_watchdog_on_a_stalled_loop():
    dev, sup = make(watchdog_timeout_s=0.02)
    sup.tick(0.0)
    sup.read()
    assert not sup.check_watchdog(0.01)
    assert sup.check_watchdog(0.5)
    assert sup.fault.cause is FaultCause.WATCHDOG


@pytest.mark.parametrize("where", ["read", "write", "open"])
def test_device_error_becomes_a_fault_and_is_reraised(where):
    dev = FakeDevice()
    sup = SafetySupervisor(dev, LIMITS)
    if where == "open":
        dev.open = lambda: (_ for _ in ()).throw(DeviceError("no such device"))
        with pytest.raises(DeviceError):
            sup.open()
    elif where == "read":
        sup.open()
        dev.fail_read = True
        with pytest.raises(DeviceError, match="DAQ timeout"):
            sup.read()
    else:
        sup.open()
        sup.write(Command(np.array([5.0, 5.0])))
        dev.fail_write = True
        with pytest.raises(DeviceError, match="refused"):
            sup.write(Command(np.array([6.0, 5.0])))
        assert sup.fault.cause is FaultCause.DEVICE_ERROR
        assert not sup.fault.safe_command_sent
        dev.fail_write = False
    dev.fail_read = False
    assert_safe(dev, sup, FaultCause.DEVICE_ERROR)


def test_first_fault_is_kept_and_reads_continue():
    dev, sup = make()
    dev.m.data[POSITION, 0] = 0.024
    sup.read()
    assert sup.fault.cause is FaultCause.STROKE_LIMIT
    dev.m.data[HEAD_PRESSURE, 0] = math.nan
    m = sup.read()
    assert m is dev.m  # the controller still gets samples
    assert sup.fault.cause is FaultCause.STROKE_LIMIT


def test_reset_clears_the_latch():
    dev, sup = make()
    dev.m.data[POSITION, 0] = 0.024
    sup.read()
    assert_safe(dev, sup, FaultCause.STROKE_LIMIT)
    dev.m.data[POSITION, 0] = 0.0  # the operator moves the platform back
    cleared = sup.reset_fault()
    assert cleared.cause is FaultCause.STROKE_LIMIT
    assert not sup.faulted and sup.fault is None
    sup.read()  # no jump fault although the position moved 24 mm since the last sample
    assert not sup.faulted
    sup.write(Command(np.array([6.0, 4.0])))
    np.testing.assert_array_equal(dev.last, [6.0, 4.0])
    assert sup.reset_fault() is None


def test_reset_while_the_condition_persists_faults_again():
    dev, sup = make()
    dev.m.data[POSITION, 0] = 0.024
    sup.read()
    sup.reset_fault()
    sup.read()
    assert sup.fault.cause is FaultCause.STROKE_LIMIT


def test_limits_from_config():
    cfg = DeviceConfig()
    lim = SafetyLimits.from_config(cfg)
    assert lim.head_area_m2 == cfg.cylinder.head_area_m2
    assert lim.annulus_area_m2 == cfg.cylinder.annulus_area_m2
    assert lim.soft_limit_m == pytest.approx(0.023)
    assert lim.max_force_n == pytest.approx(1.25 * cfg.controller.force_limit_n)
    assert lim.watchdog_timeout_s == pytest.approx(10 * cfg.controller.control_period_s)
    assert lim.max_pressure_pa == cfg.sensors.pressure_max_pa
    assert (lim.min_voltage_v, lim.max_voltage_v) == (cfg.dac.min_voltage_v,
                                                      cfg.dac.max_voltage_v)
    assert SafetyLimits.from_config(cfg, max_force_n=8.0, max_position_jump_m=1e-3) \
        .max_position_jump_m == 1e-3
    # fg = 0 at the head pressure that balances the rod side
    assert lim.generation_force_n(P1_ZERO, P2) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("kw, match", [
    ({"max_force_n": -1.0}, r"^SafetyLimits\.max_force_n: must be > 0"),
    ({"max_force_n": math.nan}, r"^SafetyLimits\.max_force_n: expected a number"),
    ({"min_voltage_v": 10.0, "max_voltage_v": 0.0}, r"^SafetyLimits\.max_voltage_v"),
    ({"soft_limit_m": 0.04, "max_position_m": 0.03}, r"^SafetyLimits\.soft_limit_m"),
    ({"force_limit_ticks": 0}, r"force_limit_ticks"),
])
def test_limits_validation(kw, match):
    with pytest.raises(ParameterError, match=match):
        SafetyLimits(**kw)


def test_acceleration_limit_from_config_is_finite_and_above_the_device_force():
    """The default limit (50 g) lies above what the device's own force can cause and
    below the wire maximum, also when built from a configuration."""
    from palpsim.params import preset

    cfg = preset()
    lim = SafetyLimits.from_config(cfg)
    own = 1.25 * cfg.controller.force_limit_n / cfg.mechanics.moving_mass_kg
    assert own < lim.max_acceleration_m_per_s2 < 2147.0
    dev, sup = make()
    dev.m.data[ACCELERATION, 0] = 0.9 * lim.max_acceleration_m_per_s2
    sup.read()
    assert not sup.faulted


@pytest.mark.parametrize("now", [math.nan, math.inf, -math.inf, "soon", None])
def test_a_broken_time_stamp_faults_instead_of_disabling_the_watchdog(now):
    dev, sup = make(watchdog_timeout_s=0.02)
    sup.tick(0.0)
    sup.read()
    assert sup.tick(now)
    fault = assert_safe(dev, sup, FaultCause.WATCHDOG)
    assert "not a finite number" in fault.message


@pytest.mark.parametrize("volts", [np.array([5.0 + 1j, 5.0]), np.array(["5", "5"]),
                                   np.array([True, False])])
def test_complex_string_or_bool_voltages_latch_command_invalid(volts):
    dev, sup = make()
    sup.write(Command(volts))  # the constructor does not cast them to real numbers
    fault = assert_safe(dev, sup, FaultCause.COMMAND_INVALID)
    assert "real numbers" in fault.message
    assert all(w.dtype.kind == "f" for w in dev.writes)  # nothing but the safe command sent


def test_frozen_sensors_while_the_valve_is_driven_hard_fault():
    """All sensors frozen while the valve alternates 0.1 <-> 9.9 V: SENSOR_STUCK after
    ``stuck_reads`` samples (the probe ran 50 s of this and nothing was raised)."""
    dev, sup = make(stuck_reads=20)
    for k in range(19):
        sup.read()
        sup.write(Command(np.array([0.1, 9.9]) if k % 2 else np.array([9.9, 0.1])))
    assert not sup.faulted
    sup.read()
    sup.read()
    fault = assert_safe(dev, sup, FaultCause.SENSOR_STUCK)
    assert "unchanged for" in fault.message


def test_quiet_sensors_at_neutral_and_noisy_sensors_under_drive_do_not_fault():
    dev, sup = make(stuck_reads=20)
    for _ in range(100):  # frozen readings, valve at neutral: a quiet rig at rest
        sup.read()
        sup.write(Command(np.array([5.0, 5.0])))
    assert not sup.faulted
    rng = np.random.default_rng(0)
    for _ in range(100):  # driven hard, readings change (sensor noise)
        dev.m.data[HEAD_PRESSURE] = P1_ZERO + rng.normal(0, 150, 2)
        sup.read()
        sup.write(Command(np.array([9.0, 1.0])))
    assert not sup.faulted


def test_the_simulated_device_never_looks_stuck():
    """The simulated device's sensors have noise: a long run driven hard never trips."""
    from palpsim.device.sim import SimDevice
    from palpsim.params import preset

    cfg = preset()
    sup = SafetySupervisor(SimDevice(cfg), SafetyLimits.from_config(cfg, stuck_reads=10,
                                                                    soft_limit_margin_m=0.0))
    sup.open()
    for k in range(200):
        sup.read()
        sup.write(Command(np.array([7.0, 3.0]) if (k // 20) % 2 else np.array([3.0, 7.0])))
        if sup.faulted:
            break
    assert sup.fault is None or sup.fault.cause is not FaultCause.SENSOR_STUCK, sup.fault


@pytest.mark.parametrize("now", [math.nan, math.inf, "later"])
def test_check_watchdog_with_a_broken_time_stamp_faults_too(now):
    dev, sup = make(watchdog_timeout_s=0.02)
    sup.tick(0.0)
    sup.read()
    assert sup.check_watchdog(now)
    assert "not a finite number" in assert_safe(dev, sup, FaultCause.WATCHDOG).message

"""Every fault path of the control loop ends with Command.safe written and the recording flushed."""

import os
import signal
import threading
import time

import numpy as np
import pytest
from doubles import FallbackController, FallbackDevice

from palpsim.device.contract import Command, DeviceError
from palpsim.params import preset
from palpsim.recording import load_recording
from palpsim.runtime.bus import StateBus
from palpsim.runtime.clock import SimClock
from palpsim.runtime.control_loop import ControlLoop, bus_layout, recorder_channels
from palpsim.runtime.recorder import Recorder

CFG = preset()
PERIOD = CFG.controller.control_period_s


class SpyDevice(FallbackDevice):
    """Records every command; can fail on a chosen read."""

    def __init__(self, cfg, fail_read_at=None, clock=None, slow_at=None):
        super().__init__(cfg)
        self.written = []
        self.reads = 0
        self.fail_read_at = fail_read_at
        self.clock, self.slow_at = clock, slow_at

    def read(self):
        self.reads += 1
        if self.reads == self.fail_read_at:
            raise DeviceError("no answer within 5 ms")
        if self.slow_at is not None and self.reads == self.slow_at:
            self.clock.advance_s(20 * PERIOD)  # the device hung for 20 periods
        return super().read()

    def write(self, command):
        self.written.append(np.array(command.valve_voltage_v))
        super().write(command)


class FakeSupervisor:
    """Same protocol as palpsim.device.safety.SafetySupervisor."""

    def __init__(self, dev, trip_at):
        self.dev, self.trip_at = dev, trip_at
        self.n_axes, self.neutral_voltage_v = dev.n_axes, dev.neutral_voltage_v
        self.faulted, self.fault, self.n = False, None, 0

    def read(self):
        return self.dev.read()

    def write(self, cmd):
        self.dev.write(cmd)

    def check_watchdog(self, now_s):
        self.n += 1
        if self.n == self.trip_at:
            self.faulted, self.fault = True, ("position_limit", "x beyond 24 mm")


def setup(tmp_path, **dev_kw):
    clock = SimClock()
    dev = SpyDevice(CFG, clock=clock, **dev_kw)
    ctl = FallbackController(CFG)
    rec = Recorder(tmp_path / "run.h5", recorder_channels(2, ctl), sample_period_s=PERIOD,
                   flush_interval_s=1.0, config=CFG)
    bus = StateBus(bus_layout(2), history=8)
    return clock, dev, ctl, rec, bus


def assert_safe(dev, rec_path, n_rows):
    np.testing.assert_array_equal(dev.written[-1], Command.safe(2, 5.0).valve_voltage_v)
    d = load_recording(rec_path)
    assert len(d.time_s) == n_rows  # flushed although the chunk was not full
    return d


def test_normal_run_records_and_publishes(tmp_path):
    clock, dev, ctl, rec, bus = setup(tmp_path)
    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, recorder=rec, bus=bus,
                       reference=lambda t, out: out.fill(1.0), handle_signals=False)
    stats = loop.run(duration_s=0.5)
    rec.close()
    assert stats.ticks == 100 and stats.stop_reason == "completed" and stats.fault is None
    d = assert_safe(dev, rec.path, 100)
    np.testing.assert_allclose(np.diff(d.time_s), PERIOD)
    np.testing.assert_array_equal(d["reference_force_n"][-1], [1.0, 1.0])
    assert d.units["head_pressure_pa"] == "Pa" and d.units["encoder_position_m"] == "m"
    # the measured force under the schema's name, equal to what the controller computed
    np.testing.assert_array_equal(d["measured_force_n"][-1], ctl.force_n)
    snap = bus.read()
    assert snap["tick"] == 99 and snap["faulted"] == 0.0
    np.testing.assert_array_equal(snap["valve_voltage_v"], [5.0, 5.0])  # safe at the end
    assert len(dev.written) == 101  # 100 control commands + the safe one


def test_device_error_reaches_safe_state(tmp_path):
    clock, dev, ctl, rec, bus = setup(tmp_path, fail_read_at=31)
    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, recorder=rec, bus=bus,
                       handle_signals=False)
    stats = loop.run(duration_s=1.0)
    assert stats.stop_reason == "fault:device_error" and "no answer" in stats.fault
    assert_safe(dev, rec.path, 30)
    assert bus.read()["faulted"] == 1.0
    rec.close()


def test_late_tick_watchdog_reaches_safe_state(tmp_path):
    clock, dev, ctl, rec, bus = setup(tmp_path, slow_at=11)
    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, recorder=rec,
                       max_lateness_s=3 * PERIOD, handle_signals=False)
    stats = loop.run(duration_s=1.0)
    assert stats.stop_reason == "fault:late"
    assert_safe(dev, rec.path, 11)
    rec.close()


def test_supervisor_fault_reaches_safe_state(tmp_path):
    clock, dev, ctl, rec, bus = setup(tmp_path)
    sup = FakeSupervisor(dev, trip_at=7)
    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, recorder=rec,
                       supervisor=sup, handle_signals=False)
    stats = loop.run(duration_s=1.0)
    assert stats.stop_reason == "fault:supervisor" and "position_limit" in stats.fault
    assert_safe(dev, rec.path, 6)
    rec.close()


def test_controller_exception_reaches_safe_state_and_propagates(tmp_path):
    clock, dev, ctl, rec, bus = setup(tmp_path)
    calls = {"n": 0}
    step = ctl.step

    def broken(meas, ref=None):
        calls["n"] += 1
        if calls["n"] == 15:
            raise FloatingPointError("controller diverged")
        return step(meas, ref)

    ctl.step = broken
    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, recorder=rec,
                       handle_signals=False)
    with pytest.raises(FloatingPointError):
        loop.run(duration_s=1.0)
    assert_safe(dev, rec.path, 14)
    rec.close()


def test_sigterm_reaches_safe_state(tmp_path):
    clock, dev, ctl, rec, bus = setup(tmp_path)

    def ref(t, out):
        out.fill(0.0)
        if t >= 20 * PERIOD - 1e-12 and t < 21 * PERIOD - 1e-12:
            os.kill(os.getpid(), signal.SIGTERM)

    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, recorder=rec, reference=ref)
    stats = loop.run(duration_s=1.0)
    assert stats.stop_reason == "SIGTERM"
    n = stats.ticks
    assert 20 <= n <= 22
    assert_safe(dev, rec.path, n)
    rec.close()


def test_safe_state_even_if_the_device_is_gone(tmp_path):
    clock, dev, ctl, rec, bus = setup(tmp_path, fail_read_at=5)

    def dead_write(cmd):
        raise DeviceError("port closed")

    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, recorder=rec,
                       handle_signals=False)
    dev.write = dead_write
    stats = loop.run(duration_s=1.0)
    assert stats.stop_reason == "fault:device_error"
    assert any("safe command write failed" in n for n in stats.notes)
    assert len(load_recording(rec.path).time_s) == 0  # first write failed: no rows
    rec.close()


def test_with_the_real_safety_supervisor(tmp_path):
    safety = pytest.importorskip("palpsim.device.safety")
    clock, dev, ctl, rec, bus = setup(tmp_path, fail_read_at=40)
    sup = safety.SafetySupervisor(dev, safety.SafetyLimits.from_config(CFG))
    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, recorder=rec,
                       supervisor=sup, handle_signals=False)
    stats = loop.run(duration_s=1.0)
    assert stats.stop_reason == "fault:device_error"
    assert sup.faulted and sup.fault.cause.value == "device_error"
    assert_safe(dev, rec.path, 39)
    rec.close()


class BlockingDevice(FallbackDevice):
    """A device whose read() blocks (a DAQ call with no timeout) after some reads."""

    def __init__(self, cfg, block_at):
        super().__init__(cfg)
        self.block_at, self.reads = block_at, 0
        self.release = threading.Event()
        self.blocked = threading.Event()
        self.written = []

    def read(self):
        self.reads += 1
        if self.reads == self.block_at:
            self.blocked.set()
            self.release.wait(30.0)
        return super().read()

    def write(self, command):
        self.written.append(np.array(command.valve_voltage_v))
        super().write(command)


def _watched_loop(block_at):
    """A ControlLoop with a 0.2 s stall watchdog on a device that blocks at read ``block_at``."""
    dev, stalls = BlockingDevice(CFG, block_at=block_at), []
    loop = ControlLoop(dev, FallbackController(CFG), period_s=PERIOD, handle_signals=False,
                       realtime=False, max_lateness_s=None, stall_timeout_s=0.2,
                       on_stall=stalls.append)
    return dev, loop, stalls


def _wait_for(items, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not items and time.monotonic() < deadline:
        time.sleep(0.02)


def test_a_blocking_device_ends_in_the_safe_state_from_outside_the_loop():
    """read() blocks: the stall watchdog (another thread) writes the safe command to the
    raw device and calls on_stall while the loop thread is still stuck; once the call
    returns, the run ends as a fault. Without it, nothing would reach the valve."""
    dev, loop, stalls = _watched_loop(block_at=20)
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("stats", loop.run(duration_s=5.0)))
    t.start()
    assert dev.blocked.wait(10.0), out  # the loop reached the blocking read
    n_before = len(dev.written)
    _wait_for(stalls)
    assert stalls and "stalled" in stalls[0]  # reported while read() still blocks
    assert len(dev.written) == n_before + 1
    np.testing.assert_array_equal(dev.written[-1], Command.safe(2, 5.0).valve_voltage_v)
    dev.release.set()
    t.join(10.0)
    stats = out["stats"]
    assert stats.stop_reason == "fault:stalled" and "no tick finished" in stats.fault
    np.testing.assert_array_equal(dev.written[-1], Command.safe(2, 5.0).valve_voltage_v)


def test_a_device_that_blocks_on_its_first_read_ends_safe_during_warm_up():
    dev, loop, stalls = _watched_loop(block_at=1)
    out = {}

    def warm():
        try:
            loop.warm_up(timeout_s=0.3)
        except DeviceError as exc:
            out["error"] = str(exc)
    t = threading.Thread(target=warm)
    t.start()
    assert dev.blocked.wait(10.0)
    _wait_for(stalls)
    assert stalls, "the stall watchdog did not fire during the warm-up"
    np.testing.assert_array_equal(dev.written[-1], Command.safe(2, 5.0).valve_voltage_v)
    dev.release.set()
    t.join(10.0)
    assert "warm-up" in out.get("error", "")


def test_the_stall_watchdog_gives_the_cpu_latency_back_before_on_stall(
        _scratch_cpu_latency_files):
    """``palpsim run`` ends the process in on_stall: a per-CPU latency request would outlive
    it, so the watchdog writes back the value it found first."""
    cpu = sorted(os.sched_getaffinity(0))[0]
    path = _scratch_cpu_latency_files / f"cpu{cpu}"

    class Recording(BlockingDevice):
        def read(self):
            if self.reads + 1 == self.block_at:
                self.held = path.read_text()  # while the loop runs, just before it blocks
            return super().read()
    dev, at_stall = Recording(CFG, block_at=20), []
    loop = ControlLoop(dev, FallbackController(CFG), period_s=PERIOD, handle_signals=False,
                       realtime=False, max_lateness_s=None, stall_timeout_s=0.2, cpu=cpu,
                       cpu_latency_us=0, on_stall=lambda m: at_stall.append(path.read_text()))
    t = threading.Thread(target=lambda: loop.run(duration_s=5.0))
    t.start()
    assert dev.blocked.wait(10.0)
    _wait_for(at_stall)
    assert dev.held == "n/a" and at_stall == ["0"]
    dev.release.set()
    t.join(10.0)
    assert path.read_text() == "0"


class PrimedController(FallbackController):
    """Counts its primes and when they came (between steps, before the device read)."""

    def __init__(self, config, dev, clock):
        super().__init__(config)
        self.dev, self.clock, self.primes = dev, clock, []

    def prime(self):
        self.primes.append((self.dev.reads, self.clock.now_ns() if self.clock else None))


def test_the_loop_primes_a_controller_that_can_be_before_each_read_and_warm_up_too():
    """ControlLoop hands the controller's ``prime`` to the loop: with ``prime_lead_s`` it
    runs once per tick, before that tick's read, the lead before its deadline; the
    untimed warm-up primes after each of its steps; without a lead, never."""
    clock = SimClock()
    dev = SpyDevice(CFG)
    ctl = PrimedController(CFG, dev, clock)
    loop = ControlLoop(dev, ctl, period_s=PERIOD, clock=clock, handle_signals=False,
                       prime_lead_s=40e-6)
    loop.warm_up(n_ticks=3)
    assert [r for r, _ in ctl.primes] == [1, 2, 3]  # after each warm-up read and step
    ctl.primes.clear()
    stats = loop.run(n_ticks=10)
    assert stats.primed == 10
    assert [r for r, _ in ctl.primes] == list(range(3, 13))  # tick k primed before read k
    t = [ns for _, ns in ctl.primes]
    assert all(b - a == round(PERIOD * 1e9) for a, b in zip(t, t[1:]))
    ctl.primes.clear()
    plain = ControlLoop(dev, ctl, period_s=PERIOD, clock=SimClock(), handle_signals=False)
    assert plain.run(n_ticks=5).primed == 0 and ctl.primes == []

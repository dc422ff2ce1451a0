"""palpsim commission against the virtual rig, over a pty and over TCP (issue 14)."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from palpsim.cli import main
from palpsim.params import load_config, preset
from palpsim.params.rig import load_rig
from palpsim.plant.linearize import linearize

pytestmark = pytest.mark.slow  # commissions the virtual rig


SHORT_SWEEP_S = 15.0
"""The identification chirp's sweep in the test (s): the 95 % intervals widen with less
data, and the truth must still lie within them."""


class VirtualRig:
    """``palpsim virtual-rig --free-platform`` in its own process, as a user runs it (in a
    thread of the test process the simulated plant would share the GIL with the loop)."""

    def __init__(self, transport: str, tmp_path) -> None:
        args = ["--port", "0"] if transport == "tcp" else ["--pty"]
        self.log = tmp_path / "virtual-rig.log"
        self.proc = subprocess.Popen([sys.executable, "-m", "palpsim.cli", "virtual-rig",
                                      "--free-platform", *args], stdout=subprocess.PIPE,
                                     stderr=open(self.log, "w"), text=True)
        line = self.proc.stdout.readline()  # "virtual rig on ...", after boot (compiles)
        m = re.search(r"virtual rig on (\S+)", line)
        assert m, (line, self.log.read_text())
        self.port = m.group(1)

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)


@pytest.mark.parametrize("transport", ["pty", "tcp"])
@pytest.mark.realtime  # the loop against a rig in real time
@pytest.mark.realtime_paired  # the two transports side by side: one core each
def test_commission_against_the_virtual_rig(transport, tmp_path, capsys):
    cfg = preset()
    rig = VirtualRig(transport, tmp_path)
    out = tmp_path / "com"
    try:
        # a short identification (the full 30 s chirp is bench/ and palpsim commission's)
        rc = main(["commission", "--backend", "serial", "--port", rig.port, "--out", str(out),
                   "--sweep", str(SHORT_SWEEP_S)])
    finally:
        rig.close()
    text = capsys.readouterr().out
    assert rc == 0, text
    state = json.loads((out / "commission.json").read_text())
    assert all("error" not in state[s] for s in ("sensors", "homing", "identify", "analyze",
                                                   "check"))
    # sensors: signs and the accelerometer's axis as the simulated rig has them
    for a in state["sensors"]["axes"]:
        assert a["force_sign_ok"] and a["position_sign_ok"] and a["accelerometer_axis_ok"]
        assert a["accelerometer_sign_ok"]
    assert state["sensors"]["force_sensor_fitted"] is False
    # homing: the simulated stroke is 50 mm about x = 0 (end stops give a few um)
    h = load_rig(out / "rig.toml").homing
    np.testing.assert_allclose(h.stroke_found_m, [0.05, 0.05], atol=2e-4)
    np.testing.assert_allclose(h.position_offset_m, [0.0, 0.0], atol=2e-4)
    # identification: the simulator's linearisation lies within the reported intervals
    lin = linearize(cfg)
    truth = {"time_constant_s": lin.time_constant_s, "gain_n_per_v": lin.gain_n_per_v,
             "velocity_gain_n_s_per_m": lin.velocity_gain_n_s_per_m}
    for ax in state["identify"]["axes"]:
        for k, v in truth.items():
            e = ax[k]
            assert abs(e["value"] - v) <= e["ci95"], (transport, ax["axis"], k, e, v)
    # the written configuration loads and carries the identified and recommended values
    c = load_config(out / "config.toml")
    rec = state["analyze"]["recommendation"]
    assert c.controller.q_time_constant_s == pytest.approx(rec["q_time_constant_s"])
    assert c.controller.max_stiffness_n_per_m == pytest.approx(
        rec["max_stiffness_n_per_mm"] * 1e3)
    # the closed-loop check with it is stable, the wall felt near its stiffness
    chk = state["check"]
    assert chk["stable"]
    assert chk["felt_stiffness_n_per_m"] == pytest.approx(chk["wall_stiffness_n_per_m"],
                                                          rel=0.25)
    report = (out / "report.md").read_text()
    assert "Steps done: sensors, homing, identify, analyze, check." in report


def test_a_step_runs_alone_and_needs_what_it_builds_on(tmp_path, capsys):
    """--step check before identify: refused with what to run; sensors alone works and a
    re-run keeps earlier results."""
    out = tmp_path / "com"
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "check"]) == 1
    assert "run the identify step first" in capsys.readouterr().out
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "sensors"]) == 0
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "homing"]) == 0
    state = json.loads((out / "commission.json").read_text())
    assert "sensors" in state and "homing" in state and "error" in state["check"]
    assert "Steps done: sensors, homing." in (out / "report.md").read_text()


def _stall_first_runs(monkeypatch, n_stalls):
    """run_system as the steps call it, except that the first ``n_stalls`` runs end the
    way a host stall ends them: the supervisor's watchdog trips (no read for 1 s)."""
    from palpsim.commission import steps

    real, calls = steps.run_system, []

    def run_system(cfg, dev, ctl, sup, *a, **kw):
        calls.append(1)
        if len(calls) <= n_stalls:
            sup.tick(0.0)
            sup.tick(1.0)
            assert sup.faulted
            sup.close()
            return {"fault": "supervisor: watchdog", "stop_reason": "fault:supervisor"}
        return real(cfg, dev, ctl, sup, *a, **kw)

    monkeypatch.setattr(steps, "run_system", run_system)
    return calls


def test_a_run_a_host_stall_ended_is_run_again(tmp_path, capsys, monkeypatch):
    """A watchdog fault (a host stall) repeats the run with a line that says so; after
    HOST_RETRIES repeats the step fails and names the cause."""
    from palpsim.commission.steps import HOST_RETRIES

    calls = _stall_first_runs(monkeypatch, 1)
    out = tmp_path / "com"
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "sensors"]) == 0
    text = capsys.readouterr().out
    assert len(calls) == 2 and "ended early by a host stall" in text and "(2 of 3)" in text
    calls = _stall_first_runs(monkeypatch, HOST_RETRIES + 1)
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "sensors"]) == 1
    text = capsys.readouterr().out
    assert len(calls) == HOST_RETRIES + 1
    assert f"ended early {HOST_RETRIES + 1} times, each from a host stall" in text


def _device_failing_first_runs(monkeypatch, exc_type, n_runs):
    """open_device as the steps call it, except that the first ``n_runs`` devices raise
    ``exc_type`` on their 50th read (a rig that stops answering, or answers garbage)."""
    from palpsim.commission import steps

    real, opened = steps.open_device, []

    def open_device(*a, **kw):
        dev = real(*a, **kw)
        opened.append(dev)
        if len(opened) <= n_runs:
            inner, count = dev.read, [0]

            def read():
                count[0] += 1
                if count[0] == 50:
                    raise exc_type("socket://x: no answer (MEASUREMENT) within 50.0 ms")
                return inner()
            dev.read = read
        return dev

    monkeypatch.setattr(steps, "open_device", open_device)
    return opened


def test_a_run_a_reply_timeout_ended_is_run_again(tmp_path, capsys, monkeypatch):
    """A reply the rig did not send in time (DeviceTimeout: a stalled host or a lossy link)
    ends the run through the real loop with fault:device_timeout; the step runs it again.
    Any other DeviceError (garbage, a firmware fault) ends the step at once."""
    from palpsim.device.contract import DeviceError, DeviceTimeout

    out = tmp_path / "com"
    opened = _device_failing_first_runs(monkeypatch, DeviceTimeout, 1)
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "sensors"]) == 0
    text = capsys.readouterr().out
    assert len(opened) == 2 and "ended early by a host stall" in text
    assert "fault:device_timeout" in text and (out / "sensors.stalled1.h5").exists()
    opened = _device_failing_first_runs(monkeypatch, DeviceError, 1)
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "sensors"]) == 1
    text = capsys.readouterr().out
    assert len(opened) == 1 and "host stall" not in text and "fault:device_error" in text


def test_a_reply_timeout_at_open_is_run_again_too(tmp_path, capsys, monkeypatch):
    """A DeviceTimeout before the loop runs (the HELLO at open, the warm-up read) escapes
    run_system as an exception; the step runs it again all the same."""
    from palpsim.commission import steps
    from palpsim.device.contract import DeviceTimeout

    real, opened = steps.open_device, []

    def open_device(*a, **kw):
        dev = real(*a, **kw)
        opened.append(dev)
        if len(opened) == 1:
            def silent_open():
                raise DeviceTimeout("socket://x: no answer (VERSION) within 1000.0 ms")
            dev.open = silent_open
        return dev

    monkeypatch.setattr(steps, "open_device", open_device)
    out = tmp_path / "com"
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "sensors"]) == 0
    text = capsys.readouterr().out
    assert len(opened) == 2 and "ended early by a host stall" in text and "VERSION" in text


def test_a_safety_fault_is_not_run_again(tmp_path, capsys, monkeypatch):
    """Any fault other than the watchdog (here the force limit) ends the step at once."""
    from palpsim.commission import steps
    from palpsim.device.safety import FaultCause

    calls = []

    def run_system(cfg, dev, ctl, sup, *a, **kw):
        calls.append(1)
        sup._trip(FaultCause.FORCE_LIMIT, "force: 9 N")
        sup.close()
        return {"fault": "supervisor: force_limit", "stop_reason": "fault:supervisor"}

    monkeypatch.setattr(steps, "run_system", run_system)
    out = tmp_path / "com"
    assert main(["commission", "--backend", "sim", "--out", str(out), "--step", "sensors"]) == 1
    assert len(calls) == 1 and "host stall" not in capsys.readouterr().out

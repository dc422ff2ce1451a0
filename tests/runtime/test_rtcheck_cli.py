"""rt_check, run_backend and the CLI: behaviour only (no timing thresholds)."""

import json

import pytest
from doubles import served

from palpsim.assemble import rt_check, run_backend
from palpsim.cli import main
from palpsim.device.sim import SimDevice
from palpsim.device.virtual_rig import RigServer
from palpsim.params import ParameterError, preset
from palpsim.recording import load_recording
from palpsim.runtime.rtcheck import config_for_rate

pytestmark = pytest.mark.slow  # runs rt-check


KEYS = ("p99_period_error_us", "p99_lateness_us", "missed_slots", "controller_step_us",
        "p50_period_error_us", "max_period_error_us", "p50_lateness_us", "max_lateness_us",
        "controller_step_us_p50", "controller_step_us_max")


def test_rt_check_reports_every_key():
    res = rt_check(500, 0.2, realtime=False)
    assert all(k in res for k in KEYS)
    assert res["ticks"] + res["missed_slots"] == 100
    assert res["stop_reason"] == "completed" and res["fault"] is None


@pytest.mark.parametrize("rate_hz", [200, 400, 500, 700, 1000, 1500, 3000])
def test_a_rate_never_gets_a_plant_step_longer_than_the_configured_one(rate_hz):
    """The accuracy study validated the configured step (docs/simulation.md), not a
    coarser one: at 400 Hz rounding would give 2 steps of 1.25 ms, which it rejects."""
    cfg = preset()
    c = config_for_rate(cfg, rate_hz).controller
    assert c.control_period_s == pytest.approx(1.0 / rate_hz)
    assert c.plant_step_s <= cfg.controller.plant_step_s * (1 + 1e-12)
    assert c.substeps * c.plant_step_s == pytest.approx(c.control_period_s)
    # and the longest such step: one sub-step fewer would be too long
    if c.substeps > 1:
        assert c.control_period_s / (c.substeps - 1) > cfg.controller.plant_step_s


def test_the_wait_before_each_deadline_is_reported_and_a_whole_period_never_sleeps(
        monkeypatch):
    """``spin_s``: the default sleeps, then spins 300 us; the period or more never calls
    time.sleep (the clock's own logic, counted here), and the summary says which ran."""
    import time as _time

    res = rt_check(500, 0.1, realtime=False)
    assert res["spin_us"] == pytest.approx(300.0)
    assert any("sleeping, then spinning the last 300 us" in n for n in res["notes"])
    sleeps = []
    real_sleep = _time.sleep
    monkeypatch.setattr(_time, "sleep", lambda s: (sleeps.append(s), real_sleep(s)))
    res = rt_check(500, 0.1, realtime=False, spin_s=1.0)
    assert res["spin_us"] == pytest.approx(2000.0)  # at most the period
    assert any("spinning the whole period" in n for n in res["notes"])
    assert res["ticks"] + res["missed_slots"] == 50
    assert not [s for s in sleeps if s > 0.0]  # (the loop's own waits; setup never sleeps)
    for bad in (-1e-6, 2.0, True, "auto"):
        with pytest.raises(ParameterError, match="spin_s"):
            rt_check(500, 0.1, realtime=False, spin_s=bad)


def test_rt_check_rejects_bad_rate():
    with pytest.raises(ParameterError):
        rt_check(-5, 1.0)


def test_run_sim_backend_with_recording(tmp_path):
    path = tmp_path / "run.h5"
    res = run_backend("sim", 0.2, port=None, record=path, realtime=False)
    d = load_recording(path)
    assert len(d.time_s) == res["ticks"] > 0
    assert d.meta["stats_stop_reason"] == "completed"
    assert (d.meta["device"], d.meta["controller"], d.meta["supervisor"]) == (
        "SimDevice", "ForceController", "SafetySupervisor")
    assert res["not_checked"] == []  # the run has its stall watchdog
    assert (res["device"], res["controller"], res["supervisor"]) == (
        "SimDevice", "ForceController", "SafetySupervisor")


def test_run_serial_backend_against_virtual_rig(tmp_path):
    cfg = preset()
    server = RigServer(SimDevice(cfg), cfg)
    with served(server, "pty", ready_timeout_s=60) as port:
        res = run_backend("serial", 0.3, cfg, port=port, realtime=False)
    assert res["device"] == "SerialDevice"
    assert server.commands >= res["ticks"] > 0 and server.bad_frames == 0


def test_cli_commands(tmp_path, capsys):
    assert main(["rt-check", "--rate", "500", "--duration", "0.1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "p99_lateness_us" in out
    rec = tmp_path / "r.h5"
    assert main(["run", "--backend", "sim", "--duration", "0.1", "--record", str(rec)]) == 0
    assert main(["replay", str(rec), "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").exists()


def test_cli_user_errors_are_one_line(tmp_path, capsys):
    assert main(["run", "--backend", "serial", "--duration", "0.1"]) == 2
    assert "needs a port" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "missing.h5")]) == 2
    assert main(["run", "--backend", "serial", "--port", str(tmp_path / "nope"),
                 "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "cannot open" in err and "Traceback" not in err
    for cmd in (["rt-check"], ["run", "--backend", "sim"]):
        assert main([*cmd, "--duration", "0.1", "--spin-us", "-5"]) == 2
        assert "--spin-us: -5 is out of range" in capsys.readouterr().err
        for bad in ("-1", "fast", "2e6"):
            assert main([*cmd, "--duration", "0.1", "--cpu-latency-us", bad]) == 2
            assert "--cpu-latency-us" in capsys.readouterr().err
        for bad in ("0", "-3", "soon", "2e5"):
            assert main([*cmd, "--duration", "0.1", "--prime-us", bad]) == 2
            assert "--prime-us" in capsys.readouterr().err


@pytest.mark.parametrize("cmd", [["rt-check", "--rate", "500"], ["run", "--backend", "sim"]])
def test_the_cli_primes_the_controller_before_each_deadline_and_off_does_not(cmd, capsys):
    """rt-check and run prime the controller 40 us before each deadline by default and
    report how many ticks were primed and what the priming cost; ``--prime-us off`` and
    a controller without ``prime()`` are never primed."""
    from palpsim.runtime.rtcheck import PRIME_LEAD_S

    assert main([*cmd, "--duration", "0.1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["prime_lead_us"] == pytest.approx(PRIME_LEAD_S * 1e6) == pytest.approx(40.0)
    # how many depends on the host (a tick woken past its deadline is not primed):
    # the count on a simulated clock is tests/runtime/test_loop.py's
    assert 0 < res["primed"] <= res["ticks"] and res["prime_us_p99"] > 0.0
    assert any(n.startswith("primes the controller 40 us before each deadline")
               for n in res["notes"])
    assert main([*cmd, "--duration", "0.1", "--json", "--prime-us", "25"]) == 0
    assert json.loads(capsys.readouterr().out)["prime_lead_us"] == pytest.approx(25.0)
    assert main([*cmd, "--duration", "0.1", "--json", "--prime-us", "off"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["prime_lead_us"] is None and res["primed"] == 0
    assert res["prime_us_p99"] is None and res["prime_us_max"] is None
    assert not any("primes" in n for n in res["notes"])
    # a lead of the period or more is refused
    period_us = 2000 if "500" in cmd else round(preset().controller.control_period_s * 1e6)
    assert main([*cmd, "--duration", "0.1", "--prime-us", str(period_us)]) == 2
    assert "(the period)" in capsys.readouterr().err


def test_a_controller_without_prime_is_run_unprimed_and_the_summary_says_so():
    from palpsim.assemble import sim_system
    from palpsim.runtime.rtcheck import run_system

    class Plain:  # the controller contract only: step(meas, ref) -> Command
        def __init__(self, inner):
            self.step = inner.step

    cfg = preset()
    s = sim_system(cfg)
    res = run_system(cfg, s.device, Plain(s.controller), s.supervisor, 0.05, realtime=False)
    assert res["primed"] == 0
    assert any(n.endswith("Plain has no prime()") for n in res["notes"])


@pytest.mark.parametrize("cmd", [["rt-check", "--rate", "500"], ["run", "--backend", "sim"]])
def test_the_cli_holds_the_loops_cpu_latency_by_default_and_off_leaves_it(
        cmd, _scratch_cpu_latency_files, monkeypatch, capsys):
    """rt-check and run hold the pinned CPU's wake-up latency at 0 us for the run (the
    per-CPU file, a scratch file here: tests/conftest.py) and report it; ``off`` leaves
    it, and so does a library caller of run_system that does not ask."""
    folder = _scratch_cpu_latency_files
    written = []
    real_open = open

    def spy_open(path, mode="r", *a, **kw):
        if mode == "w" and str(path).startswith(str(folder)):
            written.append(str(path))
        return real_open(path, mode, *a, **kw)
    monkeypatch.setattr("builtins.open", spy_open)
    assert main([*cmd, "--duration", "0.1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["cpu_latency_us"] == 0 and any("held at 0 us" in n for n in res["notes"])
    assert len(written) == 2 and written[0] == written[1]  # "n/a", then the old value back
    assert all(f.read_text() == "0" for f in folder.iterdir())
    written.clear()
    assert main([*cmd, "--duration", "0.1", "--json", "--cpu-latency-us", "off"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["cpu_latency_us"] is None and not any("held at" in n for n in res["notes"])
    from palpsim.assemble import sim_system
    from palpsim.runtime.rtcheck import run_system
    cfg = preset()
    s = sim_system(cfg)
    res = run_system(cfg, s.device, s.controller, s.supervisor, 0.05, realtime=False)
    assert res["cpu_latency_us"] is None
    assert written == []

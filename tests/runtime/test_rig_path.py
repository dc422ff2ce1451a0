"""The rig path of issue 14: rig file, homing offset, lumps on a backend, exit codes."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from doubles import served

from palpsim.assemble import open_device
from palpsim.cli import main
from palpsim.cli.run import exit_code
from palpsim.device.sim import SimDevice
from palpsim.device.virtual_rig import RigServer
from palpsim.params import ParameterError, preset
from palpsim.params.rig import RigConfig, dumps_rig, load_rig, loads_rig
from palpsim.recording import load_recording

pytestmark = pytest.mark.slow  # runs the loop against a rig in subprocesses


@pytest.fixture(scope="module")
def tcp_rig():
    cfg = preset()
    server = RigServer(SimDevice(cfg), cfg)
    with served(server, "tcp") as port:
        yield server, port


def test_rig_file_round_trip_and_strictness(tmp_path):
    rig = loads_rig({"serial": {"port": "socket://127.0.0.1:1", "reply_timeout_s": 0.1},
                     "homing": {"position_offset_m": [0.01, -0.02]}})
    f = tmp_path / "rig.toml"
    f.write_text(dumps_rig(rig))
    assert load_rig(f) == rig
    assert rig.offsets_m(2) == [0.01, -0.02] and RigConfig().offsets_m(3) == [0.0] * 3
    for bad, key in (({"serial": {"reply_timeout_s": 5.0}}, "serial.reply_timeout_s"),
                     ({"serial": {"baud": 9600}}, "serial.baud"),
                     ({"homing": {"position_offset_m": [float("nan")]}}, "position_offset_m"),
                     ({"extra": {}}, "extra")):
        with pytest.raises(ParameterError, match=key):
            loads_rig(bad)


def test_the_rig_file_reaches_the_serial_device():
    cfg = preset()
    rig = loads_rig({"serial": {"port": "/dev/ttyX", "reply_timeout_s": 0.2,
                                "baudrate": 2_000_000},
                     "homing": {"position_offset_m": [0.001, 0.002]}})
    dev = open_device("serial", cfg, rig=rig)
    assert (dev.port, dev.timeout_s, dev.baudrate) == ("/dev/ttyX", 0.2, 2_000_000)
    np.testing.assert_array_equal(dev.position_offset_m, [0.001, 0.002])
    dev = open_device("serial", cfg, "socket://h:1", rig=rig, reply_timeout_s=0.03)
    assert (dev.port, dev.timeout_s) == ("socket://h:1", 0.03)  # the command line wins
    with pytest.raises(ParameterError, match="position_offset_m"):
        open_device("serial", cfg, rig=loads_rig({"serial": {"port": "/dev/ttyX"},
                                                  "homing": {"position_offset_m": [0.1]}}))


def test_the_homing_offset_moves_the_origin(tcp_rig):
    """Over the protocol, the reported position is the firmware's minus the offset."""
    server, port = tcp_rig
    cfg = preset()
    a = open_device("serial", cfg, port)
    b = open_device("serial", cfg, port, rig=loads_rig(
        {"homing": {"position_offset_m": [0.004, -0.003]}}))
    a.open()
    xa = a.read().position_m.copy()
    a.close()
    b.open()
    xb = b.read().position_m.copy()
    b.close()
    np.testing.assert_allclose(xa - xb, [0.004, -0.003], atol=2e-5)  # the plant barely moves


def test_run_renders_a_case_on_the_serial_backend(tcp_rig, tmp_path):
    """`run --case` over serial: the same controller renders the lump against the rig (the
    virtual rig's simulated platform); the recorded reference force is the lump's."""
    server, port = tcp_rig
    case = tmp_path / "case.toml"
    case.write_text('[[lumps]]\nshape = "sphere"\ncenter_m = [0.0, 0.0]\nradius_m = 0.01\n'
                    'normal_stiffness_n_per_m = 500.0\n')
    rec = tmp_path / "run.h5"
    rc = main(["run", "--backend", "serial", "--port", port, "--duration", "0.3",
               "--case", str(case), "--record", str(rec)])
    assert rc == 0
    d = load_recording(rec)
    assert d.meta["device"] == "SerialDevice"
    # the platform starts at the centre, inside the lump: the rendered force is not zero
    assert np.abs(d["reference_force_n"]).max() > 0.1


def test_a_case_above_the_guard_is_refused_before_the_rig_is_touched(tcp_rig, tmp_path, capsys):
    server, port = tcp_rig
    before = server.commands
    case = tmp_path / "hard.toml"
    case.write_text('[[lumps]]\nshape = "sphere"\ncenter_m = [0.0, 0.0]\nradius_m = 0.01\n'
                    'normal_stiffness_n_per_m = 1e6\n')
    assert main(["run", "--backend", "serial", "--port", port, "--duration", "0.3",
                 "--case", str(case)]) == 2
    assert "case refused" in capsys.readouterr().err
    assert server.commands == before


@pytest.mark.parametrize("summary, code", [
    ({"stop_reason": "completed", "fault": None}, 0),
    ({"stop_reason": "fault:device_error", "fault": "x"}, 1),
    ({"stop_reason": "fault:stalled", "fault": "x"}, 3),
    ({"stop_reason": "SIGINT", "fault": None}, 130),
    ({"stop_reason": "SIGTERM", "fault": None}, 143),
    ({"stop_reason": "exception:RuntimeError", "fault": "x"}, 1),
    ({"stop_reason": "stopped", "fault": None}, 1),
])
def test_exit_codes_tell_how_a_run_ended(summary, code):
    assert exit_code(summary) == code


def test_sigterm_cuts_a_run_short_with_143(tmp_path):
    """A script can tell a cut-short run: SIGTERM while the loop runs gives exit 143, the
    valves end neutral and the recording is closed with the rows so far."""
    rec = tmp_path / "cut.h5"
    proc = subprocess.Popen([sys.executable, "-m", "palpsim.cli", "run", "--duration", "60",
                             "--record", str(rec), "--cpu-latency-us", "off"],
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # rows on disk: the loop is running
            time.sleep(0.5)
            try:
                if len(load_recording(rec).time_s) > 0:
                    break
            except (OSError, KeyError, ValueError):
                pass
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143, (out, err)
    assert "stop: SIGTERM" in out
    d = load_recording(rec)
    assert d.meta["stats_stop_reason"] == "SIGTERM" and len(d.time_s) > 0


def test_the_trainer_drives_a_rig_and_says_so(tcp_rig, tmp_path):
    """`serve --backend serial`: the trainer's session runs the same loop, supervisor and
    guard against the rig; init names the device; the pointer moves nothing on a rig."""
    from palpsim.ui.app import build_app

    server, port = tcp_rig
    web = build_app(config=preset(), cases_dir=tmp_path / "cases",
                    record_dir=tmp_path / "rec", backend="serial", port=port)
    s = web.session
    assert not s.simulated_finger and s.stall_timeout_s is not None
    dev = web._init_message()["device"]
    assert dev == {"name": "SerialDevice", "simulated": False,
                   "controller": "ForceController", "supervisor": "SafetySupervisor"}
    before = server.commands
    s.start()
    try:
        time.sleep(1.0)
        s.set_finger((0.01, 0.0))  # accepted, moves nothing: there is no simulated finger
        time.sleep(0.3)
        snap = s.snapshot()
        assert s.running and s.fault is None, s.fault
        assert snap["tick"] > 50 and server.commands - before > 50
    finally:
        s.stop()
    assert not s.running

"""Recorder (HDF5, crash-safe), replay, and the state bus."""

import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest

from palpsim.params import preset
from palpsim.recording import load_recording
from palpsim.runtime.bus import StateBus
from palpsim.runtime.recorder import Recorder, replay


def test_round_trip_with_units_and_config(tmp_path):
    cfg = preset()
    path = tmp_path / "r.h5"
    rec = Recorder(path, {"position_m": ((2,), "m"), "lateness_s": ((), "s")},
                   sample_period_s=1e-3, flush_interval_s=0.01, config=cfg,
                   attrs={"backend": "test"})
    assert rec.chunk_rows == 10
    for i in range(25):
        r = rec.begin_row()
        rec.buffer("time_s")[r] = i * 1e-3
        rec.buffer("position_m")[r] = (i, -i)
        rec.buffer("lateness_s")[r] = i
        rec.end_row()
    rec.close(final_attrs={"ticks": 25, "notes": ["a", "b"]})
    d = load_recording(path)
    np.testing.assert_array_equal(d["lateness_s"], np.arange(25))
    np.testing.assert_array_equal(d["position_m"][:, 1], -np.arange(25))
    np.testing.assert_allclose(d.time_s, np.arange(25) * 1e-3)
    assert d.units["position_m"] == "m"
    assert d.meta["backend"] == "test" and d.meta["ticks"] == 25
    assert "control_period_s" in d.meta["config_toml"]
    assert d.meta["palpsim_version"] and d.meta["schema"] == "palpsim-recording/1"


def test_a_channel_outside_the_schema_or_with_another_unit_is_refused(tmp_path):
    with pytest.raises(ValueError, match="not in the schema"):
        Recorder(tmp_path / "a.h5", {"count": ((), "1")}, sample_period_s=1e-3)
    with pytest.raises(ValueError, match="unit 'mm'"):
        Recorder(tmp_path / "b.h5", {"position_m": ((2,), "mm")}, sample_period_s=1e-3)


def test_simulator_and_runtime_recordings_share_names_units_and_reader(tmp_path):
    """The same channel names (with the same units) come out of both writers, and
    one reader reads both: a simulated run and a real-time loop run."""
    from palpsim.assemble import run_backend
    from palpsim.simulate.run import simulate

    sim = simulate(preset(), 0.1, settle_s=0.0).save(tmp_path / "sim.h5")
    run_backend("sim", 0.1, record=tmp_path / "rt.h5", realtime=False)
    a, b = load_recording(sim), load_recording(tmp_path / "rt.h5")
    common = {"encoder_position_m", "head_pressure_pa", "rod_pressure_pa",
              "accelerometer_m_per_s2", "force_sensor_n", "measured_force_n",
              "force_demand_n", "reference_force_n", "valve_voltage_v"}
    assert common <= set(a.channels) and common <= set(b.channels)
    assert all(a.units[c] == b.units[c] for c in common)
    assert a.meta["schema"] == b.meta["schema"] and "config_toml" in a.meta | b.meta
    assert a["encoder_position_m"].shape[1] == b["encoder_position_m"].shape[1] == 2


WRITER = textwrap.dedent("""
    import sys
    import time
    from palpsim.runtime.recorder import Recorder
    rec = Recorder(sys.argv[1], {"position_m": ((2,), "m")}, sample_period_s=1e-3,
                   flush_interval_s=0.05)
    i = last = 0
    while True:
        r = rec.begin_row()
        rec.buffer("time_s")[r] = i * 1e-3
        rec.buffer("position_m")[r] = (i, 2 * i)
        rec.end_row()
        i += 1
        if i % 50 == 0:
            time.sleep(0.05)  # about real time, so the writer never falls a ring behind
        if rec.rows_written != last:
            last = rec.rows_written
            print(last, flush=True)  # a flush has completed
""")


def test_kill_9_leaves_everything_up_to_the_last_flush_readable(tmp_path, capsys):
    path = tmp_path / "killed.h5"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        flushed = [int(proc.stdout.readline()) for _ in range(40)]
    finally:
        proc.kill()  # SIGKILL: no cleanup at all
        proc.wait(10)
    d = load_recording(path)
    n = len(d.time_s)
    assert n >= flushed[-1]  # nothing flushed is lost
    np.testing.assert_array_equal(d["position_m"][:, 0], np.arange(n))
    np.testing.assert_array_equal(d["position_m"][:, 1], 2 * np.arange(n))
    assert not np.isnan(d.time_s).any()
    # every reader opens it the same way: replay draws it, identify reads it (and then
    # says what the recording lacks, not that it is unreadable)
    from palpsim.cli import main

    assert main(["replay", str(path), "--out", str(tmp_path / "k.png")]) == 0
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err
    assert "not a readable recording" not in err and "Traceback" not in err, err


def test_replay_writes_a_png(tmp_path):
    path = tmp_path / "r.h5"
    with Recorder(path, {"encoder_position_m": ((2,), "m"), "measured_force_n": ((2,), "N")},
                  sample_period_s=1e-3) as rec:
        for i in range(50):
            rec.append(time_s=i * 1e-3, encoder_position_m=(i, i), measured_force_n=(1, 2))
    out = replay(path, tmp_path / "r.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_read_missing_file():
    with pytest.raises(FileNotFoundError):
        load_recording("/nonexistent/x.h5")


def test_bus_latest_value_and_history():
    bus = StateBus({"t": (), "pos": (2,)}, history=4, history_decimation=2)
    assert bus.read() is None
    for i in range(10):
        bus.field("t")[...] = i
        bus.field("pos")[:] = (i, -i)
        bus.publish()
    snap = bus.read()
    assert snap["t"] == 9 and list(snap["pos"]) == [9, -9]
    h = bus.history()
    assert list(h["t"]) == [2, 4, 6, 8]  # every 2nd publish, oldest first
    snap["pos"][0] = 100  # a copy: the bus is unaffected
    assert bus.read()["pos"][0] == 9


def test_bus_readers_always_see_consistent_snapshots():
    bus = StateBus({"a": (8,), "b": (8,)}, history=16)
    stop = threading.Event()
    bad = []

    def writer():
        i = 0
        while not stop.is_set():
            bus.field("a")[:] = i
            bus.field("b")[:] = -i
            bus.publish()
            i += 1

    def reader():
        while not stop.is_set():
            s = bus.read()
            if s is not None and not (np.all(s["a"] == s["a"][0])
                                      and np.all(s["b"] == -s["a"][0])):
                bad.append(s)

    import sys as _sys
    old = _sys.getswitchinterval()
    _sys.setswitchinterval(1e-6)  # interleave as much as CPython allows
    try:
        ts = [threading.Thread(target=writer), threading.Thread(target=reader)]
        for t in ts:
            t.start()
        threading.Event().wait(0.3)
        stop.set()
        for t in ts:
            t.join()
    finally:
        _sys.setswitchinterval(old)
    assert not bad and bus.publishes > 0


def test_bus_over_shared_memory():
    from multiprocessing import shared_memory
    layout = {"x": (3,)}
    shm = shared_memory.SharedMemory(create=True, size=StateBus.nbytes(layout))
    try:
        w = StateBus(layout, buffer=shm.buf)
        r = StateBus(layout, buffer=shm.buf)
        w.field("x")[:] = (1, 2, 3)
        w.publish()
        assert list(r.read()["x"]) == [1, 2, 3]
        del w, r
    finally:
        shm.close()
        shm.unlink()


def test_docs_list_exactly_the_schema():
    """docs/recording.md's table is the schema's channels with their units."""
    import re
    from pathlib import Path

    from palpsim.recording import CHANNELS

    text = (Path(__file__).resolve().parents[2] / "docs" / "recording.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| ([^|]+) \|", text, re.M))
    assert {k: v.strip() for k, v in rows.items()} == {k: u for k, (u, _, _) in CHANNELS.items()}


def test_a_full_disk_ends_the_recording_cleanly(tmp_path, monkeypatch):
    """Free space runs out: the recorder stops before HDF5 meets ENOSPC (which leaves a
    file that crashes the process at close), raises one OSError, and every row flushed
    before stays readable."""
    import os

    from palpsim.recording import SPACE_MARGIN_BYTES, RecordingSpaceError

    real = os.statvfs
    free = {"bytes": 10 * SPACE_MARGIN_BYTES}

    class Vfs:
        def __init__(self, p):
            st = real(p)
            self.f_frsize = st.f_frsize
            self.f_bavail = free["bytes"] // st.f_frsize

    monkeypatch.setattr(os, "statvfs", Vfs)  # the environment: a disk filling up
    path = tmp_path / "r.h5"
    rec = Recorder(path, {"encoder_position_m": ((2,), "m")}, sample_period_s=1e-3,
                   flush_interval_s=0.01)
    with pytest.raises(RecordingSpaceError, match="disk full"):
        for i in range(100_000):
            rec.append(time_s=i * 1e-3, encoder_position_m=(i, -i))
            if i == 55:
                free["bytes"] = SPACE_MARGIN_BYTES  # the disk is (almost) full now
    assert rec.closed
    rec.close()  # harmless
    monkeypatch.setattr(os, "statvfs", real)
    d = load_recording(path)
    assert 50 <= len(d.time_s) <= 60
    np.testing.assert_array_equal(d["encoder_position_m"][:, 0], np.arange(len(d.time_s)))


def test_the_loop_never_waits_for_a_stalled_writer(tmp_path):
    """The writer process is frozen (SIGSTOP: a disk that hangs): end_row keeps returning
    without waiting, until the ring is full; then it raises RecordingOverrun (the loop
    stops safe) instead of overwriting rows not yet written. What was written before the
    stall is in the file."""
    import os
    import signal

    from palpsim.runtime.recorder import RecordingOverrun

    path = tmp_path / "stalled.h5"
    rec = Recorder(path, {"encoder_position_m": ((2,), "m")}, sample_period_s=1e-3,
                   flush_interval_s=0.01, buffer_s=0.05)
    assert rec.ring_rows == 50
    for i in range(20):
        rec.append(time_s=i * 1e-3, encoder_position_m=(i, -i))
    rec.flush()
    assert rec.rows_written == 20
    os.kill(rec._proc.pid, signal.SIGSTOP)
    try:
        n = 20
        with pytest.raises(RecordingOverrun, match="ring is full"):
            for n in range(20, 200):
                rec.append(time_s=n * 1e-3, encoder_position_m=(n, -n))
        # the ring holds 50 rows: the 20 written free their slots, so the producer got
        # exactly one ring ahead of the writer (to a chunk) before refusing
        assert 20 + 50 - 10 <= n < 20 + 50
    finally:
        os.kill(rec._proc.pid, signal.SIGCONT)
    rec.close()
    d = load_recording(path)
    assert len(d.time_s) >= 20
    np.testing.assert_array_equal(d["encoder_position_m"][:, 0], np.arange(len(d.time_s)))

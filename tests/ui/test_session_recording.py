"""A trainer recording carries what the trainee asked for (issue 17, item 6): the
pointer's intent, the pressing force and, with 3 axes, the pressing depth, tick by tick,
beside the loop's channels and the case."""

import time

import numpy as np
import pytest

from palpsim.assemble import sim_system
from palpsim.params import preset, three_axis
from palpsim.recording import load_recording
from palpsim.ui.app import build_app
from palpsim.ui.session import TrainerSession

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def _record(s, path, moves):
    """Start the loop, record while ``moves`` (seconds, kwargs of set_finger) are applied."""
    s.start()
    try:
        s.set_finger(**moves[0][1])  # before the recording: its first row has this intent
        time.sleep(0.05)
        s.start_recording(path)
        for i, (wait_s, kw) in enumerate(moves):
            if i:
                s.set_finger(**kw)
            time.sleep(wait_s)
        s.stop_recording()
    finally:
        s.stop()
    return load_recording(path)


def test_the_recording_holds_the_intent_and_the_pressing_force(tmp_path):
    s = TrainerSession(sim_system(preset(), watchdog_s=2.0))
    rec = _record(s, tmp_path / "r.h5",
                  [(0.4, {"position_m": [0.004, -0.012], "press_force_n": 0.0}),
                   (0.4, {"position_m": [-0.006, -0.010], "press_force_n": 1.5})])
    intent, press = np.asarray(rec["finger_intent_m"]), np.asarray(rec["press_force_n"])
    assert intent.shape == (len(rec.time_s), 2) and press.shape == (len(rec.time_s),)
    assert "press_depth_m" not in rec.channels
    first = np.all(intent == [0.004, -0.012], axis=1)
    second = np.all(intent == [-0.006, -0.010], axis=1)
    assert first.sum() > 40 and second.sum() > 40 and (first | second).all()  # 200 Hz
    # the pressing force switched with the second move, in the same tick
    np.testing.assert_array_equal(press[first], 0.0)
    np.testing.assert_array_equal(press[second], 1.5)
    assert np.argmax(second) > np.nonzero(first)[0][-1]  # in that order, no gap
    assert "case_toml" in rec.meta


def test_a_three_axis_recording_holds_the_pressing_depth(tmp_path):
    s = build_app(config=three_axis(), cases_dir=tmp_path / "c",
                  record_dir=tmp_path / "r").session
    rec = _record(s, tmp_path / "r3.h5",
                  [(0.4, {"position_m": [0.0, -0.012], "press_depth_m": 0.0}),
                   (0.4, {"position_m": [0.0, -0.012], "press_depth_m": 0.004})])
    depth = np.asarray(rec["press_depth_m"])
    assert set(np.unique(depth)) == {0.0, 0.004}
    assert np.nonzero(depth == 0.0)[0][-1] < np.nonzero(depth == 0.004)[0][0]


def test_a_restart_after_a_fault_clears_the_faulted_state():
    """The trainer's "restart the loop": the bus said faulted = 1 after the restart (the
    page kept its fault banner and refused the next restart as 'not faulted')."""
    from palpsim.device.safety import FaultCause

    s = TrainerSession(sim_system(preset(), watchdog_s=2.0))
    s.start()
    try:
        time.sleep(0.2)
        s.supervisor._trip(FaultCause.FORCE_LIMIT, "force: test")
        t_end = time.monotonic() + 5.0
        while s.running:
            assert time.monotonic() < t_end, "the loop did not stop on the fault"
            time.sleep(0.02)
        assert s.snapshot()["faulted"] == 1.0
        s.start()
        tick0 = s.snapshot()["tick"]
        while s.snapshot()["tick"] <= tick0 + 5:
            assert time.monotonic() < t_end + 5.0, "the restarted loop does not tick"
            time.sleep(0.02)
        snap = s.snapshot()
        assert s.running and snap["faulted"] == 0.0
    finally:
        s.stop()

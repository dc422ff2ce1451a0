"""A blind exam on the 3-axis trainer (`palpsim serve --axes 3`): the case is drawn with
depth (inclusions in the layered bed), no message carries an inclusion during the exam,
and the result gives the coverage at each pressing level, equal to the offline scores
of the exam's recording."""

import asyncio
import json

import pytest
import websockets
from test_exam_ws import _collect, exam_truth, nested
from test_websocket import _run, _until

from palpsim.exam.cases import generate_case
from palpsim.exam.history import History
from palpsim.exam.scoring import Area, Marker, score_exam
from palpsim.recording import load_recording
from palpsim.tissue import dumps_tissue
from palpsim.ui.exam import levels_of

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def _inclusions_in(m) -> list:
    return nested(m, "inclusions")


def test_a_depth_exam_scores_each_pressing_level_as_offline(server3):
    history = server3.recordings_dir / "exams.db"

    async def go():
        msgs, stop = [], asyncio.Event()
        async with websockets.connect(server3.ws_url) as tr:
            init = await _until(tr, "init")
            reader = asyncio.create_task(_collect(tr, msgs, stop))
            await tr.send(json.dumps({"type": "start_exam", "trainee": "Dee",
                                      "difficulty": "easy"}))
            while not any(m["type"] == "exam" and m.get("active") for m in msgs):
                errors = [m["message"] for m in msgs if m["type"] == "error"]
                assert not errors, errors
                await asyncio.sleep(0.05)
            # press at three depths while moving across the area
            for k, depth in enumerate([0.002] * 15 + [0.007] * 15 + [0.014] * 15):
                await tr.send(json.dumps({"type": "finger", "press_depth_m": depth,
                                          "position_m": [0.003 * (k % 9 - 4), -0.012]}))
                await asyncio.sleep(0.06)
            await tr.send(json.dumps({"type": "place_marker", "position_m": [0.0, 0.0]}))
            await asyncio.sleep(0.3)
            stop.set()
            await reader
            await tr.send(json.dumps({"type": "finish_exam"}))
            return init, msgs, await _until(tr, "exam_result", timeout=20)

    init, during, result = _run(go())
    assert init["config"]["n_axes"] == 3
    assert [m for m in during if _inclusions_in(m)] == []  # blind: no inclusion
    truth_incl = result["truth"]["bed"]["inclusions"]
    assert len(truth_incl) == 1  # easy: one lump, drawn with depth
    # the server's case: the exam's secret seed's draw with depth, under the 3-axis guard
    truth = exam_truth(history, result["id"])
    seed = History(history).exam(result["id"])["seed"]
    assert dumps_tissue(truth) == dumps_tissue(generate_case(
        seed, "easy", stiffness_limit_n_per_m=init["config"]["stiffness_limit_n_per_m"],
        depth=True))
    assert [list(i.center_m) for i in truth.bed.inclusions] == \
        [i["center_m"] for i in truth_incl]
    s = result["scores"]
    assert set(s["coverage_by_level"]) == {"light", "medium", "deep"}
    assert sum(v > 0 for v in s["coverage_by_level"].values()) >= 2
    # offline, from the recording alone (its markers and area are in the file)
    import h5py

    path = server3.recordings_dir / result["recording"]
    with h5py.File(path) as f:
        markers = [Marker(**m) for m in json.loads(f.attrs["exam_markers_json"])]
        half = float(f.attrs["exam_area_half_m"])
    rec = load_recording(path)
    offline = score_exam(rec.time_s, rec["encoder_position_m"], rec["reference_force_n"],
                         markers, truth, Area(half), levels=levels_of(rec, truth))
    for key in ("detected", "missed", "false_positives", "coverage_fraction"):
        assert s[key] == pytest.approx(offline[key]), key
    for lv, v in offline["coverage_by_level"].items():
        assert s["coverage_by_level"][lv] == pytest.approx(v), lv
    # the feedback maps, overall and per level, hold the covered cells the scores count
    maps = result["coverage_map"]
    for rows, frac in [(maps["rows"], s["coverage_fraction"])] + \
            [(maps["by_level"][lv], s["coverage_by_level"][lv]) for lv in maps["by_level"]]:
        assert sum(r.count("1") for r in rows) / sum(len(r) for r in rows) == \
            pytest.approx(frac)

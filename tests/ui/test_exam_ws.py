"""Blind exams over the WebSocket: the trainee's stream carries no lump during the exam,
the server scores the exam from its own recording (the same as offline), the history
keeps it across a server restart, and trainees cannot edit cases."""

import asyncio
import json

import pytest
import websockets
from conftest import INSTRUCTOR_KEY, Server, _free_port
from test_websocket import _run, _until

from palpsim.exam.cases import generate_case
from palpsim.exam.history import History
from palpsim.exam.scoring import Area, Marker, score_exam
from palpsim.recording import load_recording
from palpsim.ui.exam import case_seed

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def exam_case(server, difficulty: str, number: int):
    """The case the server draws for case ``number`` (through its database's secret)."""
    return generate_case(case_seed(History(server.history).secret(), difficulty, number),
                         difficulty)


def offline_scores(path, tissue):
    """Scores from the exam's recording alone: its markers and search area are in it."""
    import h5py

    with h5py.File(path) as f:
        markers = [Marker(**m) for m in json.loads(f.attrs["exam_markers_json"])]
        half = float(f.attrs["exam_area_half_m"])
    rec = load_recording(path)
    return score_exam(rec.time_s, rec["encoder_position_m"], rec["reference_force_n"], markers,
                      tissue, Area(half))

SEED = 11


def nested(m, key: str) -> list:
    """Every item of every list under ``key`` anywhere in message ``m`` (a case, a truth
    or nested deeper)."""
    found = []

    def walk(v):
        if isinstance(v, dict):
            if isinstance(v.get(key), list):
                found.extend(v[key])
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)
    walk(m)
    return found


def _lumps_in(m: dict) -> list:
    """Every lump a message carries."""
    return nested(m, "lumps")


def _http_status(url: str) -> int:
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


async def _collect(ws, into, stop):
    while not stop.is_set():
        try:
            into.append(json.loads(await asyncio.wait_for(ws.recv(), 0.2)))
        except TimeoutError:
            continue


def test_a_blind_exam_from_start_to_history(server_exam, tmp_path):
    truth = exam_case(server_exam, "easy", SEED)
    (lump,) = truth.lumps
    cx, cy = lump.shape.center_m[:2]

    async def go():
        trainee_msgs, stop = [], asyncio.Event()
        async with websockets.connect(server_exam.ws_url) as tr, \
                websockets.connect(server_exam.ws_url + f"?instructor={INSTRUCTOR_KEY}") as ins:
            init_t = await _until(tr, "init")
            init_i = await _until(ins, "init")
            assert (init_t["role"], init_i["role"]) == ("trainee", "instructor")
            # a trainee never edits the case
            await tr.send(json.dumps({"type": "save_case", "name": "x"}))
            assert "only the instructor" in (await _until(tr, "error"))["message"]
            reader = asyncio.create_task(_collect(tr, trainee_msgs, stop))
            await tr.send(json.dumps({"type": "start_exam", "trainee": "Ann",
                                      "difficulty": "easy", "seed": SEED}))
            # a second exam cannot start beside it, and other pages cannot move the finger
            await ins.send(json.dumps({"type": "start_exam", "trainee": "Eve"}))
            assert "one exam at a time" in (await _until(ins, "error"))["message"]
            # the instructor sees the truth once the exam runs; nobody changes the case
            case_i = await _until(ins, "case", timeout=10)
            assert len(case_i["case"]["lumps"]) == 1
            await ins.send(json.dumps({"type": "finger", "position_m": [0.0, 0.0]}))
            assert "only its page" in (await _until(ins, "error"))["message"]
            await ins.send(json.dumps({"type": "load_case", "name": "x"}))
            assert "exam is running" in (await _until(ins, "error"))["message"]
            # palpate round the lump, mark it, finish
            for k in range(40):
                x = cx + 0.004 * (k % 5 - 2)
                await tr.send(json.dumps({"type": "finger", "position_m": [x, cy - 0.016]}))
                await asyncio.sleep(0.025)
            await tr.send(json.dumps({"type": "get_case_toml"}))
            exam = next(m for m in trainee_msgs if m["type"] == "exam")
            status = await asyncio.to_thread(_http_status, server_exam.url
                                             + f"recordings/exam-{exam['id']}.h5")
            assert status == 403  # the running exam's recording (it holds the case)
            await tr.send(json.dumps({"type": "place_marker", "position_m": [cx + 0.001, cy],
                                      "radius_m": lump.shape.radius_m, "hardness": "hard"}))
            await tr.send(json.dumps({"type": "place_marker", "position_m": [-cx, -cy]}))
            await asyncio.sleep(0.5)
            stop.set()
            await reader
            await tr.send(json.dumps({"type": "finish_exam"}))
            result = await _until(tr, "exam_result", timeout=20)
            after = await _until(tr, "case")
            return init_t, trainee_msgs, result, after

    init_t, during, result, after = _run(go())
    assert init_t["exam"]["active"] is False and len(_lumps_in(init_t["case"])) == 1
    # the blindness: nothing the trainee received during the exam holds a lump
    assert any(m["type"] == "exam" and m.get("active") for m in during)
    assert [m for m in during if _lumps_in(m)] == []
    assert any(m["type"] == "error" and "hidden" in m["message"] for m in during)
    assert any(m["type"] == "markers" and len(m["markers"]) == 2 for m in during)
    # nothing to rebuild the case from: the exam's messages carry these keys only (no
    # case name, no case number)
    allowed = {"type", "active", "id", "trainee", "elapsed_s", "n_markers", "client",
               "starting", "abandoned"}
    assert all(set(m) <= allowed for m in during if m["type"] == "exam")
    assert all(set(m["exam"]) <= allowed for m in during if m["type"] == "state")
    # the truth to the exam's page; every page gets back the case of before
    assert len(result["truth"]["lumps"]) == 1
    assert after["case"] == init_t["case"]
    s = result["scores"]
    assert (s["detected"], s["missed"], s["false_positives"]) == (1, 0, 1)
    assert s["localisation_error_mm"] == pytest.approx(1.0, abs=1e-6)
    # the finished exam's file (it holds the case): its trainee's key or the instructor's
    url = server_exam.url + f"recordings/{result['recording']}"
    assert _http_status(url) == 403
    assert _http_status(url + f"?exam_key={result['recording_key']}") == 200
    assert _http_status(url + f"?instructor={INSTRUCTOR_KEY}") == 200
    # the same scores offline, from the exam's recording alone
    offline = offline_scores(server_exam.recordings_dir / result["recording"], truth)
    for k in ("detected", "missed", "false_positives", "localisation_error_mm",
              "coverage_fraction", "strip_adherence", "duration_s"):
        assert offline[k] == pytest.approx(s[k]), k
    assert s["duration_s"] > 1.0
    # the recording carries the exam and its case
    import h5py

    with h5py.File(server_exam.recordings_dir / result["recording"]) as f:
        assert f.attrs["trainee"] == "Ann" and int(f.attrs["exam_id"]) == result["id"]
        assert "[[lumps]]" in f.attrs["case_toml"]


def test_an_exam_whose_page_leaves_frees_the_device(server_exam):
    async def go():
        async with websockets.connect(server_exam.ws_url) as tr:
            await tr.send(json.dumps({"type": "start_exam", "trainee": "Gone"}))
            assert (await _until(tr, "exam"))["active"]
        async with websockets.connect(server_exam.ws_url) as other:
            await asyncio.sleep(0.5)
            return (await _until(other, "state"))["exam"]

    assert _run(go())["active"] is False
    assert "Gone" not in [e["trainee"] for e in History(server_exam.history).exams()]


def test_the_history_survives_a_server_restart(server_exam, tmp_path):
    """Run after the exam above (same server): a second server on the same database
    lists it."""
    before = [e["trainee"] for e in History(server_exam.history).exams()]
    assert "Ann" in before
    srv = Server(tmp_path, _free_port(), ("--history", str(server_exam.history),
                                          "--instructor-key", INSTRUCTOR_KEY))
    try:
        srv.start()

        async def go():
            async with websockets.connect(srv.ws_url) as ws:
                await ws.send(json.dumps({"type": "start_exam", "trainee": "Ben",
                                          "difficulty": "hard", "seed": 3}))
                st = await _until(ws, "exam")
                await ws.send(json.dumps({"type": "finish_exam"}))
                return st, await _until(ws, "exam_result", timeout=20)

        st, res = _run(go())
        assert st["active"] and st["trainee"] == "Ben"
    finally:
        srv.stop()
    names = [e["trainee"] for e in History(server_exam.history).exams()]
    assert names == [*before, "Ben"] and res["scores"]["n_markers"] == 0

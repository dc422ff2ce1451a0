"""Blind exams over the WebSocket (issue 31): the instructor authors and saves a case
privately and assigns it; only the trainee's key starts it, a reconnect with the key
resumes it with its markers, markers land where the trainee aims, the truth goes to the
trainee once, the history keeps how each exam ended; nothing a trainee page receives
holds the case, its recordings or the saved cases' names; renames never lose a case."""

import asyncio
import json
import time
import tomllib

import pytest
import websockets
from conftest import INSTRUCTOR_KEY, Server, _free_port, ui_lump_stiffness_n_per_m
from test_websocket import _run, _until

from palpsim.exam.cases import generate_case
from palpsim.exam.history import History
from palpsim.exam.scoring import Area, Marker, score_exam
from palpsim.recording import load_recording
from palpsim.tissue import Tissue, dumps_tissue

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def exam_truth(history_path, exam_id: int) -> Tissue:
    """The case exam ``exam_id`` ran on, as the history keeps it (the instructor's view)."""
    row = History(history_path).exam(exam_id)
    return Tissue.from_dict(tomllib.loads(row["case_toml"]))


def offline_scores(path, tissue):
    """Scores from the exam's recording alone: its markers and search area are in it."""
    import h5py

    with h5py.File(path) as f:
        markers = [Marker(**m) for m in json.loads(f.attrs["exam_markers_json"])]
        half = float(f.attrs["exam_area_half_m"])
    rec = load_recording(path)
    return score_exam(rec.time_s, rec["encoder_position_m"], rec["reference_force_n"], markers,
                      tissue, Area(half))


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


CENTRES_M = ((-0.007, 0.004), (0.007, 0.004))
RADIUS_M = 0.004


def two_lumps(init: dict) -> dict:
    """The instructor's private case: two lumps below the guard."""
    kn = ui_lump_stiffness_n_per_m(init["config"]["stiffness_limit_n_per_m"])
    return {"description": "two lumps side by side",
            "lumps": [{"shape": "sphere", "name": f"lump {k}", "center_m": list(c),
                       "radius_m": RADIUS_M, "normal_stiffness_n_per_m": kn,
                       "tangential_stiffness_n_per_m": 0.0}
                      for k, c in enumerate(CENTRES_M)]}


def _holds_authored(m) -> bool:
    """Whether message ``m`` carries a lump at one of the authored centres."""
    return any(isinstance(lp, dict) and tuple(lp.get("center_m", ())[:2]) in CENTRES_M
               for lp in _lumps_in(m))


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


async def assign(server, trainee: str, **case) -> str:
    """The instructor assigns ``trainee`` an exam (``case=NAME`` or ``difficulty=D``);
    the key the trainee's page opens it with."""
    async with websockets.connect(server.ws_url + f"?instructor={INSTRUCTOR_KEY}") as ins:
        await ins.send(json.dumps({"type": "assign_exam", "trainee": trainee, **case}))
        return (await _until(ins, "assigned"))["key"]


async def _save_two_lumps_and_assign(ins, init_i, trainee: str) -> dict:
    """On the instructor's connection ``ins``: save :func:`two_lumps` as "two-lumps" and
    assign it to ``trainee``; the ``assigned`` reply."""
    await ins.send(json.dumps({"type": "save_case", "name": "two-lumps",
                               "overwrite": True, "case": two_lumps(init_i)}))
    await _until(ins, "cases")
    await ins.send(json.dumps({"type": "assign_exam", "trainee": trainee,
                               "case": "two-lumps"}))
    return await _until(ins, "assigned")


async def _aim_and_mark(ws, centres, radius_m=None):
    """Send the finger to each centre (the lump pushes the platform aside) and mark it."""
    for x, y in centres:
        for _ in range(10):
            await ws.send(json.dumps({"type": "finger", "position_m": [x, y]}))
            await asyncio.sleep(0.03)
        msg = {"type": "place_marker", **({"radius_m": radius_m} if radius_m else {})}
        await ws.send(json.dumps(msg))
        await _until(ws, "markers")


def test_an_assigned_exam_from_private_authoring_to_history(server_exam):
    ins_url = server_exam.ws_url + f"?instructor={INSTRUCTOR_KEY}"

    async def go():
        seen, stop = [], asyncio.Event()
        async with websockets.connect(server_exam.ws_url) as tr, \
                websockets.connect(ins_url) as ins:
            init_t, init_i = await _until(tr, "init"), await _until(ins, "init")
            reader = asyncio.create_task(_collect(tr, seen, stop))
            # authored and saved privately: not applied, not sent to the trainee
            await ins.send(json.dumps({"type": "save_case", "name": "two-lumps",
                                       "overwrite": True, "case": two_lumps(init_i)}))
            assert (await _until(ins, "cases"))["saved"] == "two-lumps"
            await ins.send(json.dumps({"type": "load_case", "name": "two-lumps"}))
            draft = await _until(ins, "draft")
            # a trainee page without an assigned exam cannot start one; nor can the
            # instructor's (it assigns)
            await tr.send(json.dumps({"type": "start_exam", "case": "two-lumps"}))
            await ins.send(json.dumps({"type": "start_exam"}))
            refused_i = await _until(ins, "error")
            await ins.send(json.dumps({"type": "assign_exam", "trainee": "Ann",
                                       "case": "two-lumps"}))
            a = await _until(ins, "assigned")
            async with websockets.connect(server_exam.ws_url + f"?exam={a['key']}") as ann:
                init_a = await _until(ann, "init")
                await ann.send(json.dumps({"type": "start_exam"}))
                started = await _until(ann, "exam", timeout=10)
                await ins.send(json.dumps({"type": "finger", "position_m": [0.0, 0.0]}))
                finger_i = await _until(ins, "error")
                await _aim_and_mark(ann, CENTRES_M[:1], RADIUS_M)
            # the page reloads mid-exam: its key resumes the exam with its marker
            async with websockets.connect(server_exam.ws_url + f"?exam={a['key']}") as ann2:
                resumed = await _until(ann2, "init")
                await _aim_and_mark(ann2, CENTRES_M[1:], RADIUS_M)
                await ann2.send(json.dumps({"type": "finish_exam"}))
                result = await _until(ann2, "exam_result", timeout=20)
            async with websockets.connect(server_exam.ws_url + f"?exam={a['key']}") as late:
                spent = await _until(late, "exam_link_refused")
            # the same case again for Ann, who has seen its truth: a retake
            await ins.send(json.dumps({"type": "assign_exam", "trainee": "Ann",
                                       "case": "two-lumps"}))
            b = await _until(ins, "assigned")
            async with websockets.connect(server_exam.ws_url + f"?exam={b['key']}") as ann3:
                await ann3.send(json.dumps({"type": "start_exam"}))
                again = await _until(ann3, "exam", timeout=10)
                await ann3.send(json.dumps({"type": "finish_exam"}))
                await _until(ann3, "exam_result", timeout=20)
            await asyncio.sleep(0.3)
            stop.set()
            await reader
            return (init_t, init_i, draft, refused_i, a, init_a, started, finger_i, resumed,
                    result, spent, again, seen)

    (init_t, init_i, draft, refused_i, a, init_a, started, finger_i, resumed, result, spent,
     again, seen) = _run(go())
    assert (init_t["role"], init_i["role"]) == ("trainee", "instructor")
    assert init_t["cases"] == [] and init_t["case_descriptions"] == {}  # no saved names
    assert len(draft["case"]["lumps"]) == 2  # the instructor's draft
    assert "assigns" in refused_i["message"]
    assert any(m["type"] == "error" and "no exam is assigned" in m["message"] for m in seen)
    assert init_a["role"] == "trainee" and init_a["my_exam"] == {"running": False,
                                                                 "trainee": "Ann"}
    assert started["active"] and started["mine"] and started["key"] == a["key"]
    assert "only its page" in finger_i["message"]
    assert resumed["my_exam"]["running"] and len(resumed["my_exam"]["markers"]) == 1
    assert resumed["case_hidden"] and not _holds_authored(resumed)
    # the plain trainee page never received the authored case, the truth or a key, and
    # during the exam not the finger either (its path and forces map the lumps)
    assert not any(_holds_authored(m) for m in seen)
    during = [m for m in seen if m["type"] == "state" and m["exam"].get("active")]
    assert during and all("position_m" not in m and "force_n" not in m and m["withheld"]
                          for m in during)
    assert not any(m["type"] in ("exam_result", "draft", "assigned") for m in seen)
    assert not any("key" in m for m in seen if m["type"] == "exam")
    # markers where the trainee aimed: at the centres, whatever the lumps did to the finger
    s = result["scores"]
    assert (s["detected"], s["missed"], s["false_positives"]) == (2, 0, 0)
    assert s["localisation_error_mm"] < 0.5
    assert s["diameter_error_mm"] == pytest.approx(0.0, abs=1e-9)
    assert len(result["truth"]["lumps"]) == 2
    assert "was used" in spent["message"]
    # the history: finished, its case, the retake flagged
    h = History(server_exam.history)
    first, second = h.exam(result["id"]), h.exam(again["id"])
    assert (first["trainee"], first["case_name"], first["outcome"]) == ("Ann", "two-lumps",
                                                                       "finished")
    assert first["retake_after_reveal"] == 0 and second["retake_after_reveal"] == 1
    assert first["revealed_s"] is not None
    # the same scores offline, from the exam's recording alone
    truth = exam_truth(server_exam.history, result["id"])
    offline = offline_scores(server_exam.recordings_dir / result["recording"], truth)
    for k in ("detected", "missed", "false_positives", "localisation_error_mm",
              "coverage_fraction", "strip_adherence", "duration_s"):
        assert offline[k] == pytest.approx(s[k]), k
    # the finished exam's file (it holds the case): its trainee's key or the instructor's
    url = server_exam.url + f"recordings/{result['recording']}"
    assert _http_status(url) == 403
    assert _http_status(url + f"?exam_key={result['recording_key']}") == 200
    assert _http_status(url + f"?instructor={INSTRUCTOR_KEY}") == 200


def test_a_generated_exam_is_drawn_from_its_own_secret_seed(server_exam):
    ins_url = server_exam.ws_url + f"?instructor={INSTRUCTOR_KEY}"

    async def go():
        async with websockets.connect(ins_url) as ins:
            keys = []
            for _ in range(2):
                await ins.send(json.dumps({"type": "assign_exam", "trainee": "Gen",
                                           "difficulty": "easy"}))
                keys.append((await _until(ins, "assigned"))["key"])
        async with websockets.connect(server_exam.ws_url + f"?exam={keys[0]}") as tr:
            await tr.send(json.dumps({"type": "start_exam"}))
            st = await _until(tr, "exam", timeout=10)
            await tr.send(json.dumps({"type": "finish_exam"}))
            await _until(tr, "exam_result", timeout=20)
        return keys, st

    keys, st = _run(go())
    h = History(server_exam.history)
    a, b = (h.assignment(k) for k in keys)
    assert a["seed"] != b["seed"]  # "easy" is not one case for everyone
    row = h.exam(st["id"])
    assert row["seed"] == a["seed"] and row["difficulty"] == "easy"
    # the instructor draws it again from the stored seed
    assert row["case_toml"] == dumps_tissue(generate_case(a["seed"], "easy"))
    assert set(st) <= {"type", "active", "id", "trainee", "elapsed_s", "n_markers", "key",
                       "mine"}  # nothing to rebuild the case from


def test_a_trainee_sees_no_recording_and_a_loaded_case_stays_the_instructors(server_exam):
    ins_url = server_exam.ws_url + f"?instructor={INSTRUCTOR_KEY}"

    async def go():
        seen, stop = [], asyncio.Event()
        async with websockets.connect(server_exam.ws_url) as tr, \
                websockets.connect(ins_url) as ins:
            init_i = await _until(ins, "init")
            await _until(tr, "init")
            reader = asyncio.create_task(_collect(tr, seen, stop))
            await ins.send(json.dumps({"type": "save_case", "name": "two-lumps",
                                       "overwrite": True, "case": two_lumps(init_i)}))
            await _until(ins, "cases")
            await ins.send(json.dumps({"type": "load_case", "name": "two-lumps"}))
            await _until(ins, "draft")
            await ins.send(json.dumps({"type": "record", "on": True}))
            rec = await _until(ins, "recording")
            await asyncio.sleep(0.5)
            st_i = await _until(ins, "state")
            status_running = await asyncio.to_thread(
                _http_status, server_exam.url + f"recordings/{rec['name']}")
            await ins.send(json.dumps({"type": "record", "on": False}))
            await _until(ins, "recording")
            for msg in ({"type": "record", "on": True}, {"type": "get_case_toml"},
                        {"type": "set_rendering", "method": "damped"},
                        {"type": "assign_exam", "trainee": "Me", "difficulty": "easy"}):
                await tr.send(json.dumps(msg))
            await asyncio.sleep(0.5)
            stop.set()
            await reader
            return rec, st_i, status_running, seen

    rec, st_i, status_running, seen = _run(go())
    assert "path" not in rec and st_i["recording"] == rec["name"]
    states = [m for m in seen if m["type"] == "state"]
    assert states and all(m["recording"] is None for m in states)
    assert not any(_holds_authored(m) for m in seen)  # the instructor's load: a draft
    url = server_exam.url + f"recordings/{rec['name']}"
    assert status_running == 403 and _http_status(url) == 403
    assert _http_status(url + f"?instructor={INSTRUCTOR_KEY}") == 200
    refusals = [m["message"] for m in seen if m["type"] == "error"]
    assert len(refusals) == 4 and all("only the instructor" in r for r in refusals), refusals


def test_a_slow_case_change_sent_before_an_exam_never_lands_in_it(server_exam):
    """A case whose check takes long (a mesh lump never built before) is sent, then the
    exam starts at once: the change is refused where it would take effect."""
    ins_url = server_exam.ws_url + f"?instructor={INSTRUCTOR_KEY}"
    mesh = {"lumps": [{"shape": "mesh", "center_m": [0.0, 0.0], "generate": "lobulated",
                       "seed": int(time.time()) % 100_000 + 1000,
                       "normal_stiffness_n_per_m": 300.0}]}

    async def go():
        async with websockets.connect(ins_url) as ins:
            init_i = await _until(ins, "init")
            a = await _save_two_lumps_and_assign(ins, init_i, "Sam")
            async with websockets.connect(server_exam.ws_url + f"?exam={a['key']}") as tr:
                await _until(tr, "init")
                await ins.send(json.dumps({"type": "set_case", "case": mesh}))
                await tr.send(json.dumps({"type": "start_exam"}))
                started = await _until(tr, "exam", timeout=10)
                refused = await _until(ins, "error", timeout=60)  # after the mesh's check
                await asyncio.sleep(0.3)
                await tr.send(json.dumps({"type": "finish_exam"}))
                result = await _until(tr, "exam_result", timeout=20)
        return started, refused, result

    started, refused, result = _run(go())
    assert started["active"]
    assert "exam is running" in refused["message"]
    assert [lp["shape"] for lp in result["truth"]["lumps"]] == ["sphere", "sphere"]


def test_an_assigned_exam_that_cannot_start_leaves_its_link_and_the_case(server_exam):
    """A start refused half-way (a recording runs) keeps nothing: the case in use, no
    history row, and the link still starts the exam once the recording stops."""
    ins_url = server_exam.ws_url + f"?instructor={INSTRUCTOR_KEY}"

    async def go():
        async with websockets.connect(ins_url) as ins:
            init_i = await _until(ins, "init")
            a = await _save_two_lumps_and_assign(ins, init_i, "Una")
            await ins.send(json.dumps({"type": "record", "on": True}))
            await _until(ins, "recording")
            async with websockets.connect(server_exam.ws_url + f"?exam={a['key']}") as tr:
                await _until(tr, "init")
                await tr.send(json.dumps({"type": "start_exam"}))
                got = {}
                while len(got) < 2:  # the case is sent back, then the refusal
                    m = json.loads(await asyncio.wait_for(tr.recv(), 10))
                    if m["type"] in ("case", "error"):
                        got[m["type"]] = m
                refused, case_after = got["error"], got["case"]
                await asyncio.sleep(0.2)
                still = (await _until(ins, "state"))["recording"]  # the instructor's own
                await ins.send(json.dumps({"type": "record", "on": False}))
                stopped = await _until(ins, "recording")
                await tr.send(json.dumps({"type": "start_exam"}))
                started = await _until(tr, "exam", timeout=10)
                await tr.send(json.dumps({"type": "finish_exam"}))
                await _until(tr, "exam_result", timeout=20)
        return init_i, refused, case_after, started, still, stopped

    init_i, refused, case_after, started, still, stopped = _run(go())
    assert "a recording is running" in refused["message"]
    assert still is not None and stopped["name"] == still  # the refused start left it alone
    assert case_after["case"] == init_i["case"] and not _holds_authored(case_after)
    assert started["active"] and started["trainee"] == "Una"
    una = [e for e in History(server_exam.history).exams() if e["trainee"] == "Una"]
    assert len(una) == 1 and una[0]["outcome"] == "finished"


def test_a_hundred_rename_races_lose_no_case(server_exam):
    ins_url = server_exam.ws_url + f"?instructor={INSTRUCTOR_KEY}"
    cases = server_exam.cases_dir

    async def go():
        async with websockets.connect(ins_url) as one, websockets.connect(ins_url) as two:
            await _until(one, "init")
            await _until(two, "init")
            for k in range(100):
                for name in (f"race-a{k}", f"race-b{k}"):
                    await one.send(json.dumps({"type": "save_case", "name": name,
                                               "case": {"lumps": []}}))
                    while (await _until(one, "cases")).get("saved") != name:
                        pass  # the list another page's rename sent
                await asyncio.gather(
                    one.send(json.dumps({"type": "rename_case", "name": f"race-a{k}",
                                         "new_name": f"race-c{k}"})),
                    two.send(json.dumps({"type": "rename_case", "name": f"race-b{k}",
                                         "new_name": f"race-c{k}"})))
                await asyncio.gather(_reply(one), _reply(two))
                await asyncio.sleep(0.01)  # under the per-connection message rate

    async def _reply(ws):
        while True:
            m = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if m["type"] in ("cases", "error") and ("renamed" in m or m["type"] == "error"):
                return m

    _run(go())
    for k in range(100):
        left = sorted(p.stem for p in cases.glob(f"race-?{k}.toml"))
        assert len(left) == 2 and f"race-c{k}" in left, (k, left)


def test_an_exam_resumes_on_return_and_ends_abandoned_when_its_page_stays_away(tmp_path):
    """Without roles (a page's own exam) and a short wait (--exam-resume-s 1.5)."""
    srv = Server(tmp_path, _free_port(), ("--exam-resume-s", "1.5"))
    try:
        srv.start()

        async def go():
            async with websockets.connect(srv.ws_url) as tr:
                await tr.send(json.dumps({"type": "start_exam", "trainee": "Gone",
                                          "difficulty": "easy"}))
                st = await _until(tr, "exam", timeout=10)
                await tr.send(json.dumps({"type": "place_marker"}))
                await _until(tr, "markers")
            await asyncio.sleep(0.5)
            async with websockets.connect(srv.ws_url + f"?exam={st['key']}") as back:
                resumed = await _until(back, "init")
            async with websockets.connect(srv.ws_url) as other:
                await _until(other, "init")
                ended = await _until(other, "exam", timeout=10)
                await asyncio.sleep(0.3)
                after = await _until(other, "state")
            return st, resumed, ended, after

        st, resumed, ended, after = _run(go())
    finally:
        srv.stop()
    assert resumed["my_exam"]["running"] and len(resumed["my_exam"]["markers"]) == 1
    assert ended["abandoned"] and "did not come back within 1.5 s" in ended["cause"]
    assert after["exam"]["active"] is False
    row = History(srv.recordings_dir / "exams.db").exam(st["id"])
    assert row["outcome"].startswith("abandoned: the trainee's page left")


def test_the_history_survives_a_server_restart(server_exam, tmp_path):
    """Run after the exams above (same database): a second server lists them and adds."""
    before = [e["trainee"] for e in History(server_exam.history).exams()]
    assert "Ann" in before
    srv = Server(tmp_path, _free_port(), ("--history", str(server_exam.history)))
    try:
        srv.start()

        async def go():
            async with websockets.connect(srv.ws_url) as ws:
                await ws.send(json.dumps({"type": "start_exam", "trainee": "Ben",
                                          "difficulty": "hard"}))
                st = await _until(ws, "exam", timeout=10)
                await ws.send(json.dumps({"type": "finish_exam"}))
                return st, await _until(ws, "exam_result", timeout=20)

        st, res = _run(go())
        assert st["active"] and st["trainee"] == "Ben"
    finally:
        srv.stop()
    names = [e["trainee"] for e in History(server_exam.history).exams()]
    assert names == [*before, "Ben"] and res["scores"]["n_markers"] == 0

"""The instructor's page across trainees (issue 17, item 4): every finished exam of every
trainee from the database, per-trainee sums that equal the stored scores, a progress
plot, CSV; only with the instructor's key; linked from the instructor's trainer page."""

import asyncio
import csv
import io
import json
import re
import urllib.error
import urllib.request

import pytest
import websockets
from conftest import INSTRUCTOR_KEY, open_trainer
from test_exam_ws import assign, exam_truth
from test_websocket import _run, _until

from palpsim.exam.history import History

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=20) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, b""


def _exam(server, trainee: str, mark: bool) -> None:
    """A short blind exam assigned to ``trainee`` over the WebSocket: a few moves, one
    marker on the lump (where the history says it is) or none."""

    async def go():
        key = await assign(server, trainee, difficulty="easy")
        async with websockets.connect(server.ws_url + f"?exam={key}") as tr:
            await _until(tr, "init")
            await tr.send(json.dumps({"type": "start_exam"}))
            st = await _until(tr, "exam", timeout=20)
            (lump,) = exam_truth(server.history, st["id"]).lumps
            cx, cy = lump.shape.center_m[:2]
            for k in range(10):
                await tr.send(json.dumps({"type": "finger",
                                          "position_m": [cx + 0.002 * (k % 3), cy - 0.015]}))
                await asyncio.sleep(0.03)
            if mark:
                await tr.send(json.dumps({"type": "place_marker", "position_m": [cx, cy]}))
                await _until(tr, "markers")
            await tr.send(json.dumps({"type": "finish_exam"}))
            return await _until(tr, "exam_result", timeout=20)
    return _run(go())


@pytest.fixture(scope="module")
def two_trainees(server_exam):
    return [_exam(server_exam, "Quinn", True), _exam(server_exam, "Quinn", False),
            _exam(server_exam, "Ravi", True)]


def test_the_instructor_page_lists_every_trainee_from_the_database(server_exam, two_trainees):
    base = server_exam.url + "instructor"
    assert _get(base)[0] == 403 and _get(base + "?instructor=wrong")[0] == 403
    status, body = _get(base + f"?instructor={INSTRUCTOR_KEY}")
    assert status == 200
    html = body.decode()
    stored = History(server_exam.history).exams()
    for name in ("Quinn", "Ravi"):
        mine = [e["scores"] for e in stored if e["trainee"] == name]
        row = re.search(rf'<tr data-trainee="{name}">(.*?)</tr>', html, re.S).group(1)
        cells = re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)
        assert cells[1] == str(len(mine))
        found = sum(s["detected"] for s in mine)
        assert cells[2] == f"{found} / {sum(s['n_lumps'] for s in mine)}"
    for e in stored:  # every exam has its row, with its recording linked with the key
        assert f'<tr data-id="{e["id"]}">' in html
    rec = two_trainees[0]["recording"]
    assert f'href="/recordings/{rec}?instructor={INSTRUCTOR_KEY}"' in html
    # one trainee only
    html_q = _get(base + f"?instructor={INSTRUCTOR_KEY}&trainee=Quinn")[1].decode()
    assert 'data-trainee="Ravi"' not in html_q and 'data-trainee="Quinn"' in html_q


def test_csv_and_progress_plot_need_the_key(server_exam, two_trainees):
    base = server_exam.url + "instructor/"
    assert _get(base + "exams.csv")[0] == 403 and _get(base + "progress.png")[0] == 403
    status, body = _get(base + f"exams.csv?instructor={INSTRUCTOR_KEY}&trainee=Ravi")
    rows = list(csv.DictReader(io.StringIO(body.decode())))
    assert status == 200 and rows and {r["trainee"] for r in rows} == {"Ravi"}
    status, png = _get(base + f"progress.png?instructor={INSTRUCTOR_KEY}")
    assert status == 200 and png[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_instructor_trainer_page_links_to_it(server_exam, browser, two_trainees):
    for pg in open_trainer(browser, server_exam.url + f"?instructor={INSTRUCTOR_KEY}"):
        link = pg.locator("#instructor-link")
        assert link.is_visible()
        href = link.get_attribute("href")
        assert href == f"/instructor?instructor={INSTRUCTOR_KEY}"
        other = browser.new_page()
        other.goto(server_exam.url.rstrip("/") + href)
        assert other.locator("#trainees tr[data-trainee]").count() >= 2
        other.close()
    for pg in open_trainer(browser, server_exam.url):  # a trainee: no link
        assert pg.locator("#instructor-link").is_hidden()


def test_a_trainee_gets_no_case_descriptions_and_every_page_sees_the_new_list(server_exam,
                                                                            server):
    """A saved case may be given as an exam and its name or description may tell its
    lumps: a trainee's page gets no saved case at all. After a save every other page's
    list follows."""
    async def roles():
        async with websockets.connect(server_exam.ws_url) as tr, \
                websockets.connect(server_exam.ws_url + f"?instructor={INSTRUCTOR_KEY}") as ins:
            t, i = await _until(tr, "init"), await _until(ins, "init")
            await ins.send(json.dumps({"type": "save_case", "name": "described",
                                       "overwrite": True}))
            mine = await _until(ins, "cases")
            theirs = await _until(tr, "cases")
            await tr.send(json.dumps({"type": "list_cases"}))
            listed = await _until(tr, "cases")
            return t, i, mine, theirs, listed
    t, i, mine, theirs, listed = _run(roles())
    assert t["role"] == "trainee" and t["case_descriptions"] == {}
    assert i["role"] == "instructor"
    assert "described" in mine["cases"] and "described" in mine["descriptions"]
    assert theirs["cases"] == [] and theirs["descriptions"] == {}
    assert listed["cases"] == [] and listed["descriptions"] == {}

    async def two_pages():  # without roles: the other page's list follows a save
        async with websockets.connect(server.ws_url) as a, \
                websockets.connect(server.ws_url) as b:
            await _until(a, "init")
            await _until(b, "init")
            await a.send(json.dumps({"type": "save_case", "name": "seen-by-b",
                                     "overwrite": True}))
            return await _until(b, "cases")
    seen = _run(two_pages())
    assert "seen-by-b" in seen["cases"] and "seen-by-b" in seen["descriptions"]

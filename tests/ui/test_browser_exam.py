"""A trainee takes an assigned blind exam in the browser: the page shows only what a
trainee uses, never holds the lumps until the end, and the scores it shows equal the
ones computed offline from the exam's recording."""

import pytest
from conftest import open_trainer
from test_exam_ws import assign, exam_truth, nested, offline_scores
from test_websocket import _run

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


@pytest.fixture
def trainee_page(server_exam, browser):
    key = _run(assign(server_exam, "Pat", difficulty="easy"))
    yield from open_trainer(browser, server_exam.url + f"?exam={key}")


def test_a_trainee_exam_in_the_page_scores_as_offline(trainee_page, server_exam):
    pg = trainee_page
    # a trainee's page: no editor, library, rendering or recording controls
    for sel in ("#apply-case", "#add-lump", "#save-case", "#record", "#rendering-method",
                "#assign-exam", "#trainee"):
        assert pg.locator(sel).is_hidden(), sel
    assert "assigned to you" in pg.inner_text("#exam-assigned")
    pg.click("#start-exam")
    pg.wait_for_selector("#exam-live", state="visible", timeout=10000)
    pg.wait_for_function("window.__palpsim.case && window.__palpsim.case.lumps.length === 0 "
                         "&& window.__palpsim.lastState.exam.active", timeout=5000)
    truth = exam_truth(server_exam.history, pg.evaluate("window.__palpsim.lastState.exam.id"))
    (lump,) = truth.lumps
    cx, cy = (1e3 * v for v in lump.shape.center_m[:2])
    # drag the finger from the start point toward the lump's lower edge, as a hand would
    x0, y0 = pg.evaluate("window.__palpsim.projectMm(0, -18)")
    pg.mouse.move(x0, y0)
    pg.mouse.down()
    for k in range(1, 31):
        x, y = pg.evaluate(f"window.__palpsim.projectMm({cx * k / 30}, "
                           f"{-18 + (cy - 18 - lump.shape.radius_m * 1e3 + 14) * k / 30})")
        pg.mouse.move(x, y)
        pg.wait_for_timeout(50)
    pg.mouse.up()
    pg.wait_for_timeout(500)
    assert pg.evaluate("window.__palpsim.case.lumps.length") == 0  # still blind
    pg.fill("#mark-size", f"{2e3 * lump.shape.radius_m:.0f}")
    pg.select_option("#mark-hardness", "hard")
    pg.click("#mark")
    pg.wait_for_function("window.__palpsim.exam.markers.length === 1", timeout=5000)
    # the marker is drawn; no truth before the end
    assert pg.evaluate("window.__palpsim.overlay") == {"markers": 1, "truth": 0, "pairs": 0}
    # a reload mid-exam resumes it, with its marker, still blind
    pg.reload()
    pg.wait_for_function("window.__palpsim.exam && window.__palpsim.exam.markers.length === 1",
                         timeout=20000)
    pg.wait_for_selector("#exam-live", state="visible", timeout=5000)
    assert pg.evaluate("window.__palpsim.case.lumps.length") == 0
    pg.click("#finish-exam")
    pg.wait_for_selector("#exam-result", state="visible", timeout=20000)
    # then the truth is drawn beside it, a matched pair joined
    overlay = pg.evaluate("window.__palpsim.overlay")
    # the truth arrives after the end, beside the marker
    assert pg.locator("#truth tr").count() == 2  # a header and the one lump
    shown = pg.evaluate("""Object.fromEntries([...document.querySelectorAll('#scores tr')]
                           .map(r => [r.dataset.key, r.dataset.value]))""")
    assert overlay == {"markers": 1, "truth": 1, "pairs": int(float(shown["detected"]))}
    # the feedback map: as many covered cells as the coverage score says
    cells = pg.evaluate("""[...document.querySelectorAll('canvas.coverage-map')]
                           .map(c => [c.dataset.level, +c.dataset.covered, +c.dataset.cells])""")
    assert [c[0] for c in cells] == ["all"]  # 2 axes: no pressing levels
    assert cells[0][1] / cells[0][2] == pytest.approx(float(shown["coverage_fraction"]))
    # the force profile: its peak is the largest force the scores give
    prof = pg.evaluate("[+document.querySelector('canvas.force-profile').dataset.points, "
                       "+document.querySelector('canvas.force-profile').dataset.max]")
    assert 10 < prof[0] <= 400 and prof[1] == pytest.approx(float(shown["max_force_n"]))
    # one case on the plate: the truth rings, not the practice lumps beside them; the
    # spent link offers no new start; closing the result shows the practice case again
    assert not pg.evaluate("window.__palpsim.lumpsShown()")
    assert pg.locator("#start-exam").is_hidden()
    assert "exam finished" in pg.inner_text("#exam-assigned")
    name = pg.get_attribute("#exam-recording", "data-name")
    offline = offline_scores(server_exam.recordings_dir / name, truth)
    for key in ("detected", "missed", "false_positives", "coverage_fraction",
                "strip_adherence", "duration_s"):
        assert float(shown[key]) == pytest.approx(offline[key]), key
    if offline["localisation_error_mm"] is None:
        assert shown["localisation_error_mm"] == ""
    else:
        assert float(shown["localisation_error_mm"]) == pytest.approx(
            offline["localisation_error_mm"])
    assert offline["n_markers"] == 1 and offline["duration_s"] > 1.0
    pg.click("#close-result")
    assert pg.evaluate("window.__palpsim.lumpsShown()")
    assert pg.evaluate("window.__palpsim.overlay")["truth"] == 0


def test_a_stalled_server_mid_exam_shows_no_updates_and_then_what_became_of_it(browser,
                                                                                tmp_path):
    """SIGSTOP the server for 3 s during an exam: within a second the page says it gets
    no updates; after SIGCONT it says whether the exam runs on, paused by the loop's
    fault (the watchdog saw the stall) or abandoned."""
    import os
    import signal
    import time

    from conftest import Server, _free_port

    srv = Server(tmp_path, _free_port())
    try:
        srv.start()
        for pg in open_trainer(browser, srv.url):
            pg.fill("#trainee", "Sid")
            pg.click("#start-exam")
            pg.wait_for_selector("#exam-live", state="visible", timeout=10000)
            os.kill(srv.proc.pid, signal.SIGSTOP)
            t0 = time.monotonic()
            try:
                pg.wait_for_function("document.getElementById('status').textContent"
                                     ".startsWith('no updates for')", timeout=3000)
                shown_after_s = pg.evaluate("window.__palpsim.staleShownAfterS")
                pg.wait_for_timeout(max(0.0, 3000 - 1000 * (time.monotonic() - t0)))
            finally:
                os.kill(srv.proc.pid, signal.SIGCONT)
            pg.wait_for_function("!document.getElementById('status').textContent"
                                 ".startsWith('no updates')", timeout=10000)
            pg.wait_for_function(
                "(() => { const n = document.getElementById('exam-notice').textContent;"
                " const st = window.__palpsim.lastState;"
                " return n.includes('paused') || n.includes('abandoned') ||"
                " (st.exam.active && !st.faulted); })()", timeout=10000)
            notice = pg.inner_text("#exam-notice")
            state = pg.evaluate("window.__palpsim.lastState")
    finally:
        srv.stop()
    assert 0.8 <= shown_after_s < 1.0  # since the last state, by the page's own clock
    if state["faulted"]:  # the loop faulted under the exam: the page says so
        assert "paused" in notice or "abandoned" in notice, notice


def test_the_whole_flow_private_authoring_assignment_reload_and_history(server_exam, browser):
    """The instructor authors two lumps in the page while a trainee page is open (which
    sees none of them: not in its DOM, its JS state or its WebSocket frames), saves the
    case, assigns it to Tia; Tia palpates, marks aimed at the lumps' centres, reloads
    mid-exam (markers kept), finishes; the instructor's page lists the exam."""
    import json
    import re
    import urllib.request

    from conftest import INSTRUCTOR_KEY

    frames = []
    for watcher in open_trainer(browser, server_exam.url):
        watcher.on("websocket", lambda ws: ws.on("framereceived", lambda f: frames.append(f)))
        watcher.reload()
        watcher.wait_for_function("window.__palpsim && window.__palpsim.lastState", timeout=20000)
        for ins in open_trainer(browser, server_exam.url + f"?instructor={INSTRUCTOR_KEY}"):
            while ins.locator(".lump").count():
                ins.locator(".lump").first.get_by_role("button", name=re.compile("remove")).click()
            ins.click("#add-lump")
            ins.click("#add-lump")
            draft = ins.evaluate("window.__palpsim.draft")
            assert len(draft["lumps"]) == 2
            # previewed on the instructor's plate only
            assert ins.evaluate("window.__palpsim.case.lumps.length") != 2 or \
                ins.evaluate("JSON.stringify(window.__palpsim.case)") != json.dumps(draft)
            ins.fill("#case-name", "private-two")
            ins.click("#save-case")
            ins.wait_for_function("document.getElementById('case-info').textContent"
                                  ".includes('saved private-two')", timeout=5000)
            ins.fill("#assign-trainee", "Tia")
            ins.select_option("#assign-case", "case:private-two")
            ins.click("#assign-exam")
            ins.wait_for_selector("#assign-link", timeout=5000)
            link = ins.get_attribute("#assign-link", "href")
        centres = [tuple(lp["center_m"]) for lp in draft["lumps"]]
        watcher.wait_for_timeout(500)
        state_json = watcher.evaluate("JSON.stringify({init: window.__palpsim.init, case: "
                                      "window.__palpsim.case, draft: window.__palpsim.draft})")
        dom = watcher.content()
    texts = [f if isinstance(f, str) else f.decode() for f in frames]
    assert texts, "no frame watched"

    def authored(m) -> bool:  # a lump at one of the authored centres anywhere in m
        return any(isinstance(lp, dict) and tuple(lp.get("center_m", ())[:2]) in centres
                   for lp in nested(m, "lumps"))

    assert not authored(json.loads(state_json))
    assert not any(authored(json.loads(t)) for t in texts)
    assert not any(json.loads(t).get("type") in ("draft", "assigned") for t in texts)
    assert "private-two" not in dom and not any("private-two" in t for t in texts)
    # Tia's exam
    for tia in open_trainer(browser, link):
        tia.click("#start-exam")
        tia.wait_for_selector("#exam-live", state="visible", timeout=10000)
        for k, (x, y) in enumerate(centres):
            for _ in range(8):
                tia.evaluate("([x, y]) => window.__palpsim.send({type: 'finger', "
                             "position_m: [x, y]})", [x, y])
                tia.wait_for_timeout(40)
            tia.fill("#mark-size", "8")
            tia.click("#mark")
            tia.wait_for_function(f"window.__palpsim.exam.markers.length === {k + 1}",
                                  timeout=5000)
            if k == 0:  # a reload mid-exam: the exam and its marker stay
                tia.reload()
                tia.wait_for_function("window.__palpsim.exam && "
                                      "window.__palpsim.exam.markers.length === 1", timeout=20000)
        tia.click("#finish-exam")
        tia.wait_for_selector("#exam-result", state="visible", timeout=20000)
        shown = tia.evaluate("""Object.fromEntries([...document.querySelectorAll('#scores tr')]
                               .map(r => [r.dataset.key, r.dataset.value]))""")
    assert float(shown["detected"]) == 2 and float(shown["false_positives"]) == 0
    assert float(shown["localisation_error_mm"]) < 0.5
    with urllib.request.urlopen(server_exam.url + f"instructor?instructor={INSTRUCTOR_KEY}"
                                "&trainee=Tia", timeout=20) as r:
        page = r.read().decode()
    assert 'data-trainee="Tia"' in page and "private-two" in page

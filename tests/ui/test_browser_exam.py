"""A trainee takes an assigned blind exam in the browser: the page shows only what a
trainee uses, never holds the lumps until the end, and the scores it shows equal the
ones computed offline from the exam's recording."""

import pytest
from conftest import open_trainer
from test_exam_ws import assign, exam_truth, offline_scores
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

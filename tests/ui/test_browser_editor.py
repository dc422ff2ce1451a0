"""The case editor as an author uses it (issue 17, items 2 and 6): a draft applied whole,
load and upload replace what the editor shows, and the saved-case library (save with a
confirmation before replacing, rename, delete with a confirmation, descriptions)."""

import pytest
from conftest import open_trainer, ui_lump_case

from palpsim.tissue import Tissue, dumps_tissue, load_tissue

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


@pytest.fixture
def pg(server, browser):
    yield from open_trainer(browser, server.url)


def _two_lumps(init, b_center_m):
    c = ui_lump_case(init)
    c["lumps"][0]["radius_m"] = 0.005
    c["lumps"].append({**c["lumps"][0], "name": "b", "center_m": list(b_center_m),
                       "radius_m": 0.003})
    return c


def _use(pg, case):
    pg.evaluate("(c) => window.__palpsim.send({type: 'set_case', case: c})", case)
    pg.wait_for_function("(n) => window.__palpsim.case.lumps.length === n && "
                         "!window.__palpsim.dirty", arg=len(case["lumps"]), timeout=5000)


def test_a_move_through_x_then_y_is_one_edit(pg):
    """b from (10, 0) to (0, 10) mm: after x alone it would overlap a (r 5 mm at the
    centre); the draft is checked once, when applied."""
    init = pg.evaluate("window.__palpsim.init")
    _use(pg, _two_lumps(init, (0.010, 0.0)))
    n_err = pg.evaluate("window.__palpsim.errors.length")
    b = pg.locator(".lump[data-index='1']")
    b.locator("input.cx").fill("0")
    b.locator("input.cy").fill("10")
    assert pg.evaluate("window.__palpsim.case.lumps[1].center_m") == [0.010, 0.0]  # not yet
    assert "not applied" in pg.locator("#draft-state").inner_text()
    pg.click("#apply-case")
    pg.wait_for_function("Math.abs(window.__palpsim.case.lumps[1].center_m[1] - 0.01) < 1e-9",
                         timeout=5000)
    assert pg.evaluate("window.__palpsim.case.lumps[1].center_m")[0] == 0.0
    assert pg.evaluate("window.__palpsim.errors.length") == n_err
    assert pg.locator("#apply-case").is_disabled()
    # revert drops a draft
    b = pg.locator(".lump[data-index='1']")
    b.locator("input.cy").fill("-3")
    pg.click("#revert-case")
    assert pg.locator(".lump[data-index='1'] input.cy").input_value() == "10.0"
    assert not pg.evaluate("window.__palpsim.dirty")


def test_load_and_upload_show_the_new_case_in_the_editor(pg):
    init = pg.evaluate("window.__palpsim.init")
    _use(pg, _two_lumps(init, (0.011, 0.006)))
    pg.fill("#case-name", "editor-two")
    pg.click("#save-case")
    pg.wait_for_function("document.getElementById('case-info').textContent.includes("
                         "'saved editor-two')", timeout=5000)
    _use(pg, ui_lump_case(init))
    assert pg.locator(".lump").count() == 1
    pg.select_option("#case-list", "editor-two")
    pg.click("#load-case")
    pg.wait_for_function("window.__palpsim.case.lumps.length === 2", timeout=5000)
    assert pg.locator(".lump").count() == 2
    assert pg.locator(".lump[data-index='1'] input.cx").input_value() == "11.0"
    assert pg.locator(".lump[data-index='1'] input.cy").input_value() == "6.0"
    # upload: a file with one lump at (-9, 7) mm, r 4 mm
    up = ui_lump_case(init)
    up["lumps"][0].update(center_m=[-0.009, 0.007], radius_m=0.004)
    text = dumps_tissue(Tissue.from_dict(up))
    pg.set_input_files("#upload", files=[{"name": "up.toml", "mimeType": "text/plain",
                                          "buffer": text.encode()}])
    pg.wait_for_function("window.__palpsim.case.lumps.length === 1 && "
                         "window.__palpsim.case.lumps[0].center_m[0] === -0.009", timeout=5000)
    assert pg.locator(".lump").count() == 1
    assert pg.locator(".lump[data-index='0'] input.cx").input_value() == "-9.0"
    assert pg.locator(".lump[data-index='0'] input.radius").input_value() == "4.0"
    _use(pg, ui_lump_case(init))


def _listed(pg):
    return pg.evaluate("[...document.querySelectorAll('#case-list option')].map(o => o.value)")


def test_the_case_library_confirms_replacing_and_deleting(pg, server):
    init = pg.evaluate("window.__palpsim.init")
    first = ui_lump_case(init)
    first["description"] = "library test: the first version"
    _use(pg, first)
    pg.fill("#case-name", "lib-a")
    pg.click("#save-case")
    pg.wait_for_function("document.getElementById('case-info').textContent.includes("
                         "'saved lib-a')", timeout=5000)
    saved = (server.cases_dir / "lib-a.toml").read_text()
    # the same name again: asked first; "keep" leaves the file as it was
    second = dict(first, description="library test: the second version")
    _use(pg, second)
    assert pg.locator("#overwrite-row").is_hidden() and pg.locator("#delete-row").is_hidden()
    pg.click("#save-case")
    pg.wait_for_selector("#overwrite-row:not([hidden])", timeout=5000)
    assert "lib-a" in pg.locator("#overwrite-row .ask-text").inner_text()
    assert pg.locator("#overwrite-row").is_visible()
    pg.click("#overwrite-row .ask-no")
    assert pg.locator("#overwrite-row").is_hidden()
    pg.wait_for_timeout(300)
    assert (server.cases_dir / "lib-a.toml").read_text() == saved
    pg.click("#save-case")
    pg.wait_for_selector("#overwrite-row:not([hidden])", timeout=5000)
    pg.click("#overwrite-row .ask-yes")
    pg.wait_for_function("window.__palpsim.caseDescriptions['lib-a'] === "
                         "'library test: the second version'", timeout=5000)
    pg.select_option("#case-list", "lib-a")
    assert pg.locator("#case-description").inner_text() == "library test: the second version"
    # rename, then delete (asked first)
    pg.fill("#case-name", "lib-b")
    pg.click("#rename-case")
    pg.wait_for_function("[...document.querySelectorAll('#case-list option')]"
                         ".some(o => o.value === 'lib-b')", timeout=5000)
    assert "lib-a" not in _listed(pg) and (server.cases_dir / "lib-b.toml").is_file()
    pg.select_option("#case-list", "lib-b")
    pg.click("#delete-case")
    pg.wait_for_selector("#delete-row:not([hidden])", timeout=5000)
    assert "lib-b" in pg.locator("#delete-row .ask-text").inner_text()
    pg.click("#delete-row .ask-yes")
    pg.wait_for_function("![...document.querySelectorAll('#case-list option')]"
                         ".some(o => o.value === 'lib-b')", timeout=5000)
    assert not (server.cases_dir / "lib-b.toml").exists()
    assert "deleted lib-b" in pg.locator("#case-info").inner_text()


def test_saving_a_draft_saves_it_and_leaves_the_device_alone(pg, server):
    """Saving never applies: the draft goes to the file, the case in use stays."""
    init = pg.evaluate("window.__palpsim.init")
    _use(pg, ui_lump_case(init))
    pg.locator(".lump[data-index='0'] input.radius").fill("6")
    pg.fill("#case-name", "draft-saved")
    pg.click("#save-case")
    pg.wait_for_function("document.getElementById('case-info').textContent.includes("
                         "'saved draft-saved')", timeout=5000)
    assert "draft-saved" in _listed(pg)
    saved = load_tissue(server.cases_dir / "draft-saved.toml")
    assert saved.lumps[0].shape.radius_m == pytest.approx(0.006)
    assert pg.evaluate("window.__palpsim.case.lumps[0].radius_m") == pytest.approx(0.01)
    assert pg.evaluate("window.__palpsim.dirty")  # still a draft, not applied


def test_a_refused_draft_stays_to_be_corrected(pg):
    init = pg.evaluate("window.__palpsim.init")
    _use(pg, ui_lump_case(init))
    lim = init["config"]["stiffness_limit_n_per_m"]
    pg.locator(".lump[data-index='0'] input.kn").fill(f"{2.0 * lim / 1000:.2f}")
    pg.click("#apply-case")
    pg.wait_for_function("document.getElementById('errors').textContent.includes('refused')",
                         timeout=5000)
    pg.wait_for_timeout(300)
    assert pg.evaluate("window.__palpsim.dirty")
    assert pg.locator(".lump[data-index='0'] input.kn").input_value() == f"{2.0 * lim / 1000:.2f}"
    assert "changed meanwhile" not in pg.locator("#draft-state").inner_text()
    pg.click("#revert-case")
    assert not pg.evaluate("window.__palpsim.dirty")


def test_a_refusal_shows_at_the_top_and_beside_its_control_and_a_success_clears_it(server,
                                                                                  browser):
    pg = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        pg.goto(server.url + "?view=2d")
        pg.wait_for_function("window.__palpsim && window.__palpsim.lastState && "
                             "window.__palpsim.case", timeout=20000)
        init = pg.evaluate("window.__palpsim.init")
        _use(pg, ui_lump_case(init))
        lim = init["config"]["stiffness_limit_n_per_m"]
        pg.locator(".lump[data-index='0'] input.kn").fill(f"{2.0 * lim / 1000:.2f}")
        pg.click("#apply-case")
        pg.wait_for_selector("#alert", state="visible", timeout=5000)
        box = pg.locator("#alert").bounding_box()
        assert box["y"] >= 0 and box["y"] + box["height"] <= 800  # on screen, not below
        assert "refused" in pg.inner_text("#alert-text")
        beside = pg.locator("#apply-case + .refusal")
        assert beside.count() == 1 and "refused" in beside.inner_text()
        # corrected and applied: the stale refusal goes
        pg.locator(".lump[data-index='0'] input.kn").fill(f"{0.4 * lim / 1000:.2f}")
        pg.click("#apply-case")
        pg.wait_for_selector("#alert", state="hidden", timeout=5000)
        assert pg.locator(".refusal").count() == 0
    finally:
        pg.close()


def test_the_description_is_edited_with_the_draft_and_saved_with_it(pg, server):
    init = pg.evaluate("window.__palpsim.init")
    _use(pg, ui_lump_case(init))
    pg.fill("#draft-description", "one firm lump, centre")
    pg.fill("#case-name", "described-draft")
    pg.click("#save-case")
    pg.wait_for_function("document.getElementById('case-info').textContent.includes("
                         "'saved described-draft')", timeout=5000)
    assert load_tissue(server.cases_dir / "described-draft.toml").description == \
        "one firm lump, centre"

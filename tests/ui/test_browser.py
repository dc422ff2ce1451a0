"""The trainer page in real headless Chromium: WebGL, virtual finger, case editing."""

import io
import json
import time

import numpy as np
import pytest
from conftest import open_trainer, ui_lump_case
from PIL import Image

pytestmark = [pytest.mark.browser, pytest.mark.slow]  # starts the trainer (and often Chromium)


@pytest.fixture()
def page(server, browser):
    yield from open_trainer(browser, server.url)


def _state(pg):
    return pg.evaluate("window.__palpsim.lastState")


def _wait_state(pg, pred, timeout_s=8.0):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        st = _state(pg)
        if pred(st):
            return st
        pg.wait_for_timeout(50)
    raise AssertionError(f"state never satisfied the condition; last: {st}")


def _use_ui_lump(pg) -> dict:
    """Render the paper's central lump at the UI tests' stiffness (below the guard).

    The shared server starts with whatever default case its guard allows, and
    earlier tests edit the case: every test that touches a lump sets its own.
    """
    init = pg.evaluate("window.__palpsim.init")
    case = ui_lump_case(init)
    pg.evaluate("(c) => window.__palpsim.send({type: 'set_case', case: c})", case)
    kn = case["lumps"][0]["normal_stiffness_n_per_m"]
    pg.wait_for_function("(kn) => { const c = window.__palpsim.case; return c && c.lumps.length"
                         " === 1 && c.lumps[0].normal_stiffness_n_per_m === kn && "
                         "c.lumps[0].center_m[0] === 0 && c.lumps[0].center_m[1] === 0; }",
                         arg=kn, timeout=5000)
    return {"kn": kn, "radius_m": case["lumps"][0]["radius_m"],
            "finger_k": init["config"]["finger_stiffness_n_per_m"]}


def _glide_finger(pg, x_m, y_m, duration_ms=600):
    """Move the finger intent to (x, y) in 20 ms steps, as a hand would, not in one jump.

    With the preset's finger (5 N s/m) a step of the intent overshoots by 20-40 %:
    a 13 mm jump from inside the lump back to y = -18 mm carries the finger past
    the 23 mm soft limit and the supervisor stops the loop.
    """
    pg.evaluate("""([x1, y1, n]) => new Promise((done) => {
        const s = window.__palpsim.lastState, x0 = s.intent_position_m[0],
              y0 = s.intent_position_m[1];
        let k = 0;
        const t = setInterval(() => {
          k++;
          const a = k / n;
          window.__palpsim.send({type: 'finger', press_force_n: 0, position_m: k >= n ? [x1, y1] :
                                 [x0 + a * (x1 - x0), y0 + a * (y1 - y0)]});
          if (k >= n) { clearInterval(t); done(); }
        }, 20); })""", [x_m, y_m, max(1, duration_ms // 20)])


def _move_finger(pg, x_mm, y_mm, press_n=None):
    px, py = pg.evaluate(f"window.__palpsim.projectMm({x_mm}, {y_mm})")
    return px, py


@pytest.mark.realtime  # the view's fps and the loop's rate
def test_page_renders_webgl_and_measures_rates(page):
    png = page.locator("canvas#view").screenshot()
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    assert img.std() > 10, "the WebGL canvas is blank"
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    page.wait_for_timeout(2500)
    fps = page.evaluate("window.__palpsim.fps")
    st = _state(page)
    print(f"\nmeasured: view {fps:.1f} fps, loop {st['loop_rate_hz']:.1f} Hz")
    # behaviour, not speed: the view keeps animating (speed figures belong to benchmarks;
    # software WebGL on this 2-core VM gives 12-24 fps depending on load)
    assert fps > 2
    # 200 Hz nominal; on a 2-vCPU VM shared with software WebGL a few slots are skipped
    assert st["loop_rate_hz"] > 150 and st["running"]


def test_drag_into_lump_pushes_finger_back_and_shows_force(page):
    lump = _use_ui_lump(page)
    # at rest with the intent at the centre: the finger spring (kf, pulled in by r) balances
    # the lump (Kn, pressed in by R - r): r = Kn R / (kf + Kn), force kf r
    kn, big_r, kf = lump["kn"], lump["radius_m"], lump["finger_k"]
    r_eq = kn * big_r / (kf + kn)
    f_eq = kf * r_eq
    # start below the central paper lump (radius 10 mm), then drag to its centre
    x0, y0 = _move_finger(page, 0.0, -18.0)
    page.mouse.move(x0, y0)
    page.mouse.down()
    _wait_state(page, lambda s: abs(s["position_m"][1] + 0.018) < 1.5e-3)
    for k in range(1, 21):
        x, y = _move_finger(page, 0.0, -18.0 + 18.0 * k / 20)
        page.mouse.move(x, y)
        page.wait_for_timeout(40)
    st = _wait_state(page, lambda s: s["intent_position_m"][1] > -0.0005
                     and abs(s["force_n"][1]) > 0.5 * f_eq)
    page.wait_for_timeout(1000)
    st = _state(page)
    page.mouse.up()
    pos = np.array(st["position_m"])
    r = np.hypot(*pos)
    assert 0.6 * r_eq < r < big_r + 5e-4, (
        f"finger should rest near r = {r_eq * 1e3:.1f} mm (Kn = {kn:g} N/m), "
        f"at r = {r * 1e3:.1f} mm")
    assert np.hypot(*st["force_n"]) > 0.6 * f_eq
    assert np.hypot(*st["reference_force_n"]) > 0.6 * f_eq
    # the force pushes the finger outward (back toward the surface)
    assert np.dot(st["reference_force_n"], pos) > 0
    _glide_finger(page, 0.0, -0.018)
    _wait_state(page, lambda s: abs(s["position_m"][1] + 0.018) < 2e-3)
    page.wait_for_timeout(500)
    st = _state(page)
    assert st["running"] and not st["faulted"], st["fault"]


def test_editing_a_lump_changes_the_force(page):
    lump = _use_ui_lump(page)
    # park the finger intent 4 mm below the centre: inside the 10 mm lump (the finger
    # rests between the intent and the surface, r = 6.9 mm at the softest test lump)
    _glide_finger(page, 0.0, -0.004)
    _wait_state(page, lambda s: abs(s["reference_force_n"][1]) > 0.3)
    page.wait_for_timeout(800)
    f_before = abs(_state(page)["reference_force_n"][1])
    cy = page.locator(".lump[data-index='0'] input.cy")
    # move the lump away from the finger (mm), through the editor: up by 7 mm (its edge
    # at 17 mm; the validation keeps edges 5 mm inside the 23 mm limit)
    cy.fill("7")
    page.click("#apply-case")  # the editor's draft, sent whole
    page.wait_for_function("Math.abs(window.__palpsim.case.lumps[0].center_m[1] - 0.007) < 1e-9")
    page.wait_for_timeout(1200)
    f_after = abs(_state(page)["reference_force_n"][1])
    assert f_after < 0.05 < f_before, (f_before, f_after)
    page.locator(".lump[data-index='0'] input.cy").fill("0")
    page.click("#apply-case")
    page.wait_for_function("window.__palpsim.case.lumps[0].center_m[1] === 0")
    # beyond the stiffness guard: refused with the limit and the reason shown to the user
    cfg = page.evaluate("window.__palpsim.init.config")
    lim = cfg["stiffness_limit_n_per_m"]
    kn = page.locator(".lump[data-index='0'] input.kn")
    kn.fill(f"{2.0 * lim / 1000:.2f}")
    page.click("#apply-case")
    page.wait_for_function("window.__palpsim.errors.length > 0")
    msg = page.locator("#errors").inner_text()
    assert "case refused" in msg and f"{lim / 1000:.3g} N/mm" in msg, msg
    assert "stability limit" in msg or "configured cap" in msg
    assert f"{lim / 1000:.3g} N/mm" in page.locator("#limit").inner_text()
    page.wait_for_timeout(300)
    page.evaluate("(kn) => { const c = window.__palpsim.case; "
                  "c.lumps[0].normal_stiffness_n_per_m = kn; "
                  "window.__palpsim.send({type: 'set_case', case: c}); }", lump["kn"])
    _glide_finger(page, 0.0, -0.018)
    _wait_state(page, lambda s: abs(s["position_m"][1] + 0.018) < 2e-3)
    page.wait_for_timeout(500)
    st = _state(page)
    assert st["running"] and not st["faulted"], st["fault"]


def test_second_tab_sees_the_same_session(page, browser, server):
    other = browser.new_page()
    other.goto(server.url)
    other.wait_for_function("window.__palpsim && window.__palpsim.lastState", timeout=20000)
    _glide_finger(page, 0.015, -0.015)
    other.wait_for_function("(() => { const s = window.__palpsim.lastState; "
                            "return s.intent_position_m[0] === 0.015 && s.clients >= 2; })()",
                            timeout=8000)
    _glide_finger(page, 0.0, -0.018)
    other.close()


def test_recording_writes_runtime_hdf5(page, server):
    from palpsim.recording import load_recording
    page.click("#record")
    page.wait_for_function("window.__palpsim.lastState.recording", timeout=5000)
    page.wait_for_timeout(600)
    page.click("#record")
    page.wait_for_selector("#rec-info a", timeout=5000)
    name = page.locator("#rec-info a").inner_text().split()[-1]
    rec = load_recording(server.recordings_dir / name)
    assert len(rec.time_s) > 50
    assert rec["encoder_position_m"].shape[1] == 2 and "reference_force_n" in rec
    assert rec.units["measured_force_n"] == "N" and json.dumps(rec.units)


def test_the_method_selector_switches_and_shows_the_limit(page):
    _use_ui_lump(page)
    opts = page.eval_on_selector_all("#rendering-method option", "os => os.map(o => o.value)")
    assert opts == ["paper", "damped", "passivity", "coupling"]
    assert page.input_value("#rendering-method") == "paper"
    before = page.text_content("#limit")
    assert "'paper' method" in before
    page.select_option("#rendering-method", "damped")
    page.wait_for_function("window.__palpsim.rendering.method === 'damped'", timeout=30000)
    after = page.text_content("#limit")
    lim = page.evaluate("window.__palpsim.rendering.stiffness_limit_n_per_m")
    assert "'damped' method" in after and f"{lim / 1000:.3f} N/mm" in after
    assert page.input_value("#rendering-method") == "damped"
    page.select_option("#rendering-method", "paper")  # leave the shared server as it was
    page.wait_for_function("window.__palpsim.rendering.method === 'paper'", timeout=30000)
    assert "'paper' method" in page.text_content("#limit")

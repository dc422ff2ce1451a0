"""The view as people use it (issue 17, item 6): finger messages leave from the input
event (not from the drawing), the finger is coloured by its force, a 2-D top view takes
over when the 3-D view is slow, the page works at 390 px, a saved case is confirmed
beside the case controls."""

import pytest
from conftest import open_trainer, set_ui_lump

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


@pytest.fixture
def pg(server, browser):
    yield from open_trainer(browser, server.url)


# a drag on the 3-D canvas dispatched from script; the WebSocket's send is watched: the
# finger message must leave inside the pointer event's own task, before any frame runs
SENT_IN_EVENT = """async () => {
  const S = window.__palpsim, el = document.getElementById('view');
  await new Promise((r) => setTimeout(r, 60));  // past the 16 ms rate limit
  const sent = [], orig = S.ws.send.bind(S.ws);
  S.ws.send = (t) => { sent.push(JSON.parse(t)); orig(t); };
  const [px, py] = S.projectMm(3, -4);
  const opt = { clientX: px, clientY: py, button: 0, buttons: 1, pointerId: 1, bubbles: true };
  el.dispatchEvent(new PointerEvent('pointerdown', opt));
  const during = sent.filter((m) => m.type === 'finger').map((m) => m.position_m);
  el.dispatchEvent(new PointerEvent('pointerup', opt));
  S.ws.send = orig;
  return during;
}"""


def test_a_finger_message_leaves_from_the_pointer_event(pg):
    during = pg.evaluate(SENT_IN_EVENT)
    assert len(during) == 1
    assert abs(during[0][0] - 0.003) < 3e-4 and abs(during[0][1] + 0.004) < 3e-4
    # the echo of that intent is drawn, and both latencies were sampled
    pg.wait_for_function("window.__palpsim.latency.drawnMs.length > 0", timeout=5000)
    lat = pg.evaluate("window.__palpsim.latency")
    assert lat["sendMs"] and all(v >= 0 for v in lat["sendMs"] + lat["drawnMs"])


def _rgb(hex_colour):
    return tuple(int(hex_colour[i:i + 2], 16) for i in (1, 3, 5))


FORCE_LOW, FORCE_HIGH = (0x0B, 0x3C, 0x8C), (0x8A, 0x3B, 0x00)


def _expected_rgb(force_n):
    """The page's colour law written again: straight in sRGB from dark blue #0b3c8c at
    0 N to dark orange #8a3b00 at 5 N and above."""
    t = min(1.0, force_n / 5.0)
    return tuple(round(lo + t * (hi - lo)) for lo, hi in zip(FORCE_LOW, FORCE_HIGH))


def _colour_and_force(pg):
    return pg.evaluate("[window.__palpsim.fingerColor, window.__palpsim.fingerForceN]")


def test_the_finger_is_coloured_by_its_force(pg):
    set_ui_lump(pg)
    pg.evaluate("window.__palpsim.send({type: 'finger', position_m: [0.018, 0.0], "
                "press_force_n: 0})")
    pg.wait_for_function("window.__palpsim.fingerForceN < 0.05 && "
                         "Math.abs(window.__palpsim.lastState.position_m[0] - 0.018) < 5e-4",
                         timeout=10000)
    free, f_free = _colour_and_force(pg)
    # into the lump: the lump pushes back
    pg.evaluate("window.__palpsim.send({type: 'finger', position_m: [0.0, 0.0], "
                "press_force_n: 0})")
    pg.wait_for_function("window.__palpsim.fingerForceN > 1.0", timeout=10000)
    pressed, f_pressed = _colour_and_force(pg)
    for colour, f in ((free, f_free), (pressed, f_pressed)):
        assert all(abs(a - b) <= 2 for a, b in zip(_rgb(colour), _expected_rgb(f))), (colour, f)
    # away from the blue stop, towards the orange one
    assert _rgb(pressed)[0] > _rgb(free)[0] + 10 and _rgb(pressed)[2] < _rgb(free)[2] - 10
    set_ui_lump(pg)


SLOW_FRAMES = """() => {  // each frame costs 90 ms more: about 10 fps
  const slow = () => { const t = performance.now(); while (performance.now() - t < 90) {}
                       if (!window.__stopSlow) requestAnimationFrame(slow); };
  window.__stopSlow = false; requestAnimationFrame(slow);
}"""


def test_a_slow_3d_view_gives_way_to_the_2d_top_view(pg):
    assert pg.evaluate("window.__palpsim.view") == "3d"
    pg.select_option("#view-mode", "auto")  # the default (the fixture opens in 3-D)
    pg.evaluate(SLOW_FRAMES)
    try:
        pg.wait_for_function("window.__palpsim.view === '2d'", timeout=15000)
    finally:
        pg.evaluate("window.__stopSlow = true")
    assert pg.locator("#view").is_hidden() and pg.locator("#view2d").is_visible()
    assert "fps" in pg.locator("#view-note").inner_text()
    # a drag on the 2-D view puts the finger's intent under the pointer
    x, y = pg.evaluate("window.__palpsim.projectMm(-6, 5)")
    pg.mouse.move(x, y)
    pg.mouse.down()
    pg.mouse.up()
    pg.wait_for_function("Math.abs(window.__palpsim.lastState.intent_position_m[0] + 0.006) "
                         "< 3e-4 && Math.abs(window.__palpsim.lastState.intent_position_m[1] "
                         "- 0.005) < 3e-4", timeout=5000)
    # and the user can take the 3-D view back
    pg.select_option("#view-mode", "3d")
    assert pg.evaluate("window.__palpsim.view") == "3d" and pg.locator("#view").is_visible()


def test_the_page_works_at_390_px(server, browser):
    pg = browser.new_page(viewport={"width": 390, "height": 844})
    try:
        pg.goto(server.url)
        pg.wait_for_function("window.__palpsim && window.__palpsim.lastState && "
                             "window.__palpsim.frames > 5", timeout=20000)
        assert pg.locator("#view-mode").input_value() == "auto"  # the default view
        assert pg.evaluate("document.documentElement.scrollWidth") <= 390
        side = pg.locator("aside").bounding_box()
        assert side["x"] >= 0 and side["width"] >= 370
        view = pg.locator("#viewbox canvas:visible").bounding_box()  # 3-D, or 2-D if slow
        assert view["x"] >= 0 and view["x"] + view["width"] <= 390 + 0.5
        lim = pg.evaluate("window.__palpsim.init.config.finger_limit_m") * 1e3
        for cx, cy in ((-lim, -lim), (lim, -lim), (-lim, lim), (lim, lim)):
            px, py = pg.evaluate(f"window.__palpsim.projectMm({cx}, {cy})")
            assert view["x"] <= px <= view["x"] + view["width"], (cx, cy, px, view)
            assert view["y"] <= py <= view["y"] + view["height"], (cx, cy, py, view)
        # the plots fit the width
        plot = pg.locator("#plot-force").bounding_box()
        assert plot["x"] + plot["width"] <= 390 + 0.5
    finally:
        pg.close()


def test_a_saved_case_is_confirmed_beside_the_case_controls(pg):
    pg.fill("#case-name", "view-test-case")
    pg.click("#save-case")
    pg.wait_for_function("document.getElementById('case-info').textContent"
                         ".startsWith('saved ') && document.getElementById('case-info')"
                         ".textContent.includes('view-test-case')", timeout=5000)
    assert "saved" not in pg.locator("#rec-info").inner_text()


def test_the_fault_banner_goes_with_the_first_restart(server, browser):
    """A host stall (the server process stopped 3 s, past the supervisor's 2 s watchdog)
    faults the loop: the banner shows; the first "restart the loop" clears it (the bus
    kept faulted = 1 after a restart, and the banner with it)."""
    import os
    import signal
    import time

    for pg in open_trainer(browser, server.url):
        os.kill(server.proc.pid, signal.SIGSTOP)
        try:
            time.sleep(3.0)
        finally:
            os.kill(server.proc.pid, signal.SIGCONT)
        pg.wait_for_selector("#banner:not([hidden])", timeout=10000)
        assert "safe state" in pg.locator("#banner").inner_text()
        assert pg.locator("#reset").is_visible()
        pg.click("#reset")
        pg.wait_for_function("(() => { const s = window.__palpsim.lastState; return s.running "
                             "&& !s.faulted && document.getElementById('banner').hidden; })()",
                             timeout=10000)
        pg.wait_for_timeout(1000)
        assert pg.locator("#banner").is_hidden() and pg.locator("#reset").is_hidden()
        assert not pg.evaluate("window.__palpsim.lastState.faulted")


def test_the_vertical_strip_guide_spans_the_search_area(pg):
    cfg = pg.evaluate("window.__palpsim.init.config")
    assert pg.evaluate("window.__palpsim.guide.strips") == 0  # off by default
    pg.check("#strip-guide")
    half, step = cfg["search_area_half_m"], cfg["strip_guide_step_m"]
    n = pg.evaluate("window.__palpsim.guide.strips")
    assert n == int(2 * half / step + 1e-9) + 1 and n > 3  # from -half, one step apart
    pg.uncheck("#strip-guide")
    assert pg.evaluate("window.__palpsim.guide.strips") == 0


def test_the_2d_plate_is_not_under_the_hud(server, browser):
    """The whole search area of the 2-D top view lies below the HUD panel: a drag at its
    top edge moves the finger there."""
    for pg in open_trainer(browser, server.url, view="2d"):
        pg.set_viewport_size({"width": 1280, "height": 800})
        pg.wait_for_timeout(300)
        lim_mm = 1e3 * pg.evaluate("window.__palpsim.init.config.finger_limit_m")
        hud_bottom = pg.evaluate("document.getElementById('hud').getBoundingClientRect().bottom")
        x, y = pg.evaluate(f"window.__palpsim.projectMm(0, {lim_mm})")
        assert y > hud_bottom
        x0, y0 = pg.evaluate(f"window.__palpsim.projectMm(0, {lim_mm - 3})")
        pg.mouse.move(x0, y0)
        pg.mouse.down()
        pg.mouse.move(x0, y0 - 2)
        pg.mouse.up()
        pg.wait_for_function(f"window.__palpsim.lastState.intent_position_m[1] > "
                             f"{(lim_mm - 4) / 1e3}", timeout=5000)

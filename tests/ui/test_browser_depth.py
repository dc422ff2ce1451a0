"""The 3-axis trainer in headless Chromium: pressing to the three levels with the keys,
the live pressure level, the cut view that shows the layers and the deep inclusion, and
editing an inclusion's depth."""

import io
import time

import numpy as np
import pytest
from conftest import open_trainer
from PIL import Image

pytestmark = [pytest.mark.browser, pytest.mark.slow]  # starts the trainer (and often Chromium)


@pytest.fixture()
def page3(server3, browser):
    yield from open_trainer(browser, server3.url)


def _wait(pg, pred, timeout_s=10.0):
    t_end = time.monotonic() + timeout_s
    st = None
    while time.monotonic() < t_end:
        st = pg.evaluate("window.__palpsim.lastState")
        if pred(st):
            return st
        pg.wait_for_timeout(50)
    raise AssertionError(f"state never satisfied the condition; last: {st}")


def _glide_over_inclusion(pg):
    pg.evaluate("""() => new Promise((done) => {
        const s = window.__palpsim.lastState, x0 = s.intent_position_m[0],
              y0 = s.intent_position_m[1];
        let k = 0;
        const t = setInterval(() => { k++; const a = Math.min(1, k / 30);
          window.__palpsim.send({type: 'finger', press_force_n: 0, press_depth_m: 0,
                                 position_m: [x0 * (1 - a), y0 * (1 - a)]});
          if (k >= 30) { clearInterval(t); done(); } }, 20); })""")
    _wait(pg, lambda s: abs(s["position_m"][0]) < 1e-3 and abs(s["position_m"][1]) < 1e-3)


def test_pressing_with_the_keys_goes_light_medium_deep(page3):
    pg = page3
    init = pg.evaluate("window.__palpsim.init")
    assert init["config"]["n_axes"] == 3 and pg.is_visible("#depth-controls")
    assert pg.evaluate("window.__palpsim.case.bed.inclusions.length") == 1
    _glide_over_inclusion(pg)
    st = _wait(pg, lambda s: s["pressure_level"] == "none")
    assert len(st["position_m"]) == 3 and st["position_m"][2] > 0  # resting above the skin
    pg.click("#view", position={"x": 5, "y": 5}, button="right")  # focus the page
    seen = {}
    for target_mm in (3.0, 9.0, 16.0):
        while pg.evaluate("parseFloat(document.getElementById('press-depth').value)") \
                < target_mm:
            pg.keyboard.press("ArrowDown")
        st = _wait(pg, lambda s, t=target_mm: s["press_depth_m"] >= t / 1e3 - 1e-9
                   and s["pressure_level"] != "none", timeout_s=5)
        pg.wait_for_timeout(800)  # let the press settle
        st = pg.evaluate("window.__palpsim.lastState")
        seen[st["pressure_level"]] = (st["indentation_m"], st["reference_force_n"][2])
        assert pg.inner_text("#level").startswith(f"level: {st['pressure_level']}")
    assert list(seen) == ["light", "medium", "deep"]
    (d1, f1), (d2, f2), (d3, f3) = seen.values()
    assert 0 < d1 < d2 < d3 and 0 < f1 < f2 < f3  # deeper presses push back harder
    pg.keyboard.press("ArrowUp")  # the up key lifts by 0.5 mm
    assert pg.evaluate("parseFloat(document.getElementById('press-depth').value)") == \
        pytest.approx(15.5)
    pg.fill("#press-depth", "0")  # the slider lifts the finger off the skin
    _wait(pg, lambda s: s["pressure_level"] == "none" and s["press_depth_m"] == 0.0)


def _pixels_of(pg, *colors):
    """How many pixels of the view are each colour (one screenshot)."""
    img = np.asarray(Image.open(io.BytesIO(pg.locator("#view").screenshot())).convert("RGB"),
                     dtype=int)
    return [int((np.abs(img - np.array(c)).sum(axis=2) < 60).sum()) for c in colors]


def test_cut_view_shows_the_layers_and_the_deep_inclusion(page3):
    pg = page3
    pg.uncheck("#show-lumps")
    pg.wait_for_timeout(300)
    fat = (0xF0, 0xD0, 0x60)
    carcinoma = (0x90, 0x20, 0x20)
    before_fat, before_inc = _pixels_of(pg, fat, carcinoma)
    pg.check("#cut-view")
    pg.wait_for_function("window.__palpsim.cut.enabled && window.__palpsim.cut.layers === 3")
    pg.wait_for_timeout(300)
    after_fat, after_inc = _pixels_of(pg, fat, carcinoma)
    # the cut face shows the fat layer and the inclusion, hidden without the cut
    assert before_fat == 0 and after_fat > 200
    assert before_inc == 0 and after_inc > 50
    # with its legend: the layers' colours and depths below the skin, the inclusion's depth
    legend = pg.locator("#cut-legend")
    assert legend.is_visible() and legend.get_attribute("data-layers") == "3"
    assert legend.locator(".swatch").count() == 4 and "mm deep" in legend.inner_text()
    assert legend.inner_text().strip().startswith("skin 0-2 mm")
    pg.uncheck("#cut-view")
    assert legend.is_hidden()
    pg.check("#show-lumps")


def test_editing_an_inclusion_depth_reaches_the_server(page3):
    pg = page3
    box = pg.locator("#bed .inclusion input.depth")
    box.fill("15")
    pg.click("#apply-case")
    pg.wait_for_function("Math.abs(window.__palpsim.case.bed.inclusions[0].center_m[2] + "
                         "0.015) < 1e-9", timeout=5000, polling=100)
    box.fill("20")
    pg.click("#apply-case")
    pg.wait_for_function("Math.abs(window.__palpsim.case.bed.inclusions[0].center_m[2] + "
                         "0.020) < 1e-9", timeout=5000, polling=100)

"""The page as people use it (issue 17, item 6): every control named, the keyboard moves
the finger, "+ lump" lands where the server accepts it, an error clears after a good
edit, plots have titles with units, no stale loop rate while disconnected."""

import pytest
from conftest import open_trainer, set_ui_lump

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


@pytest.fixture
def pg(server, browser):
    yield from open_trainer(browser, server.url)


UNNAMED = """() => [...document.querySelectorAll('input, select, button, canvas')].filter((e) => {
  if (e.getAttribute('aria-label') || e.getAttribute('aria-labelledby')) return false;
  if (e.closest('label')) return false;
  if (e.id && document.querySelector(`label[for="${e.id}"]`)) return false;
  if (e.tagName === 'BUTTON' && e.textContent.trim()) return false;
  return true;
}).map((e) => e.outerHTML.slice(0, 80))"""


def test_every_control_has_a_name_and_plots_have_titles(pg):
    assert pg.evaluate(UNNAMED) == []
    for cid in ("plot-force", "plot-pos"):
        title = pg.locator(f"#{cid}-title").inner_text()
        assert "(N)" in title or "(mm)" in title
        assert "time (s)" in title


def test_arrow_keys_move_the_finger(pg):
    set_ui_lump(pg)
    x0 = pg.evaluate("window.__palpsim.lastState.intent_position_m[0]")
    pg.locator("canvas#view").focus()
    for _ in range(3):
        pg.keyboard.press("ArrowRight")
    pg.keyboard.press("Shift+ArrowLeft")  # 5 mm back
    pg.wait_for_function("(x0) => Math.abs(window.__palpsim.lastState.intent_position_m[0] "
                         "- (x0 - 0.002)) < 1e-6", arg=x0, timeout=5000)


def test_new_lump_is_placed_where_the_server_accepts_it(pg):
    set_ui_lump(pg)
    n_err = pg.evaluate("window.__palpsim.errors.length")
    pg.click("#add-lump")
    pg.click("#apply-case")
    pg.wait_for_function("window.__palpsim.case.lumps.length === 2", timeout=5000)
    pg.wait_for_timeout(500)
    assert pg.evaluate("window.__palpsim.case.lumps.length") == 2  # not reverted
    assert pg.evaluate("window.__palpsim.errors.length") == n_err
    c = pg.evaluate("window.__palpsim.case.lumps[1].center_m")
    assert abs(c[0]) + 0.004 <= 0.018 + 1e-9 and abs(c[1]) + 0.004 <= 0.018 + 1e-9
    set_ui_lump(pg)


def test_an_error_clears_after_a_good_edit(pg):
    set_ui_lump(pg)
    lim = pg.evaluate("window.__palpsim.init.config.stiffness_limit_n_per_m")
    kn = pg.locator(".lump[data-index='0'] input.kn")
    kn.fill(f"{2.0 * lim / 1000:.2f}")
    pg.click("#apply-case")
    pg.wait_for_function("document.getElementById('errors').textContent.includes('refused')",
                         timeout=5000)
    pg.locator(".lump[data-index='0'] input.kn").fill(f"{0.4 * lim / 1000:.2f}")
    pg.click("#apply-case")
    pg.wait_for_function("document.getElementById('errors').textContent === ''", timeout=5000)
    set_ui_lump(pg)


def test_no_stale_loop_rate_while_disconnected(pg):
    pg.wait_for_function("document.getElementById('rates').textContent.includes(' Hz')")
    pg.evaluate("window.__palpsim.ws.close()")
    pg.wait_for_function("document.getElementById('rates').textContent.includes('loop - Hz')",
                         timeout=3000)
    # and it reconnects
    pg.wait_for_function("window.__palpsim.connected", timeout=10000)

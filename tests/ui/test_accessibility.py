"""The trainer's pages checked by axe-core (npm ``axe-core``, injected by Playwright):
no accessibility violation on the trainer without roles, the trainee's and the
instructor's trainer pages and the instructor's page, on a desktop and a phone; and no
request of theirs ends in 404 (the favicon)."""

from pathlib import Path

import pytest
from conftest import INSTRUCTOR_KEY

pytestmark = [pytest.mark.slow, pytest.mark.browser]

AXE = Path(__file__).resolve().parents[2] / "node_modules" / "axe-core" / "axe.min.js"
VIEWPORTS = {"desktop": (1280, 800), "phone": (390, 844)}
RUN_AXE = """axe.run().then(r => r.violations.map(v => ({id: v.id, impact: v.impact,
  help: v.help, nodes: v.nodes.slice(0, 3).map(n => n.target.join(' '))})))"""


def _violations(browser, url: str, viewport) -> tuple[list, list]:
    assert AXE.is_file(), f"{AXE} is missing: run `npm ci` (make web installs it)"
    pg = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    missing = []
    pg.on("response", lambda r: missing.append(r.url) if r.status == 404 else None)
    try:
        pg.goto(url)
        pg.wait_for_load_state("networkidle") if "/instructor" in url else \
            pg.wait_for_function("window.__palpsim && window.__palpsim.lastState && "
                                 "window.__palpsim.init", timeout=20000)
        pg.wait_for_timeout(300)
        pg.add_script_tag(path=str(AXE))
        return pg.evaluate(RUN_AXE), missing
    finally:
        pg.close()


@pytest.mark.parametrize("size", list(VIEWPORTS))
def test_the_trainer_without_roles_has_no_violation(server, browser, size):
    found, missing = _violations(browser, server.url, VIEWPORTS[size])
    assert found == [] and missing == [], (found, missing)


@pytest.mark.parametrize("size", list(VIEWPORTS))
@pytest.mark.parametrize("page", ["trainee", "instructor", "instructor's exams"])
def test_the_exam_pages_have_no_violation(server_exam, browser, page, size):
    url = {"trainee": server_exam.url,
           "instructor": server_exam.url + f"?instructor={INSTRUCTOR_KEY}",
           "instructor's exams": server_exam.url + f"instructor?instructor={INSTRUCTOR_KEY}"
           }[page]
    found, missing = _violations(browser, url, VIEWPORTS[size])
    assert found == [] and missing == [], (found, missing)


def test_keys_drive_the_finger_and_the_view_only_from_the_view(server, browser):
    from conftest import open_trainer

    for pg in open_trainer(browser, server.url):
        intent = "window.__palpsim.lastState.intent_position_m[0]"
        x0 = pg.evaluate(intent)
        pg.focus("#start-exam")  # a sidebar button has the focus: its keys are its own
        pg.keyboard.press("ArrowRight")
        pg.keyboard.press("q")
        pg.wait_for_timeout(300)
        assert pg.evaluate(intent) == pytest.approx(x0, abs=1e-6)
        az0 = pg.evaluate("window.__palpsim.camera().az")
        pg.focus("#view")
        pg.keyboard.press("ArrowRight")
        pg.wait_for_function(f"{intent} > {x0} + 5e-4", timeout=5000)
        pg.keyboard.press("q")
        assert pg.evaluate("window.__palpsim.camera().az") == pytest.approx(az0 + 0.1)


def test_every_control_on_a_phone_is_a_44_px_target_with_its_own_name(server, browser):
    pg = browser.new_page(viewport={"width": 390, "height": 844}, has_touch=True,
                          is_mobile=True)
    try:
        pg.goto(server.url)
        pg.wait_for_function("window.__palpsim && window.__palpsim.lastState", timeout=20000)
        small = pg.evaluate("""[...document.querySelectorAll(
            'button, select, input:not([type=checkbox]):not([type=file])')]
          .filter(e => e.offsetParent !== null)
          .map(e => [e.id || e.textContent, e.getBoundingClientRect()])
          .filter(([, r]) => r.height < 44 || r.width < 44).map(([n]) => n)""")
        assert small == []
        names = pg.evaluate("""[...document.querySelectorAll('button')]
          .filter(b => b.offsetParent !== null)
          .map(b => b.getAttribute('aria-label') || b.textContent.trim())""")
        assert len(names) == len(set(names)), sorted(n for n in names if names.count(n) > 1)
        assert pg.locator(".hint-touch").first.is_visible()
        assert pg.locator(".hint-mouse").first.is_hidden()
    finally:
        pg.close()


def _luminance(hex_colour: str) -> float:
    """WCAG relative luminance of an sRGB colour."""
    def lin(c):
        return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4
    r, g, b = (lin(int(hex_colour[i:i + 2], 16) / 255) for i in (1, 3, 5))
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def _contrast(a: str, b: str) -> float:
    la, lb = sorted((_luminance(a), _luminance(b)), reverse=True)
    return (la + 0.05) / (lb + 0.05)


def _mix(a: str, b: str, t: float) -> str:
    return "#" + "".join(f"{round(int(a[i:i + 2], 16) * (1 - t) + int(b[i:i + 2], 16) * t):02x}"
                         for i in (1, 3, 5))


# Machado, Oliveira & Fernandes (2009), severity 1, on linear RGB
CVD = {"deuteranopia": ((0.367322, 0.860646, -0.227968), (0.280085, 0.672501, 0.047413),
                        (-0.011820, 0.042940, 0.968881)),
       "protanopia": ((0.152286, 1.052583, -0.204868), (0.114503, 0.786281, 0.099216),
                      (-0.003882, -0.048116, 1.051998))}


def _seen(hex_colour: str, m) -> tuple:
    def lin(c):
        return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4
    rgb = [lin(int(hex_colour[i:i + 2], 16) / 255) for i in (1, 3, 5)]
    return tuple(min(1.0, max(0.0, sum(m[r][k] * rgb[k] for k in range(3)))) for r in range(3))


def test_the_graphics_keep_3_to_1_against_the_plate_and_the_force_map_survives_colour_blindness(
        server, browser):
    from conftest import open_trainer

    for pg in open_trainer(browser, server.url):
        pal = pg.evaluate("window.__palpsim.palette")
    plate = pal.pop("plate")
    low, high = pal["forceLow"], pal["forceHigh"]
    shown = {**pal, **{f"force {t:.2f}": _mix(low, high, t) for t in (0.25, 0.5, 0.75)}}
    low_contrast = {k: round(_contrast(v, plate), 2) for k, v in shown.items()
                    if _contrast(v, plate) < 3.0}
    assert low_contrast == {}
    for name, m in CVD.items():  # the two ends stay apart for red-green colour blindness
        a, b = _seen(low, m), _seen(high, m)
        assert sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5 > 0.1, name

"""Screenshots of the trainer's two roles for the docs: python scripts/trainer_screenshots.py

Starts ``palpsim serve --instructor-key`` on 127.0.0.1 (a free port, a temporary folder),
opens it in Debian's chromium (headless, software WebGL) at 1280x800 and writes to
``docs/img/``:

- ``instructor.png``: the instructor's page, a two-lump case authored in its private
  draft (drawn on its plate only), saved, an exam assigned (the link shown);
- ``trainee_before.png``: a trainee's page at the same moment: the practice case, no
  editor, the assigned exam offered;
- ``trainee_exam.png``: the trainee during the exam (markers placed, lumps hidden);
- ``trainee_result.png``: the result with the truth beside the markers;
- ``instructor_history.png``: the instructor's page of every trainee's exams.

Every picture is of the running code: re-run it after a change to the page.
"""

from __future__ import annotations

import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from trainer_page import ARGS, CHROMIUM, _serve  # noqa: E402  (bench/ is scripts)

KEY = "docs-screenshots"
OUT = ROOT / "docs" / "img"


def _page(browser, url: str):
    pg = browser.new_page(viewport={"width": 1280, "height": 800})
    pg.goto(url)
    pg.wait_for_function("window.__palpsim && window.__palpsim.lastState && "
                         "window.__palpsim.frames > 5", timeout=30000)
    return pg


def main() -> None:
    from playwright.sync_api import sync_playwright

    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        proc, url = _serve(Path(d), extra=("--instructor-key", KEY))
        try:
            with sync_playwright() as pw:
                b = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                trainee = _page(b, url + "?view=3d")
                ins = _page(b, url + f"?instructor={KEY}&view=3d")
                while ins.locator(".lump").count():
                    ins.locator(".lump").first.get_by_role(
                        "button", name=re.compile("remove")).click()
                ins.click("#add-lump")
                ins.click("#add-lump")
                ins.fill("#draft-description", "two lumps, 8 mm")
                ins.fill("#case-name", "two-lumps")
                ins.click("#save-case")
                ins.wait_for_function("document.getElementById('case-info').textContent"
                                      ".includes('saved')", timeout=5000)
                ins.fill("#assign-trainee", "Tia")
                ins.select_option("#assign-case", "case:two-lumps")
                ins.click("#assign-exam")
                ins.wait_for_selector("#assign-link", timeout=5000)
                link = ins.get_attribute("#assign-link", "href")
                draft = ins.evaluate("window.__palpsim.draft")
                ins.wait_for_timeout(500)
                ins.screenshot(path=str(OUT / "instructor.png"))
                trainee.screenshot(path=str(OUT / "trainee_before.png"))
                trainee.close()
                tia = _page(b, link + "&view=3d")
                tia.click("#start-exam")
                tia.wait_for_selector("#exam-live", state="visible", timeout=10000)
                for lump in draft["lumps"]:
                    for _ in range(10):
                        tia.evaluate("(p) => window.__palpsim.send({type: 'finger', "
                                     "position_m: p})", lump["center_m"])
                        tia.wait_for_timeout(40)
                    tia.fill("#mark-size", "8")
                    tia.click("#mark")
                tia.wait_for_function("window.__palpsim.exam.markers.length === 2",
                                      timeout=5000)
                tia.screenshot(path=str(OUT / "trainee_exam.png"))
                tia.click("#finish-exam")
                tia.wait_for_selector("#exam-result", state="visible", timeout=20000)
                tia.wait_for_timeout(500)
                tia.screenshot(path=str(OUT / "trainee_result.png"), full_page=True)
                hist = b.new_page(viewport={"width": 1280, "height": 800})
                hist.goto(url + f"instructor?instructor={KEY}")
                hist.wait_for_load_state("networkidle")
                hist.screenshot(path=str(OUT / "instructor_history.png"), full_page=True)
                b.close()
        finally:
            proc.terminate()
            proc.wait(10)
    for p in sorted(OUT.glob("*.png")):
        print(p.relative_to(OUT.parents[1]))


if __name__ == "__main__":
    main()

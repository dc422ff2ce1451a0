"""The trainer page's speed in headless Chromium (issue 17's targets), as JSON:
python bench/trainer_page.py [--seconds S]

Starts ``palpsim serve`` on 127.0.0.1 (a free port, a temporary folder), opens the page
at 1280x800 in Debian's chromium with software WebGL (SwiftShader), and measures, one
phase after the other in one run:

- ``fps_3d``: frames per second with the view forced to 3-D;
- ``fps_auto`` and ``view_auto``: with the default "auto" view (the 2-D top view takes
  over when the 3-D view stays below 20 fps for 3 s);
- a drag (mouse button held, a circle of 12 mm radius traced in small moves): the
  median time from the pointer event to the finger message sent
  (``pointer_to_send_ms_median``) and to the server's echo of that intent drawn
  (``pointer_to_drawn_ms_median``), both from the page's own ``performance.now()``
  against the event's ``timeStamp``; and the control loop's rate the server reports
  while the trainee drags (``loop_rate_hz_median_while_dragging``).

The same on the 3-axis trainer (``palpsim serve --axes 3``) with the cut view on
(``..._3axis``), and the 2-D top view's frame rate and latency on both (``..._2d``).

Targets (issues 17 and 31): >= 30 fps in the 3-D view (2 and 3 axes, the cut view on)
and in "auto", send <= 20 ms, drawn <= 100 ms in 3-D, loop >= 195 Hz; the ``targets``
object says for each whether it was met. Nothing else should run on the machine while
it measures.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run",
        "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
TARGETS = {"fps_auto": (">=", 30.0), "fps_3d": (">=", 30.0), "fps_3d_3axis": (">=", 30.0),
           "pointer_to_send_ms_median": ("<=", 20.0),
           "pointer_to_drawn_ms_median": ("<=", 100.0),
           "pointer_to_drawn_ms_median_3d": ("<=", 100.0),
           "pointer_to_drawn_ms_median_3d_3axis": ("<=", 100.0),
           "loop_rate_hz_median_while_dragging": (">=", 195.0)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(tmp: Path, axes: int = 2, extra: tuple[str, ...] = ()) -> tuple[subprocess.Popen, str]:
    """``palpsim serve`` on a free port in folder ``tmp``, once it listens: (process, URL)
    (also scripts/trainer_screenshots.py's)."""
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "palpsim.cli", "serve", "--port", str(port),
                             "--cases-dir", str(tmp / "cases"), "--record-dir", str(tmp / "rec"),
                             "--axes", str(axes), *extra],
                            stdout=open(tmp / "serve.log", "w"), stderr=subprocess.STDOUT)
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise SystemExit(f"palpsim serve exited: {(tmp / 'serve.log').read_text()}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc, f"http://127.0.0.1:{port}/"
        time.sleep(0.1)
    proc.terminate()
    raise SystemExit("palpsim serve did not start within 120 s")


def _fps_over(pg, seconds: float) -> list[float]:
    out = []
    for _ in range(int(seconds)):
        pg.wait_for_timeout(1000)
        out.append(pg.evaluate("window.__palpsim.fps"))
    return out


def _open(browser, url: str, view: str):
    pg = browser.new_page(viewport={"width": 1280, "height": 800})
    pg.goto(url)
    pg.wait_for_function("window.__palpsim && window.__palpsim.lastState && "
                         "window.__palpsim.frames > 5", timeout=30000)
    if view != "auto":
        pg.select_option("#view-mode", view)
    return pg


def _drag(pg, seconds: float) -> dict:
    pg.evaluate("window.__palpsim.latency.sendMs.length = 0; "
                "window.__palpsim.latency.drawnMs.length = 0")
    cx, cy = pg.evaluate("window.__palpsim.projectMm(0, 0)")
    rx, _ = pg.evaluate("window.__palpsim.projectMm(12, 0)")
    r = rx - cx
    pg.mouse.move(cx + r, cy)
    pg.mouse.down()
    rates, t_end, k = [], time.monotonic() + seconds, 0
    while time.monotonic() < t_end:
        a = 2 * math.pi * k / 120
        pg.mouse.move(cx + r * math.cos(a), cy + r * math.sin(a))
        pg.wait_for_timeout(25)
        if k % 20 == 0:
            rates.append(pg.evaluate("window.__palpsim.lastState.loop_rate_hz"))
        k += 1
    pg.mouse.up()
    pg.wait_for_timeout(300)
    lat = pg.evaluate("window.__palpsim.latency")
    return {"moves": k, "send_ms": lat["sendMs"], "drawn_ms": lat["drawnMs"],
            "loop_rates_hz": [x for x in rates if x]}


def _median(xs):
    return statistics.median(xs) if xs else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="length of each phase (s)")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as d:
        proc, url = _serve(Path(d))
        try:
            with sync_playwright() as pw:
                b = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                pg = _open(b, url, "3d")
                fps_3d = _fps_over(pg, args.seconds)
                drag_3d = _drag(pg, args.seconds)
                pg.close()
                pg = _open(b, url, "2d")
                fps_2d = _fps_over(pg, args.seconds)
                drag_2d = _drag(pg, args.seconds)
                pg.close()
                pg = _open(b, url, "auto")
                fps_auto = _fps_over(pg, args.seconds)
                view_auto = pg.evaluate("window.__palpsim.view")
                drag_auto = _drag(pg, args.seconds)
                fps_auto_drag = _fps_over(pg, 2)
                pg.close()
                b.close()
        finally:
            proc.terminate()
            proc.wait(10)
    with tempfile.TemporaryDirectory() as d:  # the 3-axis trainer, its cut view on
        proc, url = _serve(Path(d), axes=3)
        try:
            with sync_playwright() as pw:
                b = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                pg = _open(b, url, "3d")
                pg.check("#cut-view")
                fps_3d3 = _fps_over(pg, args.seconds)
                drag_3d3 = _drag(pg, args.seconds)
                pg.close()
                pg = _open(b, url, "2d")
                fps_2d3 = _fps_over(pg, args.seconds)
                pg.close()
                b.close()
        finally:
            proc.terminate()
            proc.wait(10)
    res = {
        "viewport": "1280x800", "webgl": "SwiftShader (software)",
        "fps_3d": _median(fps_3d[1:]),
        "fps_2d": _median(fps_2d[1:]),
        "fps_3d_3axis": _median(fps_3d3[1:]),
        "fps_2d_3axis": _median(fps_2d3[1:]),
        "view_auto": view_auto,
        "fps_auto": _median(fps_auto[-2:] + fps_auto_drag),
        "pointer_moves": drag_auto["moves"],
        "pointer_to_send_ms_median": _median(drag_auto["send_ms"]),
        "pointer_to_drawn_ms_median": _median(drag_auto["drawn_ms"]),
        "pointer_to_send_ms_median_3d": _median(drag_3d["send_ms"]),
        "pointer_to_drawn_ms_median_3d": _median(drag_3d["drawn_ms"]),
        "pointer_to_drawn_ms_median_2d": _median(drag_2d["drawn_ms"]),
        "pointer_to_drawn_ms_median_3d_3axis": _median(drag_3d3["drawn_ms"]),
        "loop_rate_hz_median_while_dragging": _median(drag_auto["loop_rates_hz"]
                                                      + drag_3d["loop_rates_hz"]),
    }
    res["targets"] = {}
    for key, (op, lim) in TARGETS.items():
        v = res[key]
        met = None if v is None else (v >= lim if op == ">=" else v <= lim)
        res["targets"][key] = {"target": f"{op} {lim:g}", "met": met}
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()

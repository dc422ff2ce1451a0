"""A trainer server on a free port, in-process (uvicorn in a thread), shared by the UI tests."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def ui_lump_stiffness_n_per_m(stiffness_limit_n_per_m: float) -> float:
    """Kn of the lump the UI tests render: the paper's 2 N/mm, or half the guard if lower.

    Half the guard keeps the loop steady with the preset finger whatever the
    preset's computed limit (while the preset's limit is 0.57 N/mm, the paper's
    2 N/mm lump oscillates with its 5 N s/m finger).
    """
    return min(2000.0, 0.5 * stiffness_limit_n_per_m)


def ui_lump_case(init: dict) -> dict:
    """The paper's central lump (radius 10 mm) at the test stiffness, from an ``init`` message."""
    kn = ui_lump_stiffness_n_per_m(init["config"]["stiffness_limit_n_per_m"])
    return {"description": "UI tests: the paper's lump at a stiffness below the guard",
            "lumps": [{"shape": "sphere", "name": "paper lump", "center_m": [0.0, 0.0],
                       "radius_m": 0.01, "normal_stiffness_n_per_m": kn,
                       "tangential_stiffness_n_per_m": 0.0}]}


def set_ui_lump(pg) -> None:
    """Put the UI tests' lump (:func:`ui_lump_case`) in use from page ``pg`` and wait for it."""
    init = pg.evaluate("window.__palpsim.init")
    pg.evaluate("(c) => window.__palpsim.send({type: 'set_case', case: c})", ui_lump_case(init))
    pg.wait_for_function("window.__palpsim.case.lumps.length === 1 && "
                         "window.__palpsim.case.lumps[0].center_m[0] === 0", timeout=5000)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``palpsim serve`` in a subprocess: the test process (Playwright, numpy) cannot
    starve the haptic loop of the GIL, as in real use."""

    def __init__(self, tmp, port: int, extra: tuple[str, ...] = ()) -> None:
        self.port = port
        self.url = f"http://127.0.0.1:{port}/"
        self.ws_url = f"ws://127.0.0.1:{port}/ws"
        self.cases_dir = tmp / "cases"
        self.recordings_dir = tmp / "rec"
        self.log = open(tmp / "serve.log", "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "palpsim.cli", "serve", "--port", str(port),
             "--cases-dir", str(self.cases_dir), "--record-dir", str(self.recordings_dir),
             *extra],
            stdout=self.log, stderr=subprocess.STDOUT)

    def start(self) -> None:
        # the session computes its stiffness guard at start (stiffness_limit(cfg): the first
        # call in a fresh process compiles and imports for 5-20 s on a small VM)
        t_end = time.monotonic() + 120
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"palpsim serve exited with {self.proc.returncode}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            if time.monotonic() > t_end:
                raise RuntimeError("palpsim serve did not start within 120 s")
            time.sleep(0.1)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


def _serving(tmp_path_factory, name: str, extra: tuple[str, ...] = ()):
    """Start a ``Server`` in a fresh folder, yield it, stop it (also when it did not come
    up in time: no orphaned server)."""
    srv = Server(tmp_path_factory.mktemp(name), _free_port(), extra)
    try:
        srv.start()
    except BaseException:
        srv.stop()
        raise
    yield srv
    srv.stop()


# The servers are module-scoped: an idle trainer keeps its 1 kHz loop running (about an
# eighth of a core), so one kept for the whole session would slow every later test on
# its worker; a module that uses one starts its own (about 3 s) and stops it at its end.
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    yield from _serving(tmp_path_factory, "trainer")


def open_trainer(browser, url: str, view: str | None = "3d"):
    """A trainer page at ``url`` once it draws a state and a case; yields it, then closes
    it and fails the test on any page error (used by the page fixtures). ``view``: the
    page's view at load (``?view=``); 3-D unless a test asks otherwise, so that a slow
    software-WebGL frame rate cannot switch a test's page to the 2-D view ("auto")."""
    pg = browser.new_page(viewport={"width": 1100, "height": 700})
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    if view is not None:
        url += ("&" if "?" in url else "?") + f"view={view}"
    pg.goto(url)
    pg.wait_for_function("window.__palpsim && window.__palpsim.lastState && "
                         "window.__palpsim.case && window.__palpsim.frames > 5", timeout=20000)
    yield pg
    pg.close()
    assert not errors, errors


@pytest.fixture(scope="module")
def server3(tmp_path_factory):
    """``palpsim serve --axes 3``: the z axis and tissue with depth (a deep carcinoma)."""
    yield from _serving(tmp_path_factory, "trainer3", ("--axes", "3"))


INSTRUCTOR_KEY = "teach-3141"


@pytest.fixture(scope="module")
def server_exam(tmp_path_factory):
    """``palpsim serve --instructor-key``: an instructor and trainees, blind exams."""
    for srv in _serving(tmp_path_factory, "trainer_exam", ("--instructor-key", INSTRUCTOR_KEY)):
        srv.history = srv.recordings_dir / "exams.db"
        yield srv


@pytest.fixture(scope="session")
def browser():
    # no skip: the browser tests must fail loudly when chromium is missing
    assert os.path.exists(CHROMIUM), f"{CHROMIUM} is missing: apt-get install -y chromium"
    from playwright.sync_api import sync_playwright
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()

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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``palpsim serve`` in a subprocess: the test process (Playwright, numpy) cannot
    starve the haptic loop of the GIL, as in real use."""

    def __init__(self, tmp, port: int) -> None:
        self.port = port
        self.url = f"http://127.0.0.1:{port}/"
        self.ws_url = f"ws://127.0.0.1:{port}/ws"
        self.cases_dir = tmp / "cases"
        self.recordings_dir = tmp / "rec"
        self.log = open(tmp / "serve.log", "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "palpsim.cli", "serve", "--port", str(port),
             "--cases-dir", str(self.cases_dir), "--record-dir", str(self.recordings_dir)],
            stdout=self.log, stderr=subprocess.STDOUT)

    def start(self) -> None:
        t_end = time.monotonic() + 30
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"palpsim serve exited with {self.proc.returncode}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            if time.monotonic() > t_end:
                raise RuntimeError("palpsim serve did not start")
            time.sleep(0.1)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("trainer"), _free_port())
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def browser():
    # no skip: the browser tests must fail loudly when chromium is missing
    assert os.path.exists(CHROMIUM), f"{CHROMIUM} is missing: apt-get install -y chromium"
    from playwright.sync_api import sync_playwright
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()

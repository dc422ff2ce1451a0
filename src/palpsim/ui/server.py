"""The trainer's web server: page, static files, three.js from node_modules, one WebSocket.

One :class:`~palpsim.ui.session.TrainerSession` is shared by every tab. A
broadcaster task reads the session's state bus at ``ui_rate_hz`` and pushes
the latest snapshot to every client; a client that is slow to receive simply
skips snapshots (latest-value per client), so no client can hold up the
others or the haptic loop. Protocol: docs/trainer.md, validator:
:mod:`palpsim.ui.protocol`.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import math
import os
import re
import secrets
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from ..exam.scoring import FINGER_PAD_RADIUS_M
from ..params import RENDERING_METHODS, ParameterError
from ..params.io import parse_toml
from ..tissue import Tissue, dumps_tissue, load_tissue, save_tissue
from ..tissue.depth import MATERIALS
from .protocol import MAX_MESSAGE_CHARS, ProtocolError, RateLimiter, parse_message
from .session import TrainerSession

__all__ = ["TrainerApp", "find_node_modules", "NodeModulesMissing", "LOOPBACK_HOSTS"]

STATIC_DIR = Path(__file__).parent / "static"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
RECORDING_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,120}\.h5$")
"""What a recording served under /recordings/ may be called (the names the server gives)."""
MAX_CLIENTS = 16
"""Open WebSocket connections at most: a trainer is a few tabs; more are refused (1013)."""
GLOBAL_RATE_PER_S, GLOBAL_BURST = 400.0, 800.0
"""Messages per second over all connections together (each connection also has its own
bucket): many connections cannot add up to a flood that starves the haptic loop."""
RESET_MIN_INTERVAL_S = 2.0
"""Resets are accepted only while the loop is faulted or stopped, at most one per this
many seconds over all clients: one client cannot keep the shared loop down."""
NPM_HINT = "run `npm ci` in the repository root (it installs three.js into node_modules/)"


class NodeModulesMissing(RuntimeError):
    """three.js is not installed where the server looks for it."""


def find_node_modules(start: Path | None = None) -> Path:
    """The ``node_modules`` directory holding three.js: cwd first, then the source checkout."""
    candidates = [Path.cwd() / "node_modules"]
    here = Path(__file__).resolve()
    candidates += [p / "node_modules" for p in here.parents]
    if start is not None:
        candidates.insert(0, Path(start))
    for c in candidates:
        if (c / "three" / "build" / "three.module.js").is_file():
            return c
    raise NodeModulesMissing(
        f"three.js not found (looked for node_modules/three/build/three.module.js in "
        f"{candidates[0].parent} and the palpsim checkout): {NPM_HINT}")


EXAM_FILE_RE = re.compile(r"^exam-[0-9]+\.h5$")
"""The recordings of exams (``palpsim.ui.exam``)."""
CASE_EDITS = ("set_case", "load_case_toml", "save_case", "load_case", "delete_case",
              "rename_case")
"""Messages that change or store the case: the instructor's (or anyone's without an
instructor key), never during an exam."""
INSTRUCTOR_ONLY = (*CASE_EDITS, "get_case_toml", "set_rendering", "record", "assign_exam")
"""What a trainee's page may not do (with an instructor key)."""
EXAM_MESSAGES = ("start_exam", "assign_exam", "place_marker", "remove_marker",
                 "finish_exam")
EXAM_RESUME_S = 120.0
"""How long an exam whose pages all left waits for its trainee to come back (s)."""


def _finite_tree(v: Any) -> Any:
    """:func:`_finite` through dicts and lists (scores hold None for n/a)."""
    if isinstance(v, dict):
        return {k: _finite_tree(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_tree(x) for x in v]
    return _finite(v)


def _finite(v: Any) -> Any:
    """JSON-safe: numpy to lists, non-finite floats to None (JSON has no NaN)."""
    if hasattr(v, "tolist"):
        v = v.tolist()
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v


class _Client:
    def __init__(self, ws: WebSocket, n: int) -> None:
        self.ws = ws
        self.id = n
        self.outbox: asyncio.Queue[str] = asyncio.Queue(maxsize=1024)
        self.state: str | None = None
        self.role = "user"  # "instructor", "trainee" (an instructor key is set) or "user"
        self.exam_key: str | None = None  # the exam this page takes (``?exam=`` or started)
        self.assignment: dict | None = None  # the assignment its key opened, not started
        self.wake = asyncio.Event()
        self.limiter = RateLimiter()
        self.last_rate_error = -1e9
        self.fps: float | None = None

    def post(self, msg: dict) -> None:
        with contextlib.suppress(asyncio.QueueFull):  # a client that never reads
            self.outbox.put_nowait(json.dumps(msg, allow_nan=False))
        self.wake.set()

    def post_state(self, text: str) -> None:
        self.state = text  # latest value: an unsent older snapshot is simply replaced
        self.wake.set()


class TrainerApp:
    """Build the Starlette app around one session.

    Parameters
    ----------
    session : TrainerSession
    token : str, optional
        Required as ``?token=`` on the page, the WebSocket and file downloads.
    cases_dir : Path
        Server-side case files (``save_case`` / ``load_case``), TOML.
    recordings_dir : Path
        Where ``record`` writes its HDF5 files.
    node_modules : Path, optional
        Where three.js is installed (found automatically otherwise).
    ui_rate_hz : float
        Snapshot push rate (Hz).
    notices : sequence of str
        Shown to every tab on connect (``init.notices``), e.g. why the default
        case was not loaded.
    instructor_key : str, optional
        With it, a page opened with ``?instructor=KEY`` is the instructor's (edits and
        assigns cases, sees the truth during exams) and every other page a trainee's
        (palpates, takes exams, never edits cases). Without it every page may edit,
        except during an exam.
    history_path : Path, optional
        The exam database (default ``recordings_dir / "exams.db"``).
    """

    def __init__(self, session: TrainerSession, *, token: str | None = None,
                 cases_dir: str | Path = "cases", recordings_dir: str | Path = "out/trainer",
                 node_modules: Path | None = None, ui_rate_hz: float = 60.0,
                 notices=(), instructor_key: str | None = None,
                 history_path: str | Path | None = None,
                 exam_resume_s: float = EXAM_RESUME_S) -> None:
        from ..exam.history import History
        from .exam import ExamDesk

        if not (math.isfinite(exam_resume_s) and exam_resume_s >= 0):
            raise ParameterError(f"exam resume time: expected a finite number of seconds "
                                 f">= 0, got {exam_resume_s!r}")
        self.exam_resume_s = float(exam_resume_s)
        self._orphan: asyncio.Task | None = None  # the exam's wait for its pages to return
        self._case_files = threading.Lock()  # save, delete, rename: one at a time
        self.session = session
        self.instructor_key = instructor_key or None
        self.notices = tuple(str(n) for n in notices)
        self.token = token or None
        self.cases_dir = Path(cases_dir)
        self.recordings_dir = Path(recordings_dir)
        self.history = History(history_path if history_path is not None
                               else self.recordings_dir / "exams.db")
        self.desk = ExamDesk(session, self.history, self.cases_dir, self.recordings_dir)
        self.node_modules = find_node_modules(node_modules)
        self.ui_rate_hz = float(ui_rate_hz)
        self.clients: set[_Client] = set()
        self._n_clients = 0
        self._n_recordings = 0
        self._global_limiter = RateLimiter(GLOBAL_RATE_PER_S, GLOBAL_BURST)
        self._accepting = 0
        self._last_reset_s = -math.inf
        self._descriptions: dict[str, tuple[int, str]] = {}
        self.loop_rate_hz = 0.0
        self.sent_states = 0
        self.app = Starlette(
            routes=[
                Route("/", self.page),
                Route("/favicon.ico", self.favicon),
                Route("/recordings/{name}", self.recording_file),
                Route("/instructor", self.instructor_page),
                Route("/instructor/exams.csv", self.instructor_csv),
                Route("/instructor/progress.png", self.instructor_progress),
                WebSocketRoute("/ws", self.websocket),
                Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
                Mount("/vendor/three/build", StaticFiles(
                    directory=self.node_modules / "three" / "build"), name="three"),
                Mount("/vendor/three/addons", StaticFiles(
                    directory=self.node_modules / "three" / "examples" / "jsm"),
                    name="three-addons"),
            ],
            lifespan=self._lifespan)

    # -- lifecycle ----------------------------------------------------------------
    @contextlib.asynccontextmanager
    async def _lifespan(self, app):
        if not self.session.running:
            self.session.start()
        task = asyncio.create_task(self._broadcast())
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            await asyncio.to_thread(self.desk.abandon, "the trainer server stopped")
            await asyncio.to_thread(self.session.stop)

    # -- auth -----------------------------------------------------------------------
    def _token_ok(self, given: str | None) -> bool:
        if self.token is None:
            return True
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())

    def _host_ok(self, headers) -> bool:
        """Without a token only loopback Host names are served: a page of another name
        that resolves to 127.0.0.1 (DNS rebinding) passes the Origin check, not this."""
        if self.token is not None:
            return True
        host = urlsplit("//" + headers.get("host", "")).hostname or ""
        return host in LOOPBACK_HOSTS

    def _role(self, ws: WebSocket) -> str:
        if self.instructor_key is None:
            return "user"
        given = ws.query_params.get("instructor")
        ok = given is not None and hmac.compare_digest(given.encode(),
                                                       self.instructor_key.encode())
        return "instructor" if ok else "trainee"

    @staticmethod
    def _same_origin(ws: WebSocket) -> bool:
        """Browsers send Origin: refuse pages of other sites (cross-site WebSocket hijacking)."""
        origin = ws.headers.get("origin")
        if origin is None:  # not a browser (scripts, tests)
            return True
        host = ws.headers.get("host", "")
        return urlsplit(origin).netloc == host

    # -- HTTP -----------------------------------------------------------------------
    async def page(self, request: Request) -> Response:
        if not self._host_ok(request.headers):
            return HTMLResponse("<h1>403</h1><p>unknown host name</p>", status_code=403)
        if not self._token_ok(request.query_params.get("token")):
            return HTMLResponse("<h1>403</h1><p>this trainer needs ?token=...</p>",
                                status_code=403)
        html = (STATIC_DIR / "index.html").read_text()
        return HTMLResponse(html, headers={"Cache-Control": "no-store"})

    async def favicon(self, request: Request) -> Response:
        """The trainer's icon (browsers ask for /favicon.ico on every page they load)."""
        return FileResponse(STATIC_DIR / "favicon.svg", media_type="image/svg+xml")

    # -- the instructor's pages: every trainee's exams -------------------------------
    def _instructor_ok(self, request: Request) -> bool:
        """The loopback host (or the token) and, with --instructor-key, that key."""
        q = request.query_params
        if not (self._host_ok(request.headers) and self._token_ok(q.get("token"))):
            return False
        if self.instructor_key is None:
            return True
        given = q.get("instructor")
        return given is not None and hmac.compare_digest(given.encode(),
                                                         self.instructor_key.encode())

    def _instructor_exams(self, request: Request) -> tuple[list[dict], str | None]:
        if not self._instructor_ok(request):
            raise HTTPException(403, "the instructor's page needs ?instructor=KEY")
        trainee = request.query_params.get("trainee") or None
        return self.history.exams(trainee), trainee

    async def instructor_page(self, request: Request) -> Response:
        from .._templates import render
        from .instructor import page_context

        exams, trainee = await asyncio.to_thread(self._instructor_exams, request)
        keep = {k: v for k, v in request.query_params.items() if k in ("instructor", "token")}
        html = render("palpsim.ui", "instructor.html.j2",
                      **page_context(exams, trainee, keep, self.history.path.name))
        return HTMLResponse(html, headers={"Cache-Control": "no-store"})

    async def instructor_csv(self, request: Request) -> Response:
        exams, trainee = await asyncio.to_thread(self._instructor_exams, request)
        text = await asyncio.to_thread(self.history.to_csv, trainee)
        return Response(text, media_type="text/csv", headers={
            "Content-Disposition": 'attachment; filename="exams.csv"',
            "Cache-Control": "no-store"})

    async def instructor_progress(self, request: Request) -> Response:
        from .instructor import progress_png

        exams, _ = await asyncio.to_thread(self._instructor_exams, request)
        png = await asyncio.to_thread(progress_png, exams)
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def recording_file(self, request: Request) -> Response:
        if not self._host_ok(request.headers) or \
                not self._token_ok(request.query_params.get("token")):
            raise HTTPException(403)
        name = request.path_params["name"]
        if not RECORDING_NAME_RE.match(name):
            raise HTTPException(404)
        if self.desk.exam is not None and name == self.desk.exam.recording.name:
            raise HTTPException(403)  # the running exam's file holds its case
        if self.instructor_key is not None and not EXAM_FILE_RE.match(name):
            # the trainer's own recordings hold the case in use: the instructor's only
            given = request.query_params.get("instructor")
            if given is None or not hmac.compare_digest(given.encode(),
                                                        self.instructor_key.encode()):
                raise HTTPException(403)
        if self.instructor_key is not None and EXAM_FILE_RE.match(name):
            # an exam's file holds its case (which may be given again): its trainee's
            # download key or the instructor's
            q = request.query_params
            keys = [(q.get("instructor"), self.instructor_key),
                    (q.get("exam_key"), self.desk.download_keys.get(name))]
            if not any(g is not None and k is not None
                       and hmac.compare_digest(g.encode(), k.encode()) for g, k in keys):
                raise HTTPException(403)
        try:
            p = (self.recordings_dir / name).resolve(strict=True)
            ok = p.parent == self.recordings_dir.resolve() and p.is_file()
        except (OSError, RuntimeError, ValueError):  # missing, a loop, a NUL byte
            ok = False
        if not ok:
            raise HTTPException(404)
        return FileResponse(p, filename=name)

    # -- state push -----------------------------------------------------------------
    def _state_view(self, c: _Client) -> str:
        """Which state ``c`` gets: "full"; "trainee" (no recording); "onlooker" (also no
        finger, forces or pressing during another page's exam: they map its lumps)."""
        if c.role == "instructor":
            return "full"
        if self.desk.active and c.exam_key != self.desk.owner():
            return "onlooker"
        return "trainee" if c.role == "trainee" else "full"

    FINGER_FIELDS = ("position_m", "intent_position_m", "press_force_n", "press_depth_m",
                     "indentation_m", "pressure_level", "force_n", "reference_force_n")
    """What an onlooker's state leaves out (:meth:`_state_view`)."""

    def _state_message(self, snap: dict, now: float, view: str = "full") -> dict:
        """The state a page of ``view`` (:meth:`_state_view`) gets."""
        s = self.session
        n = s.n_axes  # x, y (and z with 3 axes)
        depth = {k: snap[k] for k in ("press_depth_m", "indentation_m", "pressure_level")
                 if k in snap}
        msg = {"type": "state", "time_s": snap["time_s"], "tick": int(snap["tick"]),
               "position_m": _finite(snap["position_m"][:n]),
               "intent_position_m": _finite(snap["intent_position_m"]),
               "press_force_n": snap["press_force_n"], **depth,
               "force_n": _finite(snap["force_n"][:n]),
               "reference_force_n": _finite(snap["reference_force_n"][:n]),
               "faulted": bool(snap["faulted"]) or not s.running,
               "fault": s.fault, "running": s.running,
               "loop_rate_hz": round(self.loop_rate_hz, 1),
               "recording": (s.recording_path.name if s.recording_path and view == "full"
                             else None),
               "exam": self._exam_status(),
               "clients": len(self.clients), "server_time_s": now}
        if view == "onlooker":
            for k in self.FINGER_FIELDS:
                msg.pop(k, None)
            msg["withheld"] = "another page's exam is running: its finger is not shown"
        return msg

    def _exam_status(self) -> dict:
        """The exam's status for every page; ``paused`` with the cause while the loop is
        down under a running exam."""
        st = self.desk.status()
        s = self.session
        if self.desk.exam is not None and (not s.running or s.fault is not None
                                           or s.supervisor.faulted):
            st["paused"] = s.fault or "the loop stopped"
        return st

    async def _broadcast(self) -> None:
        period = 1.0 / self.ui_rate_hz
        s = self.session
        last_t, last_n = time.perf_counter(), s.bus.publishes
        last_gc = last_t
        nxt = last_t
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.perf_counter()))
            now = time.perf_counter()
            if now - last_t >= 1.0:
                n = s.bus.publishes
                self.loop_rate_hz = (n - last_n) / (now - last_t)
                last_t, last_n = now, n
            if now - last_gc >= 2.0:
                s.collect_garbage()
                last_gc = now
            if nxt < now - 1.0:
                nxt = now  # we were away: no burst of pushes
            if not self.clients:
                continue
            snap = s.snapshot()
            if snap is None:
                continue
            texts = {}
            for c in list(self.clients):
                t = self._state_view(c)
                if t not in texts:
                    texts[t] = json.dumps(self._state_message(snap, now, t), allow_nan=False)
                c.post_state(texts[t])
            self.sent_states += 1

    async def _sender(self, c: _Client) -> None:
        while True:
            await c.wake.wait()
            c.wake.clear()
            while not c.outbox.empty():
                await c.ws.send_text(c.outbox.get_nowait())
            if c.state is not None:
                text, c.state = c.state, None
                await c.ws.send_text(text)

    # -- WebSocket --------------------------------------------------------------------
    def _init_message(self, c: _Client | None = None) -> dict:
        """What a page learns on connect (``c``: its connection; None: a page without an
        instructor key, which is blind during an exam)."""
        s = self.session
        cfg = s.config
        g = s.guard
        lib = self._cases_message(c)
        return {"type": "init",
                "materials": list(MATERIALS),
                "config": {"n_axes": s.n_axes, "stiffness_limit_n_per_m": g.limit_n_per_m,
                           "stiffness_guard": g.to_dict(),
                           "half_range_m": s.half_range_m,
                           "finger_limit_m": s.finger_limit_m,
                           "control_period_s": s.period_s,
                           "finger_mass_kg": s.finger_mass_kg,
                           "finger_stiffness_n_per_m": s.finger_stiffness_n_per_m,
                           "finger_damping_n_s_per_m": s.finger_damping_n_s_per_m,
                           "force_limit_n": cfg.controller.force_limit_n,
                           "max_message_chars": MAX_MESSAGE_CHARS,
                           "ui_rate_hz": self.ui_rate_hz,
                           # the vertical-strip guide: strips one pad radius apart, so
                           # each overlaps the last by half the pad (the scored pattern)
                           "strip_guide_step_m": FINGER_PAD_RADIUS_M,
                           "search_area_half_m": self.desk.area().half_m},
                "rendering": self._rendering_dict(),
                "device": {"name": type(s.device).__name__,
                           "simulated": s.simulated_finger,
                           "controller": type(s.controller).__name__,
                           "supervisor": type(s.supervisor).__name__},
                "case": self._case_for(c), "case_hidden": self._hidden(c),
                "cases": lib["cases"], "case_descriptions": lib["descriptions"],
                "role": c.role if c else "user",
                "exam": self._exam_status(), **self._own_exam(c),
                "notices": list(self.notices),
                "token_required": self.token is not None}

    def _own_exam(self, c: _Client | None) -> dict:
        """For a page with an exam key: its assignment (trainee, nothing of the case) or
        its running exam's markers, to resume."""
        if c is None or c.exam_key is None:
            return {}
        d = self.desk
        if d.exam is not None and d.owner() == c.exam_key:
            return {"my_exam": {"running": True, "trainee": d.exam.trainee,
                                "markers": d.markers()}}
        if c.assignment is not None:
            return {"my_exam": {"running": False, "trainee": c.assignment["trainee"]}}
        return {}

    def _rendering_dict(self) -> dict:
        """The rendering method in use, the methods to choose from, and its guard."""
        s = self.session
        return {"method": s.config.rendering.method, "methods": list(RENDERING_METHODS),
                # each method's stiffness limit here (computed before the loop ran): a
                # method whose limit is 0 renders no lump steadily and is not offered
                "limits_n_per_m": {m: s.guard_for(m).limit_n_per_m for m in RENDERING_METHODS},
                "stiffness_limit_n_per_m": s.guard.limit_n_per_m,
                "stiffness_guard": s.guard.to_dict(),
                "switchable": callable(getattr(s.controller, "set_rendering", None))}

    def _rendering_message(self) -> dict:
        return {"type": "rendering", **self._rendering_dict()}

    def _case_dict(self) -> dict:
        t = self.session.tissue
        return (t if t is not None else Tissue()).to_dict()

    def _hidden(self, c: _Client | None) -> bool:
        """Whether ``c`` may not see the case: an exam runs and it is not the instructor."""
        return self.desk.active and (c is None or c.role != "instructor")

    def _case_for(self, c: _Client | None) -> dict:
        """The case as ``c`` may see it: during an exam, without its lumps (blind)."""
        if self._hidden(c):
            return {**Tissue().to_dict(), "description": "hidden until the exam ends"}
        return self._case_dict()

    def _list_cases(self) -> list[str]:
        if not self.cases_dir.is_dir():
            return []
        return sorted(p.stem for p in self.cases_dir.glob("*.toml"))[:500]

    def _description(self, name: str) -> str:
        """A saved case's description, cached by the file's modification time (a file that
        does not parse says so)."""
        p = self.cases_dir / f"{name}.toml"
        try:
            mtime = p.stat().st_mtime_ns
            hit = self._descriptions.get(name)
            if hit is not None and hit[0] == mtime:
                return hit[1]
            with open(p, "rb") as fh:
                d = tomllib.load(fh).get("description", "")
            d = d if isinstance(d, str) else ""
        except (OSError, tomllib.TOMLDecodeError):
            return "(not a readable case file)"
        self._descriptions[name] = (mtime, d)
        return d

    def _cases_message(self, c: _Client | None = None, **extra: Any) -> dict:
        """The saved cases, with their descriptions except for a trainee (a saved case
        may be given as an exam, and its description may tell its lumps)."""
        trainee = c is not None and c.role == "trainee"
        names = [] if trainee else self._list_cases()  # a saved case may be an exam's
        desc = {n: self._description(n) for n in names}
        return {"type": "cases", "cases": names, "descriptions": desc, **extra}

    def _case_file(self, mtype: str, f: dict, tissue: Tissue | None = None) -> dict:
        """save_case (``tissue``, else the case in use; refused over an existing name
        unless ``overwrite``), delete_case, rename_case (refused onto an existing name):
        the case files under --cases-dir, one operation at a time, and a rename is a
        hard link then an unlink (never over another file, even from another process)."""
        name = f["name"]
        p = self.cases_dir / f"{name}.toml"
        with self._case_files:
            if mtype == "save_case":
                if p.exists() and not f.get("overwrite", False):
                    return {"type": "case_exists", "name": name}
                self.cases_dir.mkdir(parents=True, exist_ok=True)
                t = tissue if tissue is not None else self.session.tissue
                save_tissue(t if t is not None else Tissue(), p)
                return self._cases_message(None, saved=name)
            if not p.is_file():
                raise ParameterError(f"{mtype}: no case named {name!r}")
            if mtype == "delete_case":
                p.unlink()
                return self._cases_message(None, deleted=name)
            target = self.cases_dir / f"{f['new_name']}.toml"
            try:
                os.link(p, target)  # fails if the target exists: no case is overwritten
            except FileExistsError:
                raise ParameterError(f"rename_case: a case named {f['new_name']!r} exists; "
                                     "delete or rename it first") from None
            except FileNotFoundError:
                raise ParameterError(f"rename_case: no case named {name!r}") from None
            p.unlink()
            return self._cases_message(None, renamed=[name, f["new_name"]])

    def _broadcast_case(self, origin: _Client | None) -> None:
        for c in list(self.clients):
            c.post({"type": "case", "case": self._case_for(c), "hidden": self._hidden(c),
                    "origin": origin.id if origin else None})

    async def websocket(self, ws: WebSocket) -> None:
        if not (self._host_ok(ws.headers) and self._token_ok(ws.query_params.get("token"))
                and self._same_origin(ws)):
            await ws.close(code=1008)  # policy violation
            return
        if len(self.clients) + self._accepting >= MAX_CLIENTS:
            await ws.close(code=1013)  # try again later
            return
        self._accepting += 1  # the slot is taken before the await: no race past the cap
        try:
            await ws.accept()
        finally:
            self._accepting -= 1
        self._n_clients += 1
        c = _Client(ws, self._n_clients)
        c.role = self._role(ws)
        notice = await self._bind_exam_key(c, ws.query_params.get("exam"))
        self.clients.add(c)
        sender = asyncio.create_task(self._sender(c))
        c.post({"type": "hello", "client": c.id})
        c.post(self._init_message(c))
        if notice:  # the page forgets the link: it starts nothing
            c.post({"type": "exam_link_refused", "message": notice})
        try:
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                text = msg.get("text")
                if self._over_rate(c):
                    continue
                if text is None:
                    c.post({"type": "error", "message": "expected a text frame with a JSON "
                            "object"})
                    continue
                await self._handle(c, text)
        except WebSocketDisconnect:
            pass
        finally:
            self.clients.discard(c)
            key = self.desk.owner()
            if (self.desk.exam is not None and c.exam_key == key
                    and not any(o.exam_key == key for o in self.clients)):
                # the exam's last page left: it waits for its trainee to come back
                self._orphan = asyncio.create_task(self._abandon_later(key))
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender

    def _over_rate(self, c: _Client) -> bool:
        """Whether ``c``'s message is dropped by the rate limits (told at most twice a
        second). The global budget binds only clients spending more than half their own
        burst: a quiet client stays served while others flood."""
        own = c.limiter.allow()
        if own and (c.limiter.tokens >= c.limiter.burst / 2 or self._global_limiter.allow()):
            return False
        now = time.monotonic()
        if now - c.last_rate_error >= 0.5:  # do not answer a flood with a flood
            c.last_rate_error = now
            which = (f"this connection's limit, {c.limiter.rate_per_s:g}/s" if not own
                     else f"the server's limit over all connections, "
                          f"{self._global_limiter.rate_per_s:g}/s")
            c.post({"type": "error", "message": f"rate limit: too many messages "
                    f"({which}); dropped {c.limiter.dropped} so far"})
        return True

    async def _bind_exam_key(self, c: _Client, key: str | None) -> str | None:
        """Give the page opened with ``?exam=KEY`` its exam: the running one (it resumes,
        with its markers) or its assignment, not started yet. Returns why not, if not."""
        if not key:
            return None
        d = self.desk
        owner = d.owner()
        if owner is not None and hmac.compare_digest(owner.encode(), key.encode()):
            c.exam_key = key
            if self._orphan is not None:  # its trainee is back
                self._orphan.cancel()
                self._orphan = None
            return None
        if self.instructor_key is None or len(key) > 64:
            return "this exam link is not valid (the exam is over or never existed)"
        a = await asyncio.to_thread(self.desk.history.assignment, key)
        if a is None:
            return "this exam link is not valid: ask your instructor for a new one"
        if a["exam_id"] is not None:
            return (f"this exam link was used: the exam is over ({a['outcome'] or 'ended'}); "
                    "ask your instructor for a new one")
        c.exam_key, c.assignment = key, a
        return None

    async def _abandon_later(self, key: str) -> None:
        """End the exam ``key`` as abandoned unless one of its pages returns in time."""
        await asyncio.sleep(self.exam_resume_s)
        if self.desk.owner() == key and not any(o.exam_key == key for o in self.clients):
            self._orphan = None
            await self._abandon(f"the trainee's page left and did not come back within "
                                f"{self.exam_resume_s:g} s")

    async def _abandon(self, cause: str) -> None:
        """End the running exam unscored (the history keeps it as abandoned: cause) and
        tell every page why; its pages hold no key any more."""
        d = self.desk
        if d.exam is None or d.ending:  # none, or a finish or abandon already ends it
            return
        d.ending, key = True, d.exam.key
        msg = await asyncio.to_thread(d.abandon, cause)
        self._end_pages(key)
        if msg is not None:
            self._post_all(msg)
            self._broadcast_case(None)

    def _end_pages(self, key: str) -> None:
        for o in list(self.clients):
            if o.exam_key == key:
                o.exam_key = o.assignment = None

    async def _handle(self, c: _Client, text: str) -> None:
        mtype = None
        try:
            mtype, f = parse_message(text)
            reply = await self._dispatch(c, mtype, f)
        except (ProtocolError, ParameterError) as exc:
            c.post({"type": "error", "message": str(exc)})
            if mtype in ("set_case", "load_case_toml", "load_case"):  # the case in use
                c.post({"type": "case", "case": self._case_for(c), "hidden": self._hidden(c),
                        "origin": c.id, "refused": True})
            return
        except OSError as exc:  # a file the server writes or reads: no path in the reply
            c.post({"type": "error", "message": f"file error: {exc.strerror or 'I/O error'}"})
            return
        except Exception as exc:  # noqa: BLE001 - never take the session down
            print(f"palpsim serve: {mtype}: {type(exc).__name__}: {exc}", file=sys.stderr)
            c.post({"type": "error", "message": f"{mtype or 'message'}: internal error, the "
                    "request was not carried out"})
            return
        if reply is not None:
            c.post(reply)

    # Longer than 60 lines because it is the one switch over the message types (one short
    # branch each), so that every type's handling is in one place.
    async def _dispatch(self, c: _Client, mtype: str, f: dict) -> dict | None:
        s = self.session
        self._allowed(c, mtype)
        if mtype in EXAM_MESSAGES:
            return await self._dispatch_exam(c, mtype, f)
        if mtype == "ping":
            return {"type": "pong"}
        if mtype == "finger":
            if self.desk.active and self.desk.owner() != c.exam_key:
                raise ProtocolError("finger: an exam is running; only its page moves the "
                                    "finger")
            s.set_finger(f["position_m"], f.get("press_force_n"), f.get("press_depth_m"))
            return None
        if mtype == "client_stats":
            c.fps = f["fps"]
            return None
        if mtype == "set_case":
            self._apply_case(await asyncio.to_thread(Tissue.from_schema, f["case"]), c,
                             mtype)
            return None
        if mtype == "load_case_toml":
            data = parse_toml(f["toml"], "case")
            # validation (overlap checks) runs off the event loop: other clients stay served
            self._apply_case(await asyncio.to_thread(Tissue.from_dict, data), c, mtype)
            return None
        if mtype == "get_case_toml":
            if self._hidden(c):
                raise ProtocolError("get_case_toml: the case is hidden until the exam ends")
            t = s.tissue if s.tissue is not None else Tissue()
            return {"type": "case_toml", "toml": dumps_tissue(t)}
        if mtype in ("save_case", "delete_case", "rename_case"):
            draft = None
            if mtype == "save_case" and f.get("case") is None and self.desk.active:
                raise ProtocolError("save_case: an exam is running and the case in use is "
                                    "its own; save your draft instead")
            if f.get("case") is not None:  # the instructor's draft: checked, not applied
                draft = await asyncio.to_thread(Tissue.from_schema, f["case"])
                await asyncio.to_thread(s.check_tissue, draft)
            reply = await asyncio.to_thread(self._case_file, mtype, f, draft)
            if reply["type"] == "cases":  # every page's list follows
                for other in list(self.clients):
                    if other is not c:
                        other.post(self._cases_message(other))
            return reply
        if mtype == "load_case":
            p = self.cases_dir / f"{f['name']}.toml"
            if not p.is_file():
                raise ParameterError(f"no case named {f['name']!r}")
            try:
                tissue = await asyncio.to_thread(load_tissue, p)
            except ParameterError as exc:  # name the case, not the server's path
                raise ParameterError(str(exc).replace(str(p), f"case {f['name']!r}")) from None
            if c.role == "instructor":  # into the instructor's private draft, not applied
                return {"type": "draft", "name": f["name"], "case": tissue.to_dict()}
            self._apply_case(tissue, c, mtype)
            return None
        if mtype == "list_cases":
            return self._cases_message(c)
        if mtype == "set_rendering":
            # the guard of the new method is a linear analysis (0.1-2 s): off the event loop;
            # the switch itself after the role check again (an exam may have started)
            guard = await asyncio.to_thread(s.guard_for, f["method"])
            self._allowed(c, mtype)
            if guard.limit_n_per_m <= 0.0:
                raise ProtocolError(
                    f"set_rendering: '{f['method']}' renders no lump steadily on this device "
                    f"(its stiffness limit here is 0 N/mm); keep another method. Why: "
                    f"{guard.plain(Tissue())} {guard.source}")
            s.set_rendering(f["method"])
            msg = self._rendering_message()
            for other in list(self.clients):
                other.post(msg)
            return None
        if mtype == "record":
            if f["on"]:
                p = await asyncio.to_thread(s.start_recording, self._new_recording_path(c))
                return {"type": "recording", "on": True, "name": p.name}
            p = await asyncio.to_thread(s.stop_recording)
            return {"type": "recording", "on": False, "name": p.name if p else None}
        if mtype == "reset":
            now = time.monotonic()
            if s.running and s.fault is None and not s.supervisor.faulted:
                raise ProtocolError("reset: the loop is running and not faulted; nothing to "
                                    "reset")
            if now - self._last_reset_s < RESET_MIN_INTERVAL_S:
                raise ProtocolError(f"reset: at most one every {RESET_MIN_INTERVAL_S:g} s")
            if self.desk.starting is not None or self.desk.ending:
                raise ProtocolError("reset: an exam is starting or ending; try again in a "
                                    "moment")
            self._last_reset_s = now
            if self.desk.exam is not None:  # the loop stopped under it: the exam ends here
                why = s.fault or ("the safety supervisor stopped the loop"
                                  if s.supervisor.faulted else "the loop stopped")
                await self._abandon(f"the loop faulted ({why}) and was restarted")
            await asyncio.to_thread(s.stop)
            await asyncio.to_thread(s.start)
            return {"type": "reset", "running": s.running}
        raise ProtocolError(f"unhandled message type {mtype!r}")  # pragma: no cover

    def _allowed(self, c: _Client, mtype: str) -> None:
        """Refuse what ``c``'s role may not do now (ProtocolError, one line). Called when
        a message arrives and again where it takes effect, after any worker thread."""
        if mtype in INSTRUCTOR_ONLY and c.role == "trainee":
            raise ProtocolError(f"{mtype}: only the instructor may do this (the page opened "
                                "with ?instructor=...)")
        if mtype in ("set_case", "load_case_toml", "load_case", "set_rendering", "record") \
                and self.desk.active and not (mtype == "load_case" and c.role == "instructor"):
            raise ProtocolError(f"{mtype}: an exam is running; the device's case and "
                                "settings stay fixed until it ends")

    async def _dispatch_exam(self, c: _Client, mtype: str, f: dict) -> dict | None:
        d = self.desk
        if mtype == "assign_exam":
            a = await asyncio.to_thread(d.assign, f)
            return {"type": "assigned", **a, "link": f"/?exam={a['key']}"}
        if mtype == "start_exam":
            return await self._start_exam(c, f)
        if mtype == "place_marker":
            return {"type": "markers", "markers": d.place(c.exam_key, f)}
        if mtype == "remove_marker":
            return {"type": "markers", "markers": d.remove(c.exam_key, f["index"])}
        key = c.exam_key
        exam = d._mine(key, "finish_exam")  # refused here, before any state changes
        d.ending = True  # markers, a second finish, an abandon: refused from here on
        try:
            result = await asyncio.to_thread(d.finish, key)  # finish_exam
        except BaseException:
            self._end_pages(key)
            self._post_all({"type": "exam", "active": False, "abandoned": True,
                            "id": exam.id, "trainee": exam.trainee,
                            "cause": "its scoring failed"})
            self._broadcast_case(None)
            raise
        msg = {"type": "exam_result", **_finite_tree(result)}
        for o in list(self.clients):  # the truth: the exam's pages only, once
            if o.exam_key == key:
                o.post(msg)
        self._end_pages(key)
        self._post_all({"type": "exam", "active": False, "id": result["id"]})
        self._broadcast_case(None)  # the case the device had before the exam
        return None

    async def _start_exam(self, c: _Client, f: dict) -> None:
        """With an instructor key, a trainee's page starts the exam assigned to its key
        (nothing else); without one, any page starts one on ``f``'s case."""
        d = self.desk
        if d.active:
            raise ProtocolError("start_exam: an exam is running; one exam at a time on "
                                "this device")
        if self.instructor_key is not None:
            if c.role == "instructor":
                raise ProtocolError("start_exam: the instructor assigns an exam to a trainee "
                                    "(assign_exam); the trainee's page starts it")
            if c.assignment is None:
                raise ProtocolError("start_exam: no exam is assigned to this page; open the "
                                    "exam link your instructor gave you")
            key, assignment = c.exam_key, c.assignment
        else:
            if not f.get("trainee"):
                raise ProtocolError("start_exam: trainee: give your name")
            key, assignment = secrets.token_urlsafe(12), None
        self.session.hold(key)  # blind and fixed from here on, before the worker thread
        d.starting = key
        c.exam_key = key
        try:
            status = await asyncio.to_thread(d.start, key, f, assignment)
        except BaseException:
            if assignment is None:
                c.exam_key = None
            raise
        finally:
            self._broadcast_case(None)
        for o in list(self.clients):  # the assignment is used: no page starts it again
            if o.exam_key == key:
                o.assignment = None
        for o in list(self.clients):  # the key to its own pages only (a reload resumes)
            o.post({"type": "exam", **status,
                    **({"key": key, "mine": True} if o.exam_key == key else {})})
        return None

    def _post_all(self, msg: dict) -> None:
        for other in list(self.clients):
            other.post(msg)

    def _new_recording_path(self, c: _Client) -> Path:
        """A name no earlier recording has: time stamp, client and a counter."""
        stamp = time.strftime("trainer-%Y%m%d-%H%M%S")
        while True:
            self._n_recordings += 1
            p = self.recordings_dir / f"{stamp}-{c.id}-{self._n_recordings}.h5"
            if not p.exists():
                return p

    def _apply_case(self, tissue: Tissue, origin: _Client, mtype: str) -> None:
        # the role and the exam checked again: the validation ran in a worker thread, an
        # exam may have started meanwhile (the session also refuses while one holds it);
        # the session checks the stiffness guard (ParameterError with the limit and why:
        # sent to the client, whose case is reverted) and the workspace
        self._allowed(origin, mtype)
        self.session.set_tissue(tissue)
        self._broadcast_case(origin)

"""The trainer's blind exam: one at a time on the shared device, kept in the history.

The server, not the page, keeps the exam blind: while an exam starts or runs, every
client that is not an authenticated instructor receives the case without its lumps
(the server's ``case`` and ``init`` messages are redacted, ``get_case_toml`` is refused,
the running exam's recording is not served), nobody can change the case, and only the
exam's page moves the finger. A generated case is drawn from the trainee's case number
through a secret of the history database (HMAC), so neither the number nor the exam's
name lets anyone rebuild it; at the end the truth goes to the exam's page only and the
device returns to the case it had before. The exam records the loop from the moment
the finger is at its start point to the finish, with the markers and the search area
in the file; its scores are :func:`palpsim.exam.scoring.score_exam` of that file, so
the feedback page and an offline check of it agree by construction.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..exam.cases import generate_case
from ..exam.history import History
from ..exam.scoring import COVERAGE_CELL_M, Area, Marker, coverage_map, score_exam, truth_of
from ..params import ParameterError
from ..recording import load_recording
from ..tissue import Tissue, dumps_tissue, load_tissue

MAX_MARKERS = 20
ARRIVE_TIMEOUT_S = 3.0
"""How long the start waits for the finger to reach the start point (s)."""


@dataclass
class Exam:
    """The exam in progress."""

    id: int
    client: int
    trainee: str
    case_name: str
    difficulty: str | None
    tissue: Tissue
    previous: Tissue | None
    recording: Path
    started_s: float
    markers: list[Marker] = field(default_factory=list)

    def status(self, now_s: float) -> dict:
        """What every page may know of the exam (no truth, nothing to rebuild it from)."""
        return {"active": True, "id": self.id, "trainee": self.trainee,
                "elapsed_s": now_s - self.started_s, "n_markers": len(self.markers)}


def case_seed(secret: str, difficulty: str, number: int) -> int:
    """The generator seed of case ``number`` of ``difficulty`` under ``secret``."""
    mac = hmac.new(secret.encode(), f"{difficulty}:{int(number)}".encode(), hashlib.sha256)
    return int.from_bytes(mac.digest()[:4], "big") & 0x7FFFFFFF


FORCE_PROFILE_POINTS = 400
"""At most this many points of the feedback page's force profile."""


def force_profile(time_s: np.ndarray, felt_force_n: np.ndarray) -> dict:
    """|force on the finger| over the exam for the feedback page, at most
    FORCE_PROFILE_POINTS points: the largest value of each run of ticks (so the peak the
    scores give is the profile's peak) at the run's first time."""
    t = np.asarray(time_s, float)
    f = np.linalg.norm(np.asarray(felt_force_n, float), axis=1) if len(t) else np.zeros(0)
    step = max(1, -(-len(t) // FORCE_PROFILE_POINTS))
    idx = np.arange(0, len(t), step)
    peaks = np.maximum.reduceat(f, idx) if len(t) else f
    return {"time_s": [round(float(v - t[0]), 4) for v in t[idx]] if len(t) else [],
            "force_n": [float(v) for v in peaks]}


def _rows(covered: np.ndarray) -> list[str]:
    return ["".join("1" if c else "0" for c in row) for row in covered]


def coverage_maps(position_m: np.ndarray, area: Area, levels: np.ndarray | None) -> dict:
    """The feedback page's maps: the cells the pad covered (rows from -y to +y, "1" =
    covered; :func:`palpsim.exam.scoring.coverage_map`), overall and per pressing level."""
    xy = position_m[:, :2]
    out = {"half_m": area.half_m, "cell_m": COVERAGE_CELL_M,
           "rows": _rows(coverage_map(xy, area)), "by_level": {}}
    if levels is not None:
        for lv in ("light", "medium", "deep"):
            out["by_level"][lv] = _rows(coverage_map(xy[levels == lv], area))
    return out


def levels_of(rec, tissue) -> np.ndarray | None:
    """Each tick's pressing level (3 axes with a bed: the bed's level of the indentation
    the encoder's z gives, as the trainer shows it live), else None."""
    bed = getattr(tissue, "bed", None)
    pos = np.asarray(rec["encoder_position_m"])
    if bed is None or pos.ndim != 2 or pos.shape[1] < 3:
        return None
    return np.array([bed.level(bed.surface_z_m - z) for z in pos[:, 2]])


class ExamDesk:
    """Starts, marks and finishes exams on a :class:`palpsim.ui.session.TrainerSession`.

    Parameters
    ----------
    session : the trainer session (its tissue, recorder and finger limit)
    history : the exam database (it also keeps the secret of generated cases)
    cases_dir, recordings_dir : saved cases (assigned by name) and where exams record
    """

    def __init__(self, session, history: History, cases_dir: Path, recordings_dir: Path,
                 clock=time.time) -> None:
        self.session = session
        self.history = history
        self.cases_dir = Path(cases_dir)
        self.recordings_dir = Path(recordings_dir)
        self.exam: Exam | None = None
        self.download_keys: dict[str, str] = {}  # exam file -> its trainee's download key
        self.starting: int | None = None  # the starting page's id, set by the server
        # before the start's worker thread runs
        self._clock = clock

    @property
    def active(self) -> bool:
        return self.exam is not None or self.starting is not None

    def owner(self) -> int | None:
        return self.exam.client if self.exam is not None else self.starting

    def status(self) -> dict:
        if self.exam is not None:
            return self.exam.status(self._clock())
        return {"active": self.starting is not None, "starting": self.starting is not None}

    def _case(self, f: dict) -> tuple[str, str | None, Tissue]:
        if f.get("case"):
            p = self.cases_dir / f"{f['case']}.toml"
            if not p.is_file():
                raise ParameterError(f"start_exam: no case named {f['case']!r}")
            try:
                return f["case"], None, load_tissue(p)
            except ParameterError as exc:  # name the case, not the server's path
                raise ParameterError(str(exc).replace(str(p), f"case {f['case']!r}")) from None
        diff = f.get("difficulty") or "medium"
        number = f.get("seed")
        if number is None:
            number = int(self._clock() * 1e6) % (2**31 - 1)
        seed = case_seed(self.history.secret(), diff, number)
        tissue = generate_case(seed, diff, self.session.workspace,
                               stiffness_limit_n_per_m=self.session.guard.limit_n_per_m,
                               depth=self.session.n_axes == 3)
        return f"generated {diff} no. {number}", diff, tissue

    def start(self, client: int, f: dict) -> dict:
        """Start an exam for ``f['trainee']`` (see :class:`palpsim.ui.protocol.StartExam`);
        the server has set :attr:`starting` to ``client``. On any failure nothing is left
        behind: the previous case is back and the history has no row."""
        s = self.session
        previous, eid = s.tissue, None
        try:
            if s.recording_path is not None:
                raise ParameterError("start_exam: a recording is running; stop it first (the "
                                     "exam records the loop itself)")
            name, diff, tissue = self._case(f)
            truth_of(tissue)  # scored lumps only (round): refused now, not at the finish
            s.set_tissue(tissue)  # validated: guard, workspace, edge gap, start point
            self._to_start_point()
            eid = self.history.start_exam(f["trainee"], name, dumps_tissue(tissue), diff)
            rec = self.recordings_dir / f"exam-{eid}.h5"
            s.start_recording(rec, {"exam_id": eid, "trainee": f["trainee"],
                                    "exam_case": name})
            self.exam = Exam(eid, client, f["trainee"], name, diff, tissue, previous, rec,
                             self._clock())
            return self.exam.status(self._clock())
        except BaseException:
            if eid is not None:
                self.history.delete_exam(eid)
            if s.recording_path is not None and self.exam is None:
                s.stop_recording()
            if s.tissue is not previous:
                s.set_tissue(previous)
            raise
        finally:
            self.starting = None

    def _to_start_point(self) -> None:
        """Send the finger to the start point and wait (at most ARRIVE_TIMEOUT_S) until the
        platform is within 2 mm of it: the travel there is not part of the exam."""
        s = self.session
        target = s.start_position_m[:2]
        s.set_finger(target)
        t_end = time.monotonic() + ARRIVE_TIMEOUT_S
        while time.monotonic() < t_end and s.running:
            snap = s.snapshot()
            if snap is not None and math.hypot(*(snap["position_m"][:2] - target)) < 2e-3:
                return
            time.sleep(0.02)

    def _mine(self, client: int, what: str) -> Exam:
        if self.exam is None:
            raise ParameterError(f"{what}: no exam is running")
        if self.exam.client != client:
            raise ParameterError(f"{what}: the exam belongs to another page")
        return self.exam

    def place(self, client: int, f: dict) -> list[dict]:
        e = self._mine(client, "place_marker")
        if len(e.markers) >= MAX_MARKERS:
            raise ParameterError(f"place_marker: at most {MAX_MARKERS} markers")
        x, y = f["position_m"]
        e.markers.append(Marker(float(x), float(y), f.get("radius_m"), f.get("hardness")))
        return [m.to_dict() for m in e.markers]

    def remove(self, client: int, index: int) -> list[dict]:
        e = self._mine(client, "remove_marker")
        if not 0 <= index < len(e.markers):
            raise ParameterError(f"remove_marker: no marker {index}")
        e.markers.pop(index)
        return [m.to_dict() for m in e.markers]

    def area(self) -> Area:
        return Area(self.session.finger_limit_m)

    def finish(self, client: int) -> dict:
        """End the exam: close its recording (with the markers and the search area in the
        file), score it, keep it; the result with the truth. The device returns to its
        previous case whatever happens."""
        e = self._mine(client, "finish_exam")
        markers = [m.to_dict() for m in e.markers]
        area = self.area()
        try:
            self.session.stop_recording(final_attrs={
                "exam_markers_json": json.dumps(markers), "exam_area_half_m": area.half_m})
            rec = load_recording(e.recording)
            levels = levels_of(rec, e.tissue)
            scores = score_exam(rec.time_s, rec["encoder_position_m"],
                                rec["reference_force_n"], e.markers, e.tissue, area,
                                levels=levels)
            maps = coverage_maps(np.asarray(rec["encoder_position_m"]), area, levels)
            profile = force_profile(rec.time_s, rec["reference_force_n"])
            self.history.finish_exam(e.id, markers, scores, str(e.recording))
        finally:
            self.exam = None
            self.session.set_tissue(e.previous)
        import secrets

        key = self.download_keys[e.recording.name] = secrets.token_urlsafe(12)
        return {"id": e.id, "trainee": e.trainee, "case": e.case_name,
                "difficulty": e.difficulty, "scores": scores, "markers": markers,
                "recording": e.recording.name, "recording_key": key,
                "truth": e.tissue.to_dict(), "coverage_map": maps, "force_profile": profile}

    def abandon(self) -> None:
        """Drop a running exam (its page left, or the loop restarts): its recording is
        closed, no scores (the history keeps it unfinished), the previous case returns."""
        e = self.exam
        if e is None:
            return
        self.exam = None
        self.session.stop_recording()
        self.session.set_tissue(e.previous)

"""The trainer's blind exam: one at a time on the shared device, kept in the history.

The server, not the page, keeps the exam blind: while an exam starts or runs, every
client that is not an authenticated instructor receives the case without its lumps
(the server's ``case`` and ``init`` messages are redacted, ``get_case_toml`` is refused,
the running exam's recording is not served), nobody can change the case, and only the
exam's pages move the finger.

With an instructor key the instructor *assigns* exams (:meth:`ExamDesk.assign`): a saved
case, or a generated one drawn from a secret seed made for that exam (kept in the
history, so that the instructor can draw it again); the trainee opens it with the key
the assignment gives, and only that key starts it, once. An exam belongs to its key, not
to a connection: a reload or a reconnect with the key resumes it with its markers. At
the end the truth goes to the exam's pages only, once, and the device returns to the
practice case it had before. The exam records the loop from the moment the finger is at
its start point to the finish, with the markers and the search area in the file; its
scores are :func:`palpsim.exam.scoring.score_exam` of that file, so the feedback page and
an offline check of it agree by construction.
"""

from __future__ import annotations

import hmac
import json
import math
import secrets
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
    """The exam in progress. ``key`` is what its pages hold (an assignment's key, or the
    one :meth:`ExamDesk.start` made): every connection with it is the exam's."""

    id: int
    key: str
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


def new_exam_seed() -> int:
    """A generated exam case's seed: secret, made for that exam (stored in the history)."""
    return secrets.randbelow(2**31 - 1)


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
    """Assigns, starts, marks and finishes exams on a
    :class:`palpsim.ui.session.TrainerSession`.

    Parameters
    ----------
    session : the trainer session (its tissue, recorder and finger limit)
    history : the exam database (assignments, exams, the seeds of generated cases)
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
        self.starting: str | None = None  # the starting exam's key, set by the server
        # before the start's worker thread runs
        self.ending = False  # a finish or an abandon runs (set before its worker thread)
        self._clock = clock

    @property
    def active(self) -> bool:
        return self.exam is not None or self.starting is not None

    def owner(self) -> str | None:
        """The key of the exam that runs or starts (None: none)."""
        return self.exam.key if self.exam is not None else self.starting

    def status(self) -> dict:
        if self.exam is not None:
            return self.exam.status(self._clock())
        return {"active": self.starting is not None, "starting": self.starting is not None}

    def _saved_case(self, name: str, what: str) -> Tissue:
        p = self.cases_dir / f"{name}.toml"
        if not p.is_file():
            raise ParameterError(f"{what}: no case named {name!r}")
        try:
            return load_tissue(p)
        except ParameterError as exc:  # name the case, not the server's path
            raise ParameterError(str(exc).replace(str(p), f"case {name!r}")) from None

    def _generated(self, difficulty: str, seed: int) -> Tissue:
        return generate_case(seed, difficulty, self.session.workspace,
                             stiffness_limit_n_per_m=self.session.guard.limit_n_per_m,
                             depth=self.session.n_axes == 3)

    def assign(self, f: dict) -> dict:
        """An exam for trainee ``f['trainee']``: the saved case ``f['case']`` (checked now
        against this device) or a generated one of ``f['difficulty']`` (a new secret
        seed). Returns the assignment with the key its page opens it with."""
        if f.get("case"):
            tissue = self._saved_case(f["case"], "assign_exam")
            case, diff, seed = f["case"], None, None
        else:
            diff, seed = f.get("difficulty") or "medium", new_exam_seed()
            tissue, case = self._generated(diff, seed), None
        truth_of(tissue)  # scored lumps only (round): refused now, not at the finish
        self.session.check_tissue(tissue)
        key = self.history.assign(f["trainee"], case, diff, seed)
        return {"key": key, "trainee": f["trainee"],
                "case": case or f"generated {diff}"}

    def _case(self, f: dict, assignment: dict | None
              ) -> tuple[str, str | None, int | None, Tissue]:
        if assignment is not None:
            f = {"case": assignment["case_name"], "difficulty": assignment["difficulty"],
                 "seed": assignment["seed"]}
        if f.get("case"):
            return f["case"], None, None, self._saved_case(f["case"], "start_exam")
        diff = f.get("difficulty") or "medium"
        seed = f.get("seed")
        seed = new_exam_seed() if seed is None else int(seed)
        return f"generated {diff}", diff, seed, self._generated(diff, seed)

    def start(self, key: str, f: dict, assignment: dict | None = None) -> dict:
        """Start an exam under ``key`` (the server has set :attr:`starting` to it): the
        assignment's case, or (without roles) ``f``'s (see
        :class:`palpsim.ui.protocol.StartExam`). On any failure nothing is left behind:
        the previous case is back and the history has no row."""
        s = self.session
        previous, eid, recording = s.tissue, None, False
        trainee = assignment["trainee"] if assignment is not None else f["trainee"]
        try:
            if not s.running or s.fault is not None or s.supervisor.faulted:
                raise ParameterError("start_exam: the loop is stopped or faulted; restart the "
                                     "loop first")
            if s.recording_path is not None:
                raise ParameterError("start_exam: a recording is running; stop it first (the "
                                     "exam records the loop itself)")
            name, diff, seed, tissue = self._case(f, assignment)
            truth_of(tissue)  # scored lumps only (round): refused now, not at the finish
            s.set_tissue(tissue, holder=key)  # validated: guard, workspace, edge gap, start
            self._to_start_point()
            eid = self.history.start_exam(trainee, name, dumps_tissue(tissue), diff, seed=seed,
                                          assignment=assignment["key"] if assignment else None)
            rec = self.recordings_dir / f"exam-{eid}.h5"
            s.start_recording(rec, {"exam_id": eid, "trainee": trainee, "exam_case": name})
            recording = True
            self.exam = Exam(eid, key, trainee, name, diff, tissue, previous, rec,
                             self._clock())
            return self.exam.status(self._clock())
        except BaseException:
            try:  # the case first: nothing of it may stay on the device
                if s.tissue is not previous:
                    s.set_tissue(previous, holder=key)
            finally:
                try:  # the exam's own recording only (another's made the start fail)
                    if recording and self.exam is None:
                        s.stop_recording()
                finally:
                    if eid is not None:
                        self.history.delete_exam(eid)
            raise
        finally:
            self.starting = None
            if self.exam is None:
                s.release(key)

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

    def _mine(self, key: str | None, what: str, ending: bool = False) -> Exam:
        """The running exam if ``key`` is its own; while it ends (:attr:`ending`) only
        for the finish that ends it (``ending``)."""
        if self.exam is None or (self.ending and not ending):
            raise ParameterError(f"{what}: no exam is running")
        if key is None or not hmac.compare_digest(self.exam.key.encode(), key.encode()):
            raise ParameterError(f"{what}: the exam belongs to another page")
        return self.exam

    def place(self, key: str | None, f: dict) -> list[dict]:
        """A marker where the trainee aims: ``f['position_m']`` (a click or tap on the
        plate), else the finger's intended position (not the platform's, which the lump
        pushes aside)."""
        e = self._mine(key, "place_marker")
        if len(e.markers) >= MAX_MARKERS:
            raise ParameterError(f"place_marker: at most {MAX_MARKERS} markers")
        if f.get("position_m") is not None:
            x, y = f["position_m"]
        else:
            x, y = self.session.intent_position_m[:2]
        e.markers.append(Marker(float(x), float(y), f.get("radius_m"), f.get("hardness")))
        return self.markers()

    def markers(self) -> list[dict]:
        return [m.to_dict() for m in self.exam.markers] if self.exam is not None else []

    def remove(self, key: str | None, index: int) -> list[dict]:
        e = self._mine(key, "remove_marker")
        if not 0 <= index < len(e.markers):
            raise ParameterError(f"remove_marker: no marker {index}")
        e.markers.pop(index)
        return self.markers()

    def area(self) -> Area:
        return Area(self.session.finger_limit_m)

    def finish(self, key: str | None) -> dict:
        """End the exam: close its recording (with the markers and the search area in the
        file), score it, keep it; the result with the truth (the history notes that its
        trainee has seen it). The device returns to its previous case whatever happens."""
        e = self._mine(key, "finish_exam", ending=True)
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
            self.history.mark_revealed(e.id)
        except BaseException as exc:  # kept as abandoned, not as a silent unfinished row
            self.history.abandon_exam(e.id, f"its scoring failed ({type(exc).__name__})")
            raise
        finally:
            self._close(e)
        key = self.download_keys[e.recording.name] = secrets.token_urlsafe(12)
        return {"id": e.id, "trainee": e.trainee, "case": e.case_name,
                "difficulty": e.difficulty, "scores": scores, "markers": markers,
                "recording": e.recording.name, "recording_key": key,
                "truth": e.tissue.to_dict(), "coverage_map": maps, "force_profile": profile}

    def abandon(self, cause: str) -> dict | None:
        """End a running exam unscored (its page left for good, or the loop stopped under
        it): its recording is closed, the history keeps it as "abandoned: cause", the
        previous case returns. Returns what every page is told (None: no exam)."""
        e = self.exam
        if e is None:
            return None
        try:
            self.session.stop_recording()
            self.history.abandon_exam(e.id, cause)
        finally:
            self._close(e)
        return {"type": "exam", "active": False, "abandoned": True, "id": e.id,
                "trainee": e.trainee, "cause": cause}

    def _close(self, e: Exam) -> None:
        """The practice case back on the device first, then the exam stops counting (no
        page sees the exam's case unhidden in between), then the device is free."""
        try:
            self.session.set_tissue(e.previous, holder=e.key)
        finally:
            self.exam = None
            self.ending = False
            self.session.release(e.key)

"""The trainer's blind exam: one at a time on the shared device, kept in the history.

The server, not the page, keeps the exam blind: while an exam runs, every client that
is not an authenticated instructor receives the case without its lumps (the server's
``case`` and ``init`` messages are redacted and ``get_case_toml`` is refused), and the
case cannot be changed by anyone. The exam records the loop to HDF5 from start to
finish; its scores are :func:`palpsim.exam.scoring.score_exam` of that recording, so
the feedback page and an offline check of the file agree by construction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from ..exam.cases import generate_case
from ..exam.history import History
from ..exam.scoring import Area, Marker, score_exam
from ..params import ParameterError
from ..recording import load_recording
from ..tissue import Tissue, dumps_tissue, load_tissue

MAX_MARKERS = 20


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
        """What every page may know of the exam (no truth)."""
        return {"active": True, "id": self.id, "trainee": self.trainee,
                "case": self.case_name, "elapsed_s": now_s - self.started_s,
                "n_markers": len(self.markers)}


class ExamDesk:
    """Starts, marks and finishes exams on a :class:`palpsim.ui.session.TrainerSession`.

    Parameters
    ----------
    session : the trainer session (its tissue, recorder and finger limit)
    history : the exam database
    cases_dir, recordings_dir : saved cases (assigned by name) and where exams record
    """

    def __init__(self, session, history: History, cases_dir: Path, recordings_dir: Path,
                 clock=time.time) -> None:
        self.session = session
        self.history = history
        self.cases_dir = Path(cases_dir)
        self.recordings_dir = Path(recordings_dir)
        self.exam: Exam | None = None
        self._clock = clock

    @property
    def active(self) -> bool:
        return self.exam is not None

    def status(self) -> dict:
        return self.exam.status(self._clock()) if self.exam else {"active": False}

    def _case(self, f: dict) -> tuple[str, str | None, Tissue]:
        if f.get("case"):
            p = self.cases_dir / f"{f['case']}.toml"
            if not p.is_file():
                raise ParameterError(f"start_exam: no case named {f['case']!r}")
            return f["case"], None, load_tissue(p)
        diff = f.get("difficulty") or "medium"
        seed = f.get("seed")
        seed = int(self._clock() * 1000) % (2**31 - 1) if seed is None else int(seed)
        name = f"generated-{diff}-{seed}"
        return name, diff, generate_case(seed, diff,
                                         stiffness_limit_n_per_m=self.session.guard.limit_n_per_m)

    def start(self, client: int, f: dict) -> dict:
        """Start an exam for ``f['trainee']`` (see :class:`palpsim.ui.protocol.StartExam`)."""
        if self.exam is not None:
            raise ParameterError(f"start_exam: an exam of {self.exam.trainee!r} is running; "
                                 "one exam at a time on this device")
        if self.session.recording_path is not None:
            raise ParameterError("start_exam: a recording is running; stop it first (the "
                                 "exam records the loop itself)")
        name, diff, tissue = self._case(f)
        s = self.session
        previous = s.tissue
        s.set_tissue(tissue)  # validated: guard, workspace, edge gap, start point
        s.set_finger(s.start_position_m[:2])
        eid = self.history.start_exam(f["trainee"], name, dumps_tissue(tissue), diff)
        rec = self.recordings_dir / f"exam-{eid}.h5"
        s.start_recording(rec)
        self.exam = Exam(eid, client, f["trainee"], name, diff, tissue, previous, rec,
                         self._clock())
        return self.exam.status(self._clock())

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

    def finish(self, client: int) -> dict:
        """End the exam: stop its recording, score it, keep it; the result with the truth."""
        e = self._mine(client, "finish_exam")
        path = self.session.stop_recording()
        rec = load_recording(path)
        scores = score_exam(rec.time_s, rec["encoder_position_m"], rec["reference_force_n"],
                            e.markers, e.tissue, Area(self.session.finger_limit_m))
        markers = [m.to_dict() for m in e.markers]
        self.history.finish_exam(e.id, markers, scores, str(path))
        self.exam = None
        return {"id": e.id, "trainee": e.trainee, "case": e.case_name,
                "difficulty": e.difficulty, "scores": scores, "markers": markers,
                "recording": path.name, "truth": e.tissue.to_dict()}

    def abandon(self) -> None:
        """Drop a running exam (the session stops): its recording is closed, no scores."""
        if self.exam is not None:
            self.session.stop_recording()
            self.exam = None

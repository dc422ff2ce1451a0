"""The exam history: trainees, exams, markers and scores in SQLite (the standard
library's ``sqlite3``), with a migration path.

The schema's version is SQLite's ``PRAGMA user_version``; :data:`MIGRATIONS` holds one
script per version step, applied in order, each in one transaction, when a database
is opened. A database written by a newer palpsim (a higher version) is refused, not
rewritten. Tables: ``trainees``, ``exams`` (case TOML, times, recording, scores as JSON,
difficulty), ``markers``, ``meta`` (docs/exam.md).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import sqlite3
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from ..params import ParameterError

MIGRATIONS: tuple[str, ...] = (
    # 1: trainees, exams (case, times, recording, scores), markers
    """
    CREATE TABLE trainees (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE,
        created_s REAL NOT NULL
    );
    CREATE TABLE exams (
        id INTEGER PRIMARY KEY,
        trainee_id INTEGER NOT NULL REFERENCES trainees(id),
        case_name TEXT NOT NULL,
        case_toml TEXT NOT NULL,
        started_s REAL NOT NULL,
        finished_s REAL,
        recording TEXT,
        scores_json TEXT
    );
    CREATE TABLE markers (
        id INTEGER PRIMARY KEY,
        exam_id INTEGER NOT NULL REFERENCES exams(id),
        x_m REAL NOT NULL,
        y_m REAL NOT NULL,
        radius_m REAL,
        hardness TEXT
    );
    CREATE INDEX exams_by_trainee ON exams(trainee_id, started_s);
    """,
    # 2: the difficulty of the case an exam used (NULL for hand-made cases)
    """
    ALTER TABLE exams ADD COLUMN difficulty TEXT;
    """,
    # 3: the database's own values (the secret generated exam cases were once drawn with)
    """
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
    """,
    # 4: exams the instructor assigns (a saved case, or a generated one with its secret
    # seed), the key the trainee's page opens it with; per exam its generated seed, how
    # it ended ("finished" or "abandoned: cause"), when its truth was shown to the
    # trainee, and whether the trainee had been shown this case's truth before
    """
    CREATE TABLE assignments (
        id INTEGER PRIMARY KEY,
        trainee_id INTEGER NOT NULL REFERENCES trainees(id),
        case_name TEXT,
        difficulty TEXT,
        seed INTEGER,
        key TEXT NOT NULL UNIQUE,
        created_s REAL NOT NULL,
        exam_id INTEGER REFERENCES exams(id)
    );
    ALTER TABLE exams ADD COLUMN seed INTEGER;
    ALTER TABLE exams ADD COLUMN outcome TEXT;
    ALTER TABLE exams ADD COLUMN revealed_s REAL;
    ALTER TABLE exams ADD COLUMN retake_after_reveal INTEGER NOT NULL DEFAULT 0;
    UPDATE exams SET revealed_s = finished_s, outcome = 'finished'
        WHERE scores_json IS NOT NULL AND finished_s IS NOT NULL;
    """,
)
SCHEMA_VERSION = len(MIGRATIONS)
CSV_COLUMNS = ("exam_id", "trainee", "case", "difficulty", "started_utc", "outcome",
               "retake_after_reveal", "duration_s", "detected", "missed", "false_positives",
               "localisation_error_mm", "diameter_error_mm", "coverage_fraction",
               "strip_adherence", "recording")


def _migrate(con: sqlite3.Connection) -> None:
    """Apply the missing steps, each in one write transaction that reads the version
    first (two processes opening an old database do not both apply a step)."""
    while True:
        con.execute("BEGIN IMMEDIATE")
        try:
            version = con.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                raise ParameterError(f"exam history: schema version {version} is newer than "
                                     f"this palpsim's ({SCHEMA_VERSION}); refusing to change it")
            if version == SCHEMA_VERSION:
                con.execute("COMMIT")
                return
            for stmt in MIGRATIONS[version].split(";"):
                if stmt.strip():
                    con.execute(stmt)
            con.execute(f"PRAGMA user_version = {version + 1}")
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise


def diameter_error_mm(scores: dict) -> float | None:
    """An exam's diameter error (mm); histories written before it kept the radius
    error as ``size_error_mm``, its double."""
    if "diameter_error_mm" in scores:
        return scores["diameter_error_mm"]
    old = scores.get("size_error_mm")
    return 2.0 * old if old is not None else None


class History:
    """One exam database. Each call opens its own connection (``sqlite3`` connections
    belong to one thread; the trainer's server calls from worker threads) and SQLite
    serialises the writers."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._db() as con:
            _migrate(con)

    @contextlib.contextmanager
    def _db(self) -> Iterator[sqlite3.Connection]:
        """A connection for one call (autocommit; a call that writes more than one row
        opens its own transaction), closed after it."""
        con = sqlite3.connect(self.path, timeout=10.0, isolation_level=None)
        try:
            con.execute("PRAGMA foreign_keys = ON")
            con.row_factory = sqlite3.Row
            yield con
        finally:
            con.close()

    @property
    def version(self) -> int:
        with self._db() as con:
            return int(con.execute("PRAGMA user_version").fetchone()[0])

    def trainee_id(self, name: str) -> int:
        """The id of trainee ``name`` (created on first use)."""
        if not isinstance(name, str) or not name.strip() or len(name) > 80:
            raise ParameterError(f"trainee: a name of 1-80 characters, got {name!r}")
        with self._db() as con:
            con.execute("INSERT OR IGNORE INTO trainees(name, created_s) VALUES (?, ?)",
                        (name.strip(), time.time()))
            return int(con.execute("SELECT id FROM trainees WHERE name = ?",
                                   (name.strip(),)).fetchone()[0])

    def start_exam(self, trainee: str, case_name: str, case_toml: str,
                   difficulty: str | None = None, started_s: float | None = None, *,
                   seed: int | None = None, assignment: str | None = None) -> int:
        """A new exam row (unfinished); flagged ``retake_after_reveal`` when the trainee
        was shown the truth of the same case (the same case file text) before; linked to
        its ``assignment`` key."""
        tid = self.trainee_id(trainee)
        with self._db() as con:
            con.execute("BEGIN IMMEDIATE")
            seen = con.execute("SELECT 1 FROM exams WHERE trainee_id = ? AND case_toml = ? "
                               "AND revealed_s IS NOT NULL LIMIT 1",
                               (tid, case_toml)).fetchone() is not None
            cur = con.execute(
                "INSERT INTO exams(trainee_id, case_name, case_toml, started_s, difficulty, "
                "seed, retake_after_reveal) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (tid, case_name, case_toml, time.time() if started_s is None else started_s,
                 difficulty, seed, int(seen)))
            eid = int(cur.lastrowid)
            if assignment is not None:  # once: a used assignment starts nothing
                used = con.execute("UPDATE assignments SET exam_id = ? WHERE key = ? AND "
                                   "exam_id IS NULL", (eid, assignment)).rowcount
                if used != 1:
                    con.execute("ROLLBACK")
                    raise ParameterError("start_exam: this exam link was used already")
            con.execute("COMMIT")
            return eid

    def abandon_exam(self, exam_id: int, cause: str, finished_s: float | None = None) -> None:
        """End an exam without scores: the history keeps it as "abandoned: cause"."""
        with self._db() as con:
            con.execute("UPDATE exams SET finished_s = ?, outcome = ? WHERE id = ?",
                        (time.time() if finished_s is None else finished_s,
                         f"abandoned: {cause}", exam_id))

    def mark_revealed(self, exam_id: int) -> None:
        """The exam's truth was shown to its trainee (a later exam on the same case by the
        same trainee is flagged a retake)."""
        with self._db() as con:
            con.execute("UPDATE exams SET revealed_s = ? WHERE id = ?", (time.time(), exam_id))

    # -- assigned exams ------------------------------------------------------------------
    def assign(self, trainee: str, case_name: str | None, difficulty: str | None,
               seed: int | None) -> str:
        """An exam for ``trainee``: a saved case (``case_name``) or a generated one
        (``difficulty`` and its secret ``seed``); returns the key its page opens it with."""
        import secrets

        tid = self.trainee_id(trainee)
        key = secrets.token_urlsafe(12)
        with self._db() as con:
            con.execute("INSERT INTO assignments(trainee_id, case_name, difficulty, seed, key, "
                        "created_s) VALUES (?, ?, ?, ?, ?, ?)",
                        (tid, case_name, difficulty, seed, key, time.time()))
        return key

    def assignment(self, key: str) -> dict[str, Any] | None:
        """The assignment of ``key`` (with ``trainee``, and ``outcome`` once its exam
        ended), or None."""
        with self._db() as con:
            r = con.execute("SELECT a.*, t.name AS trainee, e.outcome AS outcome, "
                            "e.revealed_s AS revealed_s FROM assignments a "
                            "JOIN trainees t ON t.id = a.trainee_id "
                            "LEFT JOIN exams e ON e.id = a.exam_id WHERE a.key = ?",
                            (key,)).fetchone()
        return dict(r) if r is not None else None

    def assignments(self) -> list[dict[str, Any]]:
        """Every assignment, oldest first (the instructor's list; keys included)."""
        with self._db() as con:
            return [dict(r) for r in con.execute(
                "SELECT a.*, t.name AS trainee, e.outcome AS outcome FROM assignments a "
                "JOIN trainees t ON t.id = a.trainee_id LEFT JOIN exams e ON e.id = a.exam_id "
                "ORDER BY a.id")]

    def finish_exam(self, exam_id: int, markers: Sequence[dict], scores: dict,
                    recording: str | None = None, finished_s: float | None = None) -> None:
        with self._db() as con:
            con.execute("BEGIN")
            con.execute("UPDATE exams SET finished_s = ?, scores_json = ?, recording = ?, "
                        "outcome = 'finished' WHERE id = ?",
                        (time.time() if finished_s is None else finished_s,
                         json.dumps(scores), recording, exam_id))
            con.executemany(
                "INSERT INTO markers(exam_id, x_m, y_m, radius_m, hardness) "
                "VALUES (?, ?, ?, ?, ?)",
                [(exam_id, m["x_m"], m["y_m"], m.get("radius_m"), m.get("hardness"))
                 for m in markers])
            con.execute("COMMIT")

    def exams(self, trainee: str | None = None) -> list[dict[str, Any]]:
        """Every finished exam (oldest first), optionally of one trainee."""
        q = ("SELECT e.*, t.name AS trainee FROM exams e JOIN trainees t ON t.id = "
             "e.trainee_id WHERE e.finished_s IS NOT NULL")
        args: tuple = ()
        if trainee is not None:
            q += " AND t.name = ?"
            args = (trainee,)
        with self._db() as con:
            rows = [dict(r) for r in con.execute(q + " ORDER BY e.started_s, e.id", args)]
            for r in rows:
                r["scores"] = json.loads(r.pop("scores_json") or "{}")
                r["markers"] = [dict(m) for m in con.execute(
                    "SELECT x_m, y_m, radius_m, hardness FROM markers WHERE exam_id = ? "
                    "ORDER BY id", (r["id"],))]
        return rows

    def exam(self, exam_id: int) -> dict[str, Any] | None:
        """One exam, finished or not (the instructor's view: its case, its seed)."""
        with self._db() as con:
            r = con.execute("SELECT e.*, t.name AS trainee FROM exams e JOIN trainees t ON "
                            "t.id = e.trainee_id WHERE e.id = ?", (exam_id,)).fetchone()
        if r is None:
            return None
        d = dict(r)
        d["scores"] = json.loads(d.pop("scores_json") or "{}")
        return d

    def delete_exam(self, exam_id: int) -> None:
        """Remove an exam that never started (a failed start) and its markers; its
        assignment may be started again."""
        with self._db() as con:
            con.execute("BEGIN")
            con.execute("UPDATE assignments SET exam_id = NULL WHERE exam_id = ?", (exam_id,))
            con.execute("DELETE FROM markers WHERE exam_id = ?", (exam_id,))
            con.execute("DELETE FROM exams WHERE id = ?", (exam_id,))
            con.execute("COMMIT")

    def trainees(self) -> list[str]:
        with self._db() as con:
            return [r[0] for r in con.execute("SELECT name FROM trainees ORDER BY name")]

    def to_csv(self, trainee: str | None = None) -> str:
        """The finished exams as CSV (:data:`CSV_COLUMNS`)."""
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(CSV_COLUMNS)
        for e in self.exams(trainee):
            s = e["scores"]
            started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(e["started_s"]))
            w.writerow([e["id"], e["trainee"], e["case_name"], e["difficulty"] or "",
                        started, e["outcome"] or "finished", e["retake_after_reveal"],
                        s.get("duration_s"), s.get("detected"),
                        s.get("missed"), s.get("false_positives"),
                        s.get("localisation_error_mm"), diameter_error_mm(s),
                        s.get("coverage_fraction"), s.get("strip_adherence"),
                        Path(e["recording"]).name if e["recording"] else ""])
        return buf.getvalue()

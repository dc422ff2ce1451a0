"""The instructor's page across trainees (``/instructor``): what its template shows, from
the exam history. Every number comes from the stored scores; an empty cell is a score
the exam does not have (no marker matched: no localisation error)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

__all__ = ["page_context", "progress_png"]


def _utc(t_s: float | None) -> str:
    return "" if t_s is None else time.strftime("%Y-%m-%d %H:%M", time.gmtime(t_s))


def _num(v: Any, scale: float = 1.0, digits: int = 1) -> str:
    return "" if v is None else f"{scale * float(v):.{digits}f}"


def _mean(values: list) -> float | None:
    vs = [float(v) for v in values if v is not None]
    return sum(vs) / len(vs) if vs else None


def _exam_row(e: dict) -> dict:
    s = e["scores"]
    return {"id": e["id"], "trainee": e["trainee"], "case": e["case_name"],
            "difficulty": e["difficulty"] or "saved case", "started": _utc(e["started_s"]),
            "duration": _num(s.get("duration_s")), "detected": s.get("detected", ""),
            "missed": s.get("missed", ""), "false_positives": s.get("false_positives", ""),
            "localisation_mm": _num(s.get("localisation_error_mm")),
            "coverage_pct": _num(s.get("coverage_fraction"), 100.0),
            "strip_pct": _num(s.get("strip_adherence"), 100.0),
            "outcome": e.get("outcome") or "finished",
            "retake": bool(e.get("retake_after_reveal")),
            "recording": Path(e["recording"]).name if e["recording"] else ""}


def _trainee_row(name: str, mine: list[dict], keep: dict) -> dict:
    sc = [e["scores"] for e in mine]
    return {"name": name, "n": len(mine), "query": urlencode({**keep, "trainee": name}),
            "found": sum(int(s.get("detected", 0)) for s in sc),
            "present": sum(int(s.get("n_lumps", 0)) for s in sc),
            "false_positives": sum(int(s.get("false_positives", 0)) for s in sc),
            "localisation_mm": _num(_mean([s.get("localisation_error_mm") for s in sc])),
            "coverage_pct": _num(_mean([s.get("coverage_fraction") for s in sc]), 100.0),
            "strip_pct": _num(_mean([s.get("strip_adherence") for s in sc]), 100.0),
            "last": _utc(max(e["started_s"] for e in mine))}


def page_context(exams: list[dict], trainee: str | None, keep: dict, db_name: str) -> dict:
    """The template's values: per-trainee summary rows, one row per exam, the query
    strings that keep the instructor's key (and token) on every link."""
    scored = [e for e in exams if e["scores"]]  # an abandoned exam has no scores
    names = sorted({e["trainee"] for e in scored})
    return {"trainee": trainee, "n_exams": len(exams), "db_name": db_name,
            "query": urlencode({**keep, **({"trainee": trainee} if trainee else {})}),
            "query_all": urlencode(keep),
            "summary": [_trainee_row(n, [e for e in scored if e["trainee"] == n], keep)
                        for n in names],
            "exams": [_exam_row(e) for e in exams]}


def progress_png(exams: list[dict]) -> bytes:
    """:func:`palpsim.exam.report.progress_figure` of ``exams`` as PNG bytes."""
    from ..exam.report import progress_figure

    with tempfile.TemporaryDirectory() as d:
        return progress_figure([e for e in exams if e["scores"]],
                               Path(d) / "progress.png").read_bytes()

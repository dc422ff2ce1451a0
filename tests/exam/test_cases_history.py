"""Generated cases are seeded and valid; the history keeps exams across reopenings and
migrates an old database."""

import sqlite3

import pytest

from palpsim.exam.cases import (
    EDGE_GAP_M,
    START_CLEARANCE_M,
    Workspace,
    generate_case,
    generate_set,
    validate_case,
)
from palpsim.exam.history import MIGRATIONS, SCHEMA_VERSION, History
from palpsim.params import ParameterError
from palpsim.tissue import Lump, Tissue, dumps_tissue
from palpsim.tissue.geometry import Sphere


def test_generated_cases_are_seeded_and_valid():
    ws = Workspace()
    for d in ("easy", "medium", "hard"):
        for seed in range(20):
            t = generate_case(seed, d)
            assert dumps_tissue(t) == dumps_tissue(generate_case(seed, d))
            validate_case(t, ws)
    sizes = [2e3 * lump.shape.radius_m for s in range(30)
             for lump in generate_case(s, "hard").lumps]
    assert sizes and min(sizes) >= 5.0 - 1e-6 and max(sizes) <= 12.0 + 1e-6
    assert list(generate_set("x", 3, 2, "easy")) == ["x-01", "x-02"]


def test_validation_refuses_edge_and_start_point_lumps():
    ws = Workspace()
    lim = ws.soft_limit_m - EDGE_GAP_M
    ok = Tissue(lumps=(Lump(Sphere((lim - 0.005, 0.0), 0.005), 1000.0),))
    validate_case(ok, ws)
    edge = Tissue(lumps=(Lump(Sphere((lim - 0.005 + 1e-4, 0.0), 0.005), 1000.0),))
    with pytest.raises(ParameterError, match="soft limit"):
        validate_case(edge, ws)
    sx, sy = ws.start_m
    start = Tissue(lumps=(Lump(Sphere((sx, sy + 0.004 + START_CLEARANCE_M / 2), 0.004),
                               1000.0),))
    with pytest.raises(ParameterError, match="start point"):
        validate_case(start, ws)


def test_history_survives_reopening_and_exports(tmp_path):
    db = tmp_path / "h.db"
    h = History(db)
    e = h.start_exam("ann", "c1", "[[lumps]]", difficulty="easy", started_s=10.0)
    h.finish_exam(e, [{"x_m": 0.001, "y_m": 0.002, "radius_m": 0.005, "hardness": "hard"}],
                  {"detected": 1, "missed": 0, "n_lumps": 1, "coverage_fraction": 0.5},
                  "rec.h5", finished_s=40.0)
    h.start_exam("bob", "c2", "")  # unfinished: not listed
    again = History(db)
    (x,) = again.exams()
    assert (x["trainee"], x["case_name"], x["difficulty"], x["recording"]) == \
        ("ann", "c1", "easy", "rec.h5")
    assert x["scores"]["detected"] == 1 and x["markers"][0]["hardness"] == "hard"
    assert again.trainees() == ["ann", "bob"]
    lines = again.to_csv().splitlines()
    assert len(lines) == 2 and lines[1].startswith("1,ann,c1,easy,1970-01-01T00:00:10Z,finished,0,")


def test_an_old_database_is_migrated_and_a_newer_one_refused(tmp_path):
    db = tmp_path / "old.db"
    con = sqlite3.connect(db)
    con.executescript(MIGRATIONS[0] + "PRAGMA user_version = 1;")
    con.execute("INSERT INTO trainees(name, created_s) VALUES ('ann', 0)")
    con.execute("INSERT INTO exams(trainee_id, case_name, case_toml, started_s, finished_s, "
                "scores_json) VALUES (1, 'c', '', 0, 1, '{}')")
    con.commit()
    con.close()
    h = History(db)
    assert h.version == SCHEMA_VERSION
    assert h.exams()[0]["difficulty"] is None  # the column added by migration 2
    con = sqlite3.connect(db)
    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    con.commit()
    con.close()
    with pytest.raises(ParameterError, match="newer"):
        History(db)


def test_the_progress_plot_of_one_exam_has_whole_exam_ticks(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from palpsim.exam.report import progress_figure

    drawn = []
    real = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: (drawn.append(self),
                                                                  real(self, *a, **k)))
    progress_figure([{"trainee": "a", "scores": {"detected": 1, "n_lumps": 1,
                                                 "coverage_fraction": 0.5}}],
                    tmp_path / "p.png")
    for ax in drawn[0].axes:
        assert list(ax.get_xticks()) == [1] and ax.get_xlim() == (0.5, 1.5)

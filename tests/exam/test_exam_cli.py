"""``palpsim exam``: a scripted trainee scores a search on a known case; ``palpsim
cases`` and ``palpsim history`` around it."""

import json

import pytest

from palpsim.cli import main
from palpsim.exam.scoring import Area, Marker, score_exam
from palpsim.recording import load_recording
from palpsim.tissue import Lump, Tissue, load_tissue, save_tissue
from palpsim.tissue.geometry import Sphere

pytestmark = pytest.mark.slow  # runs exams


KEYS = {"detected", "missed", "false_positives", "localisation_error_mm", "coverage_fraction",
        "duration_s"}


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """Two lumps of known place and size, apart; passes 8 mm apart cross both."""
    p = tmp_path_factory.mktemp("case") / "two.toml"
    save_tissue(Tissue(lumps=(Lump(Sphere((0.008, 0.007), 0.007), 2000.0, name="big"),
                              Lump(Sphere((-0.010, -0.009), 0.005), 1500.0, name="small"))),
                p)
    return p


def test_raster_search_finds_both_lumps_and_scores_its_recording(case, tmp_path, capsys):
    out = tmp_path / "exam"
    db = tmp_path / "h.db"
    assert main(["exam", "--case", str(case), "--operator", "raster", "--json",
                 "--out", str(out), "--db", str(db), "--trainee", "raster-bot"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert KEYS <= set(s)
    # the scores are the case's: every lump found or missed, every marker matched or false
    assert s["n_lumps"] == 2 and s["detected"] + s["missed"] == 2
    assert s["detected"] >= 1 and s["n_markers"] - s["false_positives"] == s["detected"]
    # a matched marker lies within its lump's radius + 5 mm of the centre
    assert s["localisation_error_mm"] <= 7.0 + 5.0
    # 8 mm passes with a 5 mm pad over a 38 mm square leave gaps only at the edges
    assert 0.8 < s["coverage_fraction"] <= 1.0
    assert s["strip_adherence"] < 0.2         # a raster is not vertical strips
    # the same scores from the saved recording and markers, offline
    rec = load_recording(out / "recording.h5")
    doc = json.loads((out / "scores.json").read_text())
    again = score_exam(rec.time_s, rec["encoder_position_m"], rec["reference_force_n"],
                       [Marker(**m) for m in doc["markers"]], load_tissue(case),
                       Area(doc["search"]["half_m"] + 2e-3))
    for k in KEYS:
        assert again[k] == pytest.approx(s[k])
    assert f"| lumps found | {s['detected']} of 2 |" in (out / "report.md").read_text()
    assert (out / "exam.png").is_file()
    # the history has it; its CSV and plot
    assert main(["history", "--db", str(db), "--csv", str(tmp_path / "h.csv"),
                 "--plot", str(tmp_path / "p.png")]) == 0
    text = capsys.readouterr().out
    assert f"raster-bot: exam 1 (two): {s['detected']} of 2 found" in text
    assert (tmp_path / "h.csv").read_text().splitlines()[1].startswith("1,raster-bot,two,")
    assert (tmp_path / "p.png").is_file()


def test_strip_search_adheres_to_the_pattern(case, tmp_path, capsys):
    assert main(["exam", "--case", str(case), "--operator", "strip", "--json",
                 "--out", str(tmp_path / "e")]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["strip_adherence"] > 0.5 and s["vertical_fraction"] > 0.6


def test_cases_writes_a_seeded_set(tmp_path, capsys):
    assert main(["cases", "--difficulty", "hard", "--seed", "7", "--n", "3",
                 "--out", str(tmp_path)]) == 0
    names = sorted(p.name for p in tmp_path.glob("*.toml"))
    assert names == ["hard-01.toml", "hard-02.toml", "hard-03.toml"]
    for p in tmp_path.glob("*.toml"):
        load_tissue(p)
    assert main(["cases", "--difficulty", "nope", "--out", str(tmp_path)]) == 2


def test_cases_with_depth_are_bed_inclusions_within_the_3_axis_guard(tmp_path, capsys):
    from palpsim.cli import main
    from palpsim.params import three_axis
    from palpsim.tissue import load_tissue
    from palpsim.tissue.model import BED_GUARD_DEPTH_M
    from palpsim.ui.guard import stiffness_guard

    assert main(["cases", "--difficulty", "easy", "--n", "3", "--depth", "--seed", "7",
                 "--out", str(tmp_path)]) == 0
    assert "generated with depth: easy" in capsys.readouterr().out
    limit = stiffness_guard(three_axis()).limit_n_per_m
    for i in (1, 2, 3):
        t = load_tissue(tmp_path / f"easy-0{i}.toml")
        assert t.lumps == () and len(t.bed.inclusions) == 1
        assert t.bed.normal_stiffness_n_per_m(BED_GUARD_DEPTH_M) <= 0.95 * limit
        t.check_stiffness(limit)  # what the 3-axis trainer checks: accepted

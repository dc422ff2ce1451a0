"""``palpsim reproduce --quick`` renders a complete report."""

import json
import re

import pytest

from palpsim.cli import main
from palpsim.experiments.registry import EXPERIMENTS

pytestmark = pytest.mark.slow  # runs palpsim reproduce


KEYS = {"experiment", "setting", "axis", "metric", "value", "unit", "paper_value", "verdict"}


@pytest.fixture(scope="module")
def study_cache(tmp_path_factory):
    """The study cache of this module's reproduce runs (empty at first)."""
    return tmp_path_factory.mktemp("studies")


@pytest.fixture(scope="module")
def report(tmp_path_factory, study_cache):
    """A quick reproduce on the study engine's two local workers, from an empty cache."""
    out = tmp_path_factory.mktemp("rep")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PALPSIM_STUDY_CACHE", str(study_cache))
        assert main(["reproduce", "--out", str(out), "--quick", "--workers", "2"]) == 0
    return out


def test_files_and_figures(report):
    html = (report / "index.html").read_text()
    md = (report / "report.md").read_text()
    pngs = sorted(p.name for p in (report / "figures").glob("*.png"))
    assert len(pngs) >= len(EXPERIMENTS)
    refs = set(re.findall(r"figures/([\w.-]+\.png)", html))
    assert refs == set(pngs)
    assert set(re.findall(r"figures/([\w.-]+\.png)", md)) == set(pngs)
    assert (report / "config.toml").read_text().strip()
    for name in EXPERIMENTS:
        assert f"id='{name}'" in html and f"## {name}" in md


def test_metrics_json_schema(report):
    doc = json.loads((report / "metrics.json").read_text())
    assert doc["palpsim_version"]
    rows = doc["rows"]
    assert {r["experiment"] for r in rows} == set(EXPERIMENTS)
    for r in rows:
        assert KEYS <= set(r)
        assert r["verdict"] in ("agrees", "differs", "n/a")
        assert r["axis"] in ("x", "y", "x-y")
    settings = {(r["experiment"], r["setting"]) for r in rows}
    for s in ("1 N", "5 N"):
        assert ("force_step", s) in settings
    for s in ("Tq=5 ms", "Tq=7 ms", "Tq=10 ms"):
        assert ("disturbance", s) in settings
    stab = {r["setting"]: r["paper_value"] for r in rows
            if r["experiment"] == "stiffness" and r["metric"] == "stable"}
    assert stab == {"K=1 N/mm": True, "K=2 N/mm": True, "K=3 N/mm": False}


def test_only_one_and_unknown_name(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--quick", "--only", "force_sine"]) == 0
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert {r["experiment"] for r in doc["rows"]} == {"force_sine"}
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--only", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "lump_trace" in err and "Traceback" not in err


def test_a_second_run_into_the_same_folder_is_refused(tmp_path, capsys):
    """Two reproduce runs into one folder would mix their files: the second one is refused
    at once while the first holds the folder."""
    from palpsim.cli._common import exclusive

    with exclusive(tmp_path, "--out"):
        assert main(["reproduce", "--out", str(tmp_path), "--quick", "--only",
                     "force_step"]) == 2
    err = capsys.readouterr().err
    assert "another palpsim run is writing" in err and "Traceback" not in err
    assert not (tmp_path / "metrics.json").exists()


def test_beyond_the_paper_is_linked_apart_from_the_papers_rows(report):
    """The rendering comparison is a section of its own with a link to its report; its
    rows are not among the paper's (metrics.json rows)."""
    md = (report / "report.md").read_text()
    html = (report / "index.html").read_text()
    head = "## Beyond the paper: lump-rendering methods (not the paper's results)"
    assert head in md and md.index(head) > max(md.index(f"## {n}") for n in EXPERIMENTS)
    assert "(rendering/report.md)" in md and "href='rendering/report.md'" in html
    sub = (report / "rendering" / "report.md").read_text()
    assert "palpsim issue 15 (beyond the paper; not a paper value)" in sub
    for png in re.findall(r"\((figures/[\w.-]+\.png)\)", sub):
        assert (report / "rendering" / png).is_file()
    doc = json.loads((report / "metrics.json").read_text())
    assert doc["beyond_the_paper"] == {"rendering": "rendering/report.md",
                                       "depth": "depth/report.md",
                                       "breast_model": "breast_model/report.md",
                                       "from_cache": []}
    assert {r["experiment"] for r in doc["rows"]} == set(EXPERIMENTS)
    rdoc = json.loads((report / "rendering" / "rendering.json").read_text())
    # every number of the section's table comes from the comparison's rows
    for r in rdoc["rows"]:
        k = r["max_stable_stiffness_n_per_mm"]
        cell = (">= " if r["max_stable_is_lower_bound"] else "") + f"{k:.3g}" + (
            "" if r["felt_ceiling_n_per_mm"] is None else
            f" (felt at most {r['felt_ceiling_n_per_mm']:.3g})")
        assert f"| {r['method']} | {r['control_period_s'] * 1e3:g} ms | {cell} |" in md


def test_the_progress_covers_the_parts_beyond_the_paper(tmp_path, monkeypatch):
    """The paper's experiments come first and their report is written before the parts
    beyond the paper start; the bar does not reach 100 % before those have run."""
    from palpsim.experiments import registry
    from palpsim.report import reproduce as reproduce_module
    from palpsim.report.reproduce import reproduce

    monkeypatch.setattr(registry, "EXPERIMENTS",
                        {"force_sine": registry.EXPERIMENTS["force_sine"]})
    seen, began = [], {}
    real = {n: getattr(reproduce_module, f) for n, f in
            (("rendering", "_rendering_study"), ("depth", "_depth_study"))}

    def watched(name):
        def run(cfg, quick, progress, executor):
            began[name] = (seen[-1], (tmp_path / "metrics.json").is_file())
            return real[name](cfg, quick, progress, executor)
        return run

    def breast_study(cfg, quick, progress, executor):  # its own study needs every experiment
        began["breast_model"] = (seen[-1], (tmp_path / "metrics.json").is_file())
        progress(0.5)
        return json.loads(BREAST_DOC)

    monkeypatch.setattr(reproduce_module, "_rendering_study", watched("rendering"))
    monkeypatch.setattr(reproduce_module, "_depth_study", watched("depth"))
    monkeypatch.setattr(reproduce_module, "_breast_study", breast_study)
    monkeypatch.setattr(reproduce_module, "_write_study", lambda *a: None)
    monkeypatch.setattr(reproduce_module, "_keep", lambda *a: None)  # no stand-in is cached
    reproduce(tmp_path, quick=True, progress=seen.append, workers=1, use_cache=False)
    # one experiment done of the paper's two thirds of the bar, its report written
    assert began["rendering"] == (pytest.approx(2 / 3), True)
    assert began["depth"] == (pytest.approx(2 / 3 + 1 / 9), True)
    assert began["breast_model"] == (pytest.approx(2 / 3 + 2 / 9), True)
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)
    assert any(8 / 9 < f < 1.0 for f in seen)


BREAST_DOC = json.dumps({
    "mode": "quick", "silicone": {"youngs_modulus_pa": 60e3, "thickness_m": 0.02},
    "rows": [], "changed": [], "free_key": "k", "rigid_free_value": 1.0,
    "refit": {"free_values": {"k": 1.0}, "fit_holds": 0, "n_fit": 0, "predict_holds": 0,
              "n_predict": 0, "failing": []}, "grid": [], "grid_all_hold": []})


def test_paper_only_writes_the_paper_and_nothing_beyond(tmp_path, monkeypatch):
    """``--paper-only``: the paper's report and no part beyond it (none is run)."""
    from palpsim.experiments import registry
    from palpsim.report import reproduce as reproduce_module

    monkeypatch.setattr(registry, "EXPERIMENTS",
                        {"force_step": registry.EXPERIMENTS["force_step"]})

    def refuse(*a, **kw):
        raise AssertionError("a part beyond the paper ran under --paper-only")

    monkeypatch.setattr(reproduce_module, "run_studies", refuse)
    assert main(["reproduce", "--out", str(tmp_path), "--quick", "--paper-only"]) == 0
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["beyond_the_paper"] is None and {r["experiment"] for r in doc["rows"]} == \
        {"force_step"}
    assert "Beyond the paper" not in (tmp_path / "report.md").read_text()


def test_a_second_run_reuses_the_studies_and_writes_the_same_report(report, study_cache,
                                                                     tmp_path, capsys,
                                                                     monkeypatch):
    """The parts beyond the paper are cached by content (configuration, mode, code): a
    second run reuses all three, says so, and writes the same study reports."""
    monkeypatch.setenv("PALPSIM_STUDY_CACHE", str(study_cache))
    capsys.readouterr()
    assert main(["reproduce", "--out", str(tmp_path), "--quick"]) == 0
    out = capsys.readouterr().out
    assert "reused from the cache: rendering, depth, breast_model" in out
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["beyond_the_paper"]["from_cache"] == ["rendering", "depth", "breast_model"]
    for sub in ("rendering/report.md", "depth/report.md", "breast_model/report.md"):
        assert (tmp_path / sub).read_text() == (report / sub).read_text()
    first = json.loads((report / "metrics.json").read_text())
    assert first["beyond_the_paper"]["from_cache"] == []  # the fixture's run computed them
    assert [r["value"] for r in doc["rows"]] == [r["value"] for r in first["rows"]]


def test_the_z_axis_section_comes_from_the_depth_press(report):
    """The depth press is a section of its own after the rendering one, linked to its
    report; its rows' numbers are the depth press' own."""
    md = (report / "report.md").read_text()
    head = "## Beyond the paper: the z axis, pressing into tissue with depth"
    assert head in md and md.index(head) > md.index("## Beyond the paper: lump-rendering")
    assert "(depth/report.md)" in md and "href='depth/report.md'" in \
        (report / "index.html").read_text()
    ddoc = json.loads((report / "depth" / "depth.json").read_text())
    assert [r["level"] for r in ddoc["rows"]] == ["light", "medium", "deep"]
    for r in ddoc["rows"]:
        assert (f"| {r['level']} | {r['indentation_mm']:.1f} | "
                f"{100 * r['stiffness_contrast']:+.0f} | {100 * r['law_stiffness_contrast']:+.0f}"
                f" | {'yes' if r['perceptible'] else 'no'} |") in md
    assert (report / "depth" / "depth_press.png").is_file()


def test_the_breast_model_section_comes_from_the_study(report):
    """The breast model in series is the last section beyond the paper, linked to its
    report; its sentences carry the study's own counts and names."""
    md = (report / "report.md").read_text()
    head = "## Beyond the paper: the silicone breast model in series"
    assert head in md and md.index(head) > md.index("## Beyond the paper: the z axis")
    assert "(breast_model/report.md)" in md and "href='breast_model/report.md'" in \
        (report / "index.html").read_text()
    bdoc = json.loads((report / "breast_model" / "breast_model.json").read_text())
    assert f"- Same calibration: {len(bdoc['changed'])} of {len(bdoc['rows'])} verdicts" in md
    for r in bdoc["changed"]:
        assert f"{r['experiment']} {r['setting']} {r['axis']} {r['metric']}: " \
               f"{r['rigid_verdict']} to {r['silicone_verdict']}" in md
    f = bdoc["refit"]
    assert (f"fit {f['fit_holds']}/{f['n_fit']}, predictions "
            f"{f['predict_holds']}/{f['n_predict']}") in md
    assert f"at {len(bdoc['grid_all_hold'])} of {len(bdoc['grid'])} assumed silicones" in md
    assert (report / "breast_model" / "breast_model.png").is_file()

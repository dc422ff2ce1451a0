"""``palpsim breast-model``: the study's printout, JSON and report say what it computed."""

import json

import pytest

from palpsim.cli import main

pytestmark = pytest.mark.slow  # runs the breast-model study


def test_breast_model_quick_prints_and_writes_the_computed_study(tmp_path, capsys,
                                                                 monkeypatch):
    out = tmp_path / "bm"
    assert main(["breast-model", "--quick", "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    full = json.loads((out / "breast_model.json").read_text())
    assert doc["changed"] == full["changed"] and doc["refit"] == full["refit"]
    # a changed verdict is one the rows show as changed, and only those
    assert [r for r in full["rows"] if r["rigid_verdict"] != r["silicone_verdict"]] == \
        full["changed"]
    r = doc["refit"]
    assert r["n_fit"] == 4 and r["fit_holds"] == sum(x["holds"] for x in r["fit"])
    assert r["failing"] == [x["id"] for x in r["fit"] + r["predict"] if not x["holds"]]
    # the refit moved the free value (the silicone is in the fitted loop)
    assert r["free_values"][doc["free_key"]] != doc["rigid_free_value"]
    md = (out / "report.md").read_text()
    assert (f"Fit: {r['fit_holds']} of {r['n_fit']} targets hold. Predicted (not fitted): "
            f"{r['predict_holds']} of {r['n_predict']} hold") in md
    n = len(full["changed"])
    assert f"the silicone changes {n} verdict" in md if n else "changes no verdict" in md
    assert (out / "breast_model.png").is_file()
    # the plain printout carries the same counts (the same study, not run again)
    from palpsim.calibration import breast_model

    monkeypatch.setattr(breast_model, "study", lambda *a, **k: full)
    assert main(["breast-model", "--quick", "--out", str(tmp_path / "b2")]) == 0
    text = capsys.readouterr().out
    assert f"changes {n} of {len(full['rows'])} verdicts" in text
    assert f"fit {r['fit_holds']}/{r['n_fit']}, predictions {r['predict_holds']}/" \
           f"{r['n_predict']}" in text

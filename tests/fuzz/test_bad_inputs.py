"""The probe of issue 13 as a suite: a generated corpus of bad configurations, cases and
scenarios, run through every command that reads them.

Expected of every case: exit code 2, one line on stderr naming the key, no traceback,
nothing written. The commands run in-process (``palpsim.cli.main``), so the corpus of
several thousand cases takes seconds; each command reads its input before any work.
"""

from __future__ import annotations

import dataclasses
import random
from pathlib import Path

import pytest
import tomli_w

from palpsim.cli import main
from palpsim.params import preset
from palpsim.params._base import Params
from palpsim.tissue import paper_collapse

pytestmark = pytest.mark.slow  # runs every command on bad input


BAD_VALUES = [1e308, -1e308, float("nan"), float("inf"), "x" * 200, [1.0], {"a": 1}, True]
CONFIG_COMMANDS = [
    ["simulate", "--out", "{out}", "--duration", "0.1"],
    ["analyze", "--quick"],
    ["reproduce", "--out", "{out}", "--quick", "--only", "force_step"],
    ["bench"],
    ["rt-check", "--duration", "0.1"],
    ["run", "--duration", "0.1"],
    ["virtual-rig", "--duration", "0.1"],
    ["identify", "--make-test-recording", "{out}/t.h5"],
    ["serve", "--port", "1"],
]


def _config_corpus():
    cfg = preset().to_dict()
    out = []
    for section, table in cfg.items():
        if not isinstance(table, dict):
            continue
        for key in table:
            for v in BAD_VALUES:
                out.append((f"{section}.{key}", section, key, v))
    out += [("mechanics.no_such_key", "mechanics", "no_such_key", 1.0),
            ("no_such_section", "no_such_section", None, 1.0)]
    return out


CONFIGS = _config_corpus()


def _write_config(path: Path, section, key, value) -> bool:
    d = preset().to_dict()
    if key is None:
        d[section] = value
    else:
        d[section][key] = value
    try:
        path.write_text(tomli_w.dumps(d))
    except (TypeError, ValueError):
        return False
    return True


def _expect_refusal(capsys, argv, needle, out: Path):
    rc = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2, (argv, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert needle in err, (needle, err)
    assert len(err) < 400, err  # never a value echoed whole
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())


def test_every_bad_configuration_is_refused_by_simulate(tmp_path, capsys):
    """All fields x all bad values through the cheapest command."""
    f, out = tmp_path / "c.toml", tmp_path / "out"
    tried = 0
    for _name, section, key, v in CONFIGS:
        if not _write_config(f, section, key, v):
            continue
        tried += 1
        _expect_refusal(capsys, ["simulate", "--config", str(f), "--out", str(out),
                                 "--duration", "0.1"], key or section, out)
    assert tried > 400  # ~60 fields x 8 values (TOML cannot hold some of them)


@pytest.mark.parametrize("command", CONFIG_COMMANDS, ids=lambda c: c[0])
def test_every_command_refuses_bad_configurations_before_any_work(command, tmp_path, capsys):
    """A seeded sample of the corpus through each command that reads --config."""
    rng = random.Random(13)
    f, out = tmp_path / "c.toml", tmp_path / "out"
    for _name, section, key, v in rng.sample(CONFIGS, 40):
        if not _write_config(f, section, key, v):
            continue
        argv = [a.replace("{out}", str(out)) for a in command] + ["--config", str(f)]
        _expect_refusal(capsys, argv, key or section, out)


def _case_corpus():
    base = paper_collapse().to_dict()
    lump = base["lumps"][0]
    out = []
    for key in list(lump) + ["no_such_key"]:
        for v in BAD_VALUES + [-1.0, 0.0, [1e-200, 0.0]]:
            if key == "name" and isinstance(v, str):
                continue  # a long name is allowed up to 64 characters; tested elsewhere
            out.append((f"lumps[0].{key}", key, v))
    for key in ("axis", "half_angle_rad", "normal_stiffness_n_per_m", "kt"):
        for v in BAD_VALUES + [-1.0, 0.0]:
            out.append((f"lumps[0].soft_regions[0].{key}", key, v))
    return out


CASES = _case_corpus()


def _bad_case(key, v, where) -> dict:
    d = paper_collapse().to_dict()
    target = d["lumps"][0] if where.count(".") == 1 else d["lumps"][0]["soft_regions"][0]
    target[key] = v
    return d


def _held(d) -> bool:
    """Whether the case is still valid after the change (then it is not a bad case)."""
    from palpsim.params import ParameterError
    from palpsim.tissue import Tissue

    try:
        Tissue.from_dict(d)
    except ParameterError:
        return False
    return True


def test_every_bad_case_is_refused_by_serve_and_in_a_scenario(tmp_path, capsys):
    f, sc, out = tmp_path / "case.toml", tmp_path / "s.toml", tmp_path / "out"
    tried = 0
    for where, key, v in CASES:
        d = _bad_case(key, v, where)
        if _held(d):
            continue  # e.g. a zero Kt is a valid case
        try:
            f.write_text(tomli_w.dumps(d))
            sc.write_text(tomli_w.dumps({"duration_s": 0.1, "tissue": d}))
        except (TypeError, ValueError):
            continue
        tried += 1
        _expect_refusal(capsys, ["serve", "--case", str(f), "--port", "1",
                                 "--record-dir", str(out)], key, out)
        _expect_refusal(capsys, ["simulate", "--scenario", str(sc), "--out", str(out)],
                        key, out)
    assert tried > 60


SCENARIO_BAD = [
    ({"operator": {"kind": "hold", "position_m": [float("nan"), 0.0]}}, "position_m"),
    ({"operator": {"kind": "sinusoid", "frequency_hz": float("inf")}}, "frequency_hz"),
    ({"operator": {"kind": "trace_circle", "center_m": [0.0, 0.0], "radius_m": -0.01,
                   "period_s": 1.0}}, "radius_m"),
    ({"operator": {"kind": "trace_circle", "center_m": [0.0, 0.0], "radius_m": 0.01,
                   "period_s": 0.0}}, "period_s"),
    ({"operator": {"kind": [1]}}, "operator"),
    ({"operator": {"kind": "push_into", "axis": 7, "start_m": 0.0, "depth_m": 0.01,
                   "duration_s": 1.0}}, "axis"),
    ({"reference": {"kind": "sine", "amplitude_n": 1e308}}, "amplitude_n"),
    ({"reference": {"axes": ["x"]}}, "reference.axes"),
    ({"duration_s": 1e9}, "duration_s"),
    ({"duration_s": 0.0}, "duration_s"),
    ({"colour": "red"}, "colour"),
]


@pytest.mark.parametrize("doc, key", SCENARIO_BAD)
def test_bad_scenarios_are_refused(doc, key, tmp_path, capsys):
    sc, out = tmp_path / "s.toml", tmp_path / "out"
    sc.write_text(tomli_w.dumps(doc))
    _expect_refusal(capsys, ["simulate", "--scenario", str(sc), "--out", str(out)], key, out)


def test_corpus_covers_every_configuration_field():
    """Every field of every section of a configuration is in the corpus."""
    cfg = preset()
    fields = {f"{s.name}.{f.name}" for s in dataclasses.fields(cfg)
              if isinstance(getattr(cfg, s.name), Params)
              for f in dataclasses.fields(getattr(cfg, s.name))}
    assert fields <= {name for name, *_ in CONFIGS}
    assert len(CASES) >= 80 and len(SCENARIO_BAD) >= 10

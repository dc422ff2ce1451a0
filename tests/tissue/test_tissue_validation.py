"""Validation messages, the stability guard, presets and the TOML round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpsim.params import ParameterError
from palpsim.tissue import (
    Capsule,
    HalfSpace,
    Lump,
    SoftRegion,
    Sphere,
    Tissue,
    dumps_tissue,
    load_tissue,
    paper_collapse,
    paper_lump,
    save_tissue,
    wall,
)


@pytest.mark.parametrize("make, match", [
    (lambda: Lump(Sphere((0, 0), 0.01), -1.0, 0.0), r"^normal_stiffness_n_per_m: must be >= 0"),
    (lambda: Lump(Sphere((0, 0), 0.01), math.nan, 0.0), r"^normal_stiffness_n_per_m: must be fin"),
    (lambda: Lump(Sphere((0, 0), 0.01), 1.0, math.inf), r"^tangential_stiffness_n_per_m: must be"),
    (lambda: Sphere((0, 0), 0.0), r"^radius_m: must be > 0"),
    (lambda: Sphere((0, 0), -0.01), r"^radius_m: must be > 0"),
    (lambda: Sphere((math.nan, 0), 0.01), r"^center_m\[0\]: must be finite"),
    (lambda: Sphere((0, 0, 0, 0), 0.01), r"^center_m: expected 2 or 3 components"),
    (lambda: HalfSpace((0, 0), (0, 0)), r"^normal: must not be the zero vector"),
    (lambda: Capsule((0, 0), (0, 0), 0.01), r"^end_m: must differ"),
    (lambda: SoftRegion((0, 1), 0.0, 100.0), r"^half_angle_rad: must be in \(0, pi\]"),
    (lambda: SoftRegion((0, 1), 4.0, 100.0), r"^half_angle_rad: must be in \(0, pi\]"),
    (lambda: SoftRegion((0, 1), math.nan, 100.0), r"^half_angle_rad: must be finite"),
    (lambda: SoftRegion((0, 0), 0.5, 100.0), r"^axis: must not be the zero vector"),
    (lambda: SoftRegion((0, 1), 0.5, -5.0), r"^normal_stiffness_n_per_m: must be >= 0"),
    (lambda: Lump(Sphere((0, 0), 0.01), "2000", 0.0), r"expected a number"),
])
def test_construction_errors_are_one_line(make, match):
    with pytest.raises(ParameterError, match=match) as e:
        make()
    assert "\n" not in str(e.value)


def test_overlap_is_an_error_unless_allowed():
    a = Lump(Sphere((0.0, 0.0), 0.01), 2000.0)
    b = Lump(Sphere((0.015, 0.0), 0.01), 2000.0, name="second")
    with pytest.raises(ParameterError, match=r"^lumps\[1\] \('second'\): overlaps lumps\[0\]"):
        Tissue((a, b))
    Tissue((a, b), allow_overlap=True)
    Tissue((a, Lump(Sphere((0.02, 0.0), 0.01), 2000.0)))  # touching is not overlap
    cap = Lump(Capsule((0.012, -0.01), (0.012, 0.01), 0.003), 1000.0)
    with pytest.raises(ParameterError, match="overlaps"):
        Tissue((a, cap))
    wall_lump = Lump(HalfSpace((0.009, 0.0), (-1.0, 0.0)), 1000.0)
    with pytest.raises(ParameterError, match="overlaps"):
        Tissue((a, wall_lump))
    Tissue((a, Lump(HalfSpace((0.011, 0.0), (-1.0, 0.0)), 1000.0)))


def test_workspace():
    paper_lump().validate_workspace()
    paper_collapse().validate_workspace(0.025)
    wall(0.01).validate_workspace()
    Tissue((Lump(Sphere((0.03, 0.0), 0.01), 2000.0),)).validate_workspace()  # partly inside
    far = Tissue((Lump(Sphere((0.04, 0.0), 0.01), 2000.0, name="far"),))
    with pytest.raises(ParameterError, match=r"^lumps\[0\] \('far'\): .* outside the workspace"):
        far.validate_workspace(0.025)
    above = Tissue((Lump(Sphere((0.0, 0.0, 0.02), 0.01), 2000.0),))
    with pytest.raises(ParameterError, match="outside the workspace"):
        above.validate_workspace(0.025, n_axes=2)  # does not reach the plane z = 0
    above.validate_workspace(0.025, n_axes=3)
    with pytest.raises(ParameterError, match="outside the workspace"):
        wall(0.03).validate_workspace()
    stick = Tissue((Lump(Capsule((0.03, 0.03), (0.05, 0.05), 0.001), 100.0),))
    with pytest.raises(ParameterError, match="outside the workspace"):
        stick.validate_workspace()


def test_stability_guard_names_lump_and_value():
    t = paper_collapse()
    assert t.check_stiffness(2500.0) == []
    with pytest.raises(ParameterError, match=r"^lumps\[0\] \('paper collapse'\)\."
                       r"normal_stiffness_n_per_m: 2000 N/m exceeds the stability limit "
                       r"1500 N/m"):
        t.check_stiffness(1500.0)
    soft = Tissue((Lump(Sphere((0, 0), 0.01), 100.0, 0.0, (SoftRegion((1, 0), 0.3, 4000.0),)),))
    with pytest.raises(ParameterError, match=r"soft_regions\[0\]\.normal_stiffness_n_per_m: 4000"):
        soft.check_stiffness(3000.0)
    problems = soft.check_stiffness(3000.0, override=True)
    assert len(problems) == 1 and "4000" in problems[0]
    kt = Tissue((Lump(Sphere((0, 0), 0.01), 100.0, 5000.0),))
    with pytest.raises(ParameterError, match="tangential_stiffness_n_per_m: 5000"):
        kt.check_stiffness(3000.0)


def _cases():
    return [
        Tissue(),
        paper_lump(),
        paper_collapse(),
        wall(0.012, 1, 2000.0),
        Tissue((Lump(Sphere((-0.015, 0.012), 0.010), 2000.0, 0.0,
                     (SoftRegion((0.0, 1.0), 0.6, 1000.0),)),
                Lump(Capsule((0.01, -0.01, 0.0), (0.015, 0.0, 0.001), 0.002), 1500.0, 10.0,
                     name="duct")),
               description="two lumps"),
        Tissue((Lump(Sphere((0.0, 0.0), 0.01), 1.0), Lump(Sphere((0.005, 0.0), 0.01), 2.0)),
               allow_overlap=True),
    ]


@pytest.mark.parametrize("tissue", _cases())
def test_toml_round_trip(tissue, tmp_path):
    assert Tissue.from_dict(tissue.to_dict()) == tissue
    path = tmp_path / "case.toml"
    save_tissue(tissue, path)
    back = load_tissue(path)
    assert back == tissue
    for p in [(0.001, 0.002), (-0.012, 0.015), (0.013, 0.0, 0.0005)]:
        np.testing.assert_array_equal(back.force_n(p), tissue.force_n(p))


def test_toml_example_from_the_brief(tmp_path):
    text = """
[[lumps]]
shape = "sphere"
center_m = [-0.015, 0.012]
radius_m = 0.010
normal_stiffness_n_per_m = 2000.0
tangential_stiffness_n_per_m = 0.0
[[lumps.soft_regions]]
axis = [0.0, 1.0]
half_angle_rad = 0.6
normal_stiffness_n_per_m = 1000.0
"""
    path = tmp_path / "case.toml"
    path.write_text(text)
    t = load_tissue(path)
    assert t.lumps[0].shape == Sphere((-0.015, 0.012), 0.010)
    assert t.lumps[0].soft_regions[0].normal_stiffness_n_per_m == 1000.0
    assert load_tissue(path) == Tissue.from_dict(__import__("tomllib").loads(dumps_tissue(t)))


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.update(colour="red"), r"^colour: unknown key"),
    (lambda d: d["lumps"][0].update(radius=0.01), r"^lumps\[0\]\.radius: unknown key"),
    (lambda d: d["lumps"][0].pop("radius_m"), r"^lumps\[0\]\.radius_m: missing key"),
    (lambda d: d["lumps"][0].update(shape="cube"), r"^lumps\[0\]\.shape: unknown or missing"),
    (lambda d: d["lumps"][0]["soft_regions"][0].update(kt=1.0),
     r"^lumps\[0\]\.soft_regions\[0\]\.kt: unknown key"),
    (lambda d: d["lumps"][0].update(radius_m=-1.0), r"^lumps\[0\]\.radius_m: must be > 0"),
    (lambda d: d["lumps"][0]["soft_regions"][0].update(half_angle_rad=7.0),
     r"^lumps\[0\]\.soft_regions\[0\]\.half_angle_rad: must be in"),
    (lambda d: d["lumps"][0].update(normal_stiffness_n_per_m=-3.0),
     r"^lumps\[0\]\.normal_stiffness_n_per_m: must be >= 0"),
    (lambda d: d.update(lumps={}), r"^lumps: expected an array"),
])
def test_from_dict_is_strict(mutate, match):
    d = paper_collapse().to_dict()
    mutate(d)
    with pytest.raises(ParameterError, match=match):
        Tissue.from_dict(d)


def test_load_errors(tmp_path):
    with pytest.raises(ParameterError, match="cannot read"):
        load_tissue(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("lumps = [")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_tissue(bad)


def test_presets_match_the_paper():
    lump = paper_lump().lumps[0]
    assert lump.shape.radius_m * 2 == pytest.approx(0.020)
    assert lump.normal_stiffness_n_per_m == 2000.0 and lump.tangential_stiffness_n_per_m == 0.0
    col = paper_collapse().lumps[0]
    assert col.soft_regions[0].normal_stiffness_n_per_m == 1000.0
    w = wall(0.01, 0, 1000.0)
    assert w.force_n((0.02, 0.0))[0] == pytest.approx(-10.0)
    with pytest.raises(ParameterError, match="axis: must be 0, 1 or 2"):
        wall(0.0, 3)


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d["lumps"][0].update(radius_m=1e308), r"lumps\[0\]\.radius_m: Input should be less"),
    (lambda d: d["lumps"][0].update(center_m=[1e300, 0.0]), r"lumps\[0\]\.center_m\[0\]"),
    (lambda d: d["lumps"][0].update(shape=["sphere"]), r"lumps\[0\]\.shape"),
    (lambda d: d["lumps"][0].update(radius_m="r"), r"lumps\[0\]\.radius_m: Input should be"),
    (lambda d: d["lumps"][0]["soft_regions"][0].update(axis=[1e-200, 0.0]),
     r"lumps\[0\]\.soft_regions\[0\]\.axis: too short"),
    (lambda d: d.update(lumps=d["lumps"] * 17), r"lumps: List should have at most 16"),
    (lambda d: d["lumps"][0].update(normal_stiffness_n_per_m=1e300),
     r"lumps\[0\]\.normal_stiffness_n_per_m: Input should be less"),
    (lambda d: d["lumps"][0].update(name="x" * 10_000), r"lumps\[0\]\.name: String should have"),
])
def test_non_physical_cases_are_refused_by_every_path(mutate, match, tmp_path):
    """One validation for every way a case arrives (a file, a scenario, an upload): sizes
    beyond a metre, tiny directions, too many lumps and wrong types are one-line errors."""
    d = paper_collapse().to_dict()
    mutate(d)
    with pytest.raises(ParameterError, match=match) as exc:
        Tissue.from_dict(d)
    assert len(str(exc.value)) < 300  # a short line, not the value echoed whole
    path = tmp_path / "case.toml"
    try:
        path.write_text(__import__("tomli_w").dumps(d))
    except (TypeError, ValueError):
        return  # not representable in TOML
    with pytest.raises(ParameterError, match=match):
        load_tissue(path)


def test_deep_nesting_fifo_and_huge_files_are_refused(tmp_path):
    import os

    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ParameterError, match="nested too deeply|not valid TOML"):
        load_tissue(deep)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(ParameterError, match="not a regular file"):
        load_tissue(fifo)  # would block forever if opened
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * (2 << 20) + "\n")
    with pytest.raises(ParameterError, match="bytes, more than"):
        load_tissue(big)

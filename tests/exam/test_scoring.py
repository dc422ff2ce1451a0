"""Exam scores against cases worked by hand."""

import math

import numpy as np
import pytest

from palpsim.exam.scoring import (
    FINGER_PAD_RADIUS_M,
    MATCH_MARGIN_M,
    Area,
    Marker,
    coverage_map,
    match,
    score_exam,
    strip_pattern,
)
from palpsim.params import ParameterError
from palpsim.tissue import Lump, Tissue
from palpsim.tissue.geometry import Sphere

TRUTH = [(0.0, 0.0, 0.01, "a"), (0.012, 0.0, 0.004, "b")]


def test_optimal_assignment_beats_greedy():
    """Marker 0 sits between both lumps, nearer to a; marker 1 is only in reach of a.
    Greedy (nearest first) would give a to marker 0 and leave b unmatched; the optimal
    assignment gives a to marker 1 and b to marker 0."""
    m = [Marker(0.0085, 0.0), Marker(-0.009, 0.0)]
    pairs = {(i, j) for i, j, _ in match(m, TRUTH)}
    assert pairs == {(0, 1), (1, 0)}


def test_reach_is_radius_plus_margin():
    edge = 0.01 + MATCH_MARGIN_M
    assert match([Marker(edge - 1e-6, 0.0)], TRUTH[:1]) != []
    assert match([Marker(edge + 1e-6, 0.0)], TRUTH[:1]) == []


def test_scores_count_hits_misses_and_false_positives():
    tissue = Tissue(lumps=(Lump(Sphere((0.0, 0.0), 0.01), 2000.0, name="a"),
                           Lump(Sphere((0.012, 0.015), 0.004), 800.0, name="b")))
    markers = [Marker(0.001, 0.0, 0.008), Marker(-0.015, -0.015)]
    t = np.linspace(0, 10, 101)
    pos = np.zeros((101, 2))
    s = score_exam(t, pos, np.zeros((101, 2)), markers, tissue, Area(0.02))
    assert (s["detected"], s["missed"], s["false_positives"]) == (1, 1, 1)
    assert s["localisation_error_mm"] == pytest.approx(1.0)
    assert s["diameter_error_mm"] == pytest.approx(4.0)  # radius 8 mm for 10 mm: 4 mm across
    assert s["duration_s"] == pytest.approx(10.0)
    # a finger held still covers its pad: pi r^2 of the (40 mm)^2 area
    assert s["coverage_fraction"] == pytest.approx(math.pi * FINGER_PAD_RADIUS_M ** 2 / 0.04 ** 2,
                                                   rel=0.05)


def test_coverage_of_a_straight_stroke_is_its_swept_band():
    area = Area(0.02)
    xy = np.column_stack([np.linspace(-0.02, 0.02, 3), np.zeros(3)])  # 2 ticks, 20 mm apart
    cov = coverage_map(xy, area)
    # a band 2 r wide across the square (resampled between ticks), plus nothing else
    assert cov.mean() == pytest.approx(2 * FINGER_PAD_RADIUS_M / 0.04, abs=0.03)


def test_strip_pattern_tells_strips_from_a_raster():
    h, s = 0.02, 0.008
    xs = np.arange(-h, h + 1e-9, s)
    strips = []
    for i, x in enumerate(xs):
        ys = np.linspace(-h, h, 60)[:: 1 if i % 2 == 0 else -1]
        strips.append(np.column_stack([np.full(60, x), ys]))
    strips = np.concatenate(strips)
    raster = strips[:, ::-1]  # the same path turned by 90 degrees: horizontal lines
    st, ra = strip_pattern(strips), strip_pattern(raster)
    assert st["n_strips"] == len(xs) and st["strip_order"] == 1.0
    # 6 strips of 40 mm and 5 sideways steps of 8 mm: 240 of 280 mm vertical
    assert st["vertical_fraction"] == pytest.approx(240 / 280, abs=0.01)
    assert st["strip_adherence"] == pytest.approx(240 / 280, abs=0.01)
    assert ra["vertical_fraction"] == pytest.approx(40 / 280, abs=0.01)
    assert ra["strip_adherence"] < 0.15
    # strips too far apart (no overlap of the pad) are out of order
    wide = strips.copy()
    wide[:, 0] *= 2
    assert strip_pattern(wide)["strip_order"] == 0.0


def test_bad_markers_are_refused():
    with pytest.raises(ParameterError, match="marker.x_m"):
        Marker(float("nan"), 0.0)
    with pytest.raises(ParameterError, match="marker.hardness"):
        Marker(0.0, 0.0, None, "rock")


def test_matches_name_the_lump_by_index_when_names_repeat():
    """Two lumps both named "lump": each match points at its own truth entry."""
    tissue = Tissue(lumps=(Lump(Sphere((-0.01, 0.0), 0.004), 1000.0, name="lump"),
                           Lump(Sphere((0.01, 0.0), 0.004), 1000.0, name="lump")))
    markers = [Marker(0.0101, 0.0), Marker(-0.0098, 0.0)]
    t = np.linspace(0.0, 1.0, 11)
    s = score_exam(t, np.zeros((11, 2)), np.zeros((11, 2)), markers, tissue, Area(0.02))
    by_marker = {m["marker"]: m["lump_index"] for m in s["matches"]}
    assert by_marker == {0: 1, 1: 0}
    for m in s["matches"]:
        lump = s["truth"][m["lump_index"]]
        mk = markers[m["marker"]]
        assert math.hypot(lump["x_m"] - mk.x_m, lump["y_m"] - mk.y_m) * 1e3 == \
            pytest.approx(m["distance_mm"])

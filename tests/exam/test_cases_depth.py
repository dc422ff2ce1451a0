"""Exam cases with depth for the 3-axis device (issue 17, item 2: "depth once the tissue
issue lands"): the drawn lumps become inclusions of the layered breast bed, valid for the
workspace and the bed; the truth and the per-level coverage follow."""

import numpy as np
import pytest

from palpsim.exam.cases import (
    BED_MARGIN_M,
    DEPTHS_M,
    DIFFICULTIES,
    Workspace,
    generate_case,
    validate_case,
)
from palpsim.exam.scoring import Area, coverage_map, score_exam, truth_of
from palpsim.params import ParameterError
from palpsim.tissue import Tissue, dumps_tissue
from palpsim.tissue.depth import Inclusion, breast_bed


@pytest.mark.parametrize("difficulty", list(DIFFICULTIES))
def test_depth_cases_keep_the_draws_and_lie_in_the_bed(difficulty):
    for seed in range(25):
        flat = generate_case(seed, difficulty)
        deep = generate_case(seed, difficulty, depth=True)
        assert deep.lumps == () and deep.bed is not None
        assert dumps_tissue(deep) == dumps_tissue(generate_case(seed, difficulty, depth=True))
        incl = deep.bed.inclusions
        assert len(incl) == len(flat.lumps)
        lo, hi = DEPTHS_M[difficulty]
        for inc, lump in zip(incl, flat.lumps):
            assert inc.center_m[:2] == lump.shape.center_m[:2]
            assert inc.semi_axes_m == (lump.shape.radius_m,) * 3
            assert inc.material == ("carcinoma" if lump.name.startswith("suspicious")
                                    else "fibroadenoma")
            depth = deep.bed.surface_z_m - inc.center_m[2]
            r = inc.semi_axes_m[0]
            # a large lump sits deeper than the range when it must (below the skin)
            assert max(lo, r + BED_MARGIN_M) - 1e-4 <= depth <= max(hi, r + BED_MARGIN_M) + 1e-4
            assert depth - r >= BED_MARGIN_M - 1e-4
            assert depth + r <= deep.bed.thickness_m - BED_MARGIN_M + 1e-4
        # the truth is the inclusions, seen from above
        assert [t[:3] for t in truth_of(deep)] == [t[:3] for t in truth_of(flat)]


def _bed_with(center_m, r=0.005):
    return Tissue(bed=breast_bed((Inclusion(center_m, (r, r, r), "carcinoma", name="c"),)))


def test_validation_refuses_inclusions_at_the_edge_over_the_start_or_out_of_the_bed():
    ws = Workspace()
    validate_case(_bed_with((0.0, 0.0, -0.015)), ws)
    with pytest.raises(ParameterError, match="soft limit"):
        validate_case(_bed_with((0.015, 0.0, -0.015)), ws)  # edge at 20 > 18 mm
    with pytest.raises(ParameterError, match="start point"):
        validate_case(_bed_with((0.0, -0.012, -0.015)), ws)  # 6 mm from (0, -18) mm
    with pytest.raises(ParameterError, match="below the skin"):
        validate_case(_bed_with((0.0, 0.0, -0.006)), ws)  # top 1 mm under the skin
    with pytest.raises(ParameterError, match="chest wall"):
        validate_case(_bed_with((0.0, 0.0, -0.034)), ws)  # bottom 1 mm above 40 mm


def test_coverage_by_level_counts_each_level_apart():
    """Ticks pressed light over the left half, deep over the right: each level's map
    covers its half only."""
    area = Area(0.018)
    y = np.linspace(-0.018, 0.018, 400)
    left = np.column_stack([np.full_like(y, -0.009), y, np.zeros_like(y)])
    right = np.column_stack([np.full_like(y, 0.009), y, np.zeros_like(y)])
    pos = np.vstack([left, right])
    levels = np.array(["light"] * len(y) + ["deep"] * len(y))
    t = np.arange(len(pos)) * 0.005
    s = score_exam(t, pos, np.zeros((len(pos), 3)), [], Tissue(), area, levels=levels)
    by = s["coverage_by_level"]
    assert by["medium"] == 0.0
    assert by["light"] == pytest.approx(coverage_map(left[:, :2], area).mean(), rel=1e-12)
    assert by["deep"] == pytest.approx(coverage_map(right[:, :2], area).mean(), rel=1e-12)
    assert by["light"] > 0.1 and by["light"] + by["deep"] <= s["coverage_fraction"] + 1e-12


def test_under_a_stiffness_limit_a_too_stiff_inclusion_moves_down():
    """The trainer's guard checks the bed's stiffness at a 20 mm press: with a limit, an
    inclusion drawn too shallow for it sits deeper, at the first 1 mm step that keeps
    within 95 % of the limit; without one it stays where drawn."""
    from palpsim.tissue.model import BED_GUARD_DEPTH_M

    limit = 700.0
    moved = 0
    for seed in range(30):
        free = generate_case(seed, "easy", depth=True)
        held = generate_case(seed, "easy", depth=True, stiffness_limit_n_per_m=limit)
        (a,), (b,) = free.bed.inclusions, held.bed.inclusions
        assert a.center_m[:2] == b.center_m[:2] and b.center_m[2] <= a.center_m[2]
        assert held.bed.normal_stiffness_n_per_m(BED_GUARD_DEPTH_M) <= 0.95 * limit
        if b.center_m[2] < a.center_m[2]:
            moved += 1
            up = Inclusion((b.center_m[0], b.center_m[1], b.center_m[2] + 1e-3),
                           b.semi_axes_m, b.material, name=b.name)
            assert breast_bed((up,)).normal_stiffness_n_per_m(BED_GUARD_DEPTH_M) > 0.95 * limit
    assert moved > 0


"""The trainer session with 3 axes: the default case, press depth, refusals."""

import pytest

from palpsim.params import ParameterError, preset, three_axis
from palpsim.tissue import Tissue
from palpsim.tissue.depth import breast_bed
from palpsim.ui.app import build_app

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def test_three_axis_session_defaults_and_refusals(tmp_path):
    web = build_app(config=three_axis(), cases_dir=tmp_path / "c", record_dir=tmp_path / "r")
    s = web.session
    assert s.n_axes == 3 and s.tissue.bed is not None and s.tissue.bed.inclusions
    assert s.start_position_m[2] > 0.0  # the finger starts above the skin
    s.set_finger((0.0, 0.0), 0.0, 0.01)
    with pytest.raises(ParameterError, match="press_depth_m"):
        s.set_finger((0.0, 0.0), 0.0, 0.05)
    # the bed's Kt is guarded like a lump's
    stiff = Tissue(bed=breast_bed(tangential_stiffness_n_per_m=2 * s.guard.limit_n_per_m))
    with pytest.raises(ParameterError, match="bed Kt"):
        s.set_tissue(stiff)
    assert s.tissue.bed.inclusions  # a refused case changes nothing


def test_two_axis_session_refuses_depth(tmp_path):
    web = build_app(config=preset(), cases_dir=tmp_path / "c", record_dir=tmp_path / "r")
    s = web.session
    with pytest.raises(ParameterError, match="--axes 3"):
        s.set_finger((0.0, 0.0), 0.0, 0.005)
    with pytest.raises(ParameterError, match="n_axes = 3"):
        s.set_tissue(Tissue(bed=breast_bed()))

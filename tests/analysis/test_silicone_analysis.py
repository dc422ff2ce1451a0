"""The linear model with the silicone breast model in series (analysis.models) against
the simulated device, and its rigid limit."""

import numpy as np
import pytest

from palpsim.analysis.models import PlantModel
from palpsim.analysis.validate import cross_validate
from palpsim.params import in_series, preset

pytestmark = pytest.mark.slow  # simulates stiffness limits


def _response(plant, f_hz):
    import control as ct

    sys = ct.ss(*plant.matrices())
    return np.array([sys(2j * np.pi * f) for f in f_hz])


def test_very_stiff_silicone_is_the_rigid_contact():
    """As k_s grows the fingertip's mass rides on the platform: the frequency response
    (u, x_int -> fg, x, a) tends to the rigid model's (a sign or index slip in the two
    extra rows would not)."""
    rigid = PlantModel.from_config(preset())
    stiff = PlantModel.from_config(in_series()).__class__(
        **{**vars(PlantModel.from_config(in_series())), "silicone_stiffness_n_per_m": 1e9,
           "silicone_damping_n_s_per_m": 0.0})
    f = np.array([0.5, 2.0, 8.0, 30.0])
    np.testing.assert_allclose(_response(stiff, f), _response(rigid, f), rtol=2e-3, atol=1e-9)
    soft = PlantModel.from_config(in_series())
    assert np.max(np.abs(_response(soft, f) - _response(rigid, f))) > 1e-2 * np.max(
        np.abs(_response(rigid, f)))


def test_linear_limit_predicts_the_simulated_one_with_the_silicone():
    """The linear model and the compiled kernel are written apart: the largest stable
    lump stiffness of one agrees with the other's as closely as for the rigid contact
    (tests/analysis/test_analysis.py: 15 %)."""
    v = cross_validate(in_series())
    assert abs(v["linear_vs_simulated_error"]) < 0.15

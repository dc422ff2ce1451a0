"""The plant's constants are folded once per plant (plant.hifi.plant_key) and the
integrator-step check is kept per plant: neither may hide a dependency on a value the
key leaves out, nor hand out an array another caller changes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from palpsim.params import ParameterError, in_series, preset, three_axis
from palpsim.plant import hifi
from palpsim.simulate.stability import check_plant_step

KEYED_CONTROLLER = {"control_period_s", "plant_step_s", "plant_integrator"}


def _bumped(params, name):
    v = getattr(params, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return params.replace(**{name: v * 1.5 if v else 0.5})


@pytest.mark.parametrize("section", ["controller", "rendering"])
def test_values_outside_the_key_leave_the_folded_plant_unchanged(section):
    """Every numeric controller gain and rendering value, changed: the directly folded
    constants equal the preset's (so the key may leave them out)."""
    base = preset()
    ref = hifi._fold_plant_consts(base)
    sec = getattr(base, section)
    changed = 0
    for f in dataclasses.fields(sec):
        if section == "controller" and f.name in KEYED_CONTROLLER:
            continue
        try:
            new = _bumped(sec, f.name)
        except ParameterError:
            continue
        if new is None:
            continue
        cfg = base.replace(**{section: new})
        assert hifi.plant_key(cfg) == hifi.plant_key(base)
        np.testing.assert_array_equal(hifi._fold_plant_consts(cfg), ref, err_msg=f.name)
        changed += 1
    assert changed >= 5


@pytest.mark.parametrize("make", [preset, three_axis, lambda: in_series(preset())])
def test_the_kept_constants_equal_a_fresh_fold_and_are_the_callers_own(make):
    cfg = make()
    a = hifi.plant_consts(cfg)
    np.testing.assert_array_equal(a, hifi._fold_plant_consts(cfg))
    a[:] = np.nan  # a caller's own array: the next caller gets the folded values
    np.testing.assert_array_equal(hifi.plant_consts(cfg), hifi._fold_plant_consts(cfg))


def test_a_keyed_value_changes_the_constants_and_the_kept_refusal_stays():
    """A plant value in the key folds anew; a refused step is refused again from the
    kept verdict, with the same message."""
    base = preset()
    heavier = base.replace(mechanics=base.mechanics.replace(
        moving_mass_kg=2 * base.mechanics.moving_mass_kg))
    assert hifi.plant_key(heavier) != hifi.plant_key(base)
    assert not np.array_equal(hifi.plant_consts(heavier), hifi.plant_consts(base))
    bad = base.replace(controller=base.controller.replace(plant_integrator="rk4",
                                                          plant_step_s=5e-3))
    msgs = []
    for _ in range(2):
        with pytest.raises(ParameterError) as e:
            check_plant_step(bad)
        msgs.append(str(e.value))
    assert msgs[0] == msgs[1] and "plant_step_s" in msgs[0]
    check_plant_step(base)  # the preset is stable

"""The one engine: chunks give what one batch gives, and a failed chunk is recorded."""

import numpy as np
import pytest
from conftest import spec_text

from palpsim.experiments import registry
from palpsim.params import ParameterError, preset
from palpsim.sweep import ConfigSpace, Engine, ExperimentEvaluation, VariantSpace, run_all
from palpsim.sweep.run import run_sweep
from palpsim.sweep.spec import parse_spec
from palpsim.sweep.store import FAILED, ResultStore, open_results


def _values(rows):
    return [(r.setting, r.axis, r.metric, r.value) for r in rows]


def test_chunks_give_the_numbers_of_one_batch_of_all_variants():
    """Variant g gets the noise seed base + g whatever the chunking: chunks of 2 and of
    3 equal the experiment's own run_batch over all five variants (an independent path:
    no engine, no seed offsets)."""
    space = VariantSpace(preset(), ("mechanics.moving_mass_kg",))
    x = np.linspace(0.08, 0.16, 5)[:, None]
    ev = ExperimentEvaluation("force_step", quick=True)
    e = registry.get("force_step")
    want = [_values(r.rows) for r in e.run_batch(e.quick(None), space.configs(x))]
    assert len({tuple(w) for w in want}) == 5  # the variants differ
    for size in (None, 2, 3):
        got = [_values(r) for r in run_all(space, ev, x, chunk_size=size)]
        assert got == want


def test_config_space_runs_given_configurations():
    cfgs = tuple(preset().replace(mechanics=preset().mechanics.replace(moving_mass_kg=m))
                 for m in (0.09, 0.15))
    space = ConfigSpace(cfgs)
    e = registry.get("force_sine")
    want = [_values(r.rows) for r in e.run_batch(e.quick(None), list(cfgs))]
    got = [_values(r) for r in run_all(space, ExperimentEvaluation("force_sine", True),
                                       space.indices(), chunk_size=1)]
    assert got == want


class FailsOnChunk:
    """An evaluation that raises on the chunk starting at ``bad_start`` (picklable)."""

    def __init__(self, bad_start: int):
        self.bad_start = bad_start
        self.inner = ExperimentEvaluation("force_step", quick=True)

    def __call__(self, cfgs, i0, seed):
        if i0 == self.bad_start:
            raise FloatingPointError("the plant diverged (test)")
        return self.inner(cfgs, i0, seed)


def test_a_failed_chunk_is_recorded_and_the_study_goes_on(tmp_path, monkeypatch):
    import palpsim.sweep.run as sr

    spec = parse_spec(spec_text(chunk_size=2, steps=3))  # 6 variants, 3 chunks
    monkeypatch.setattr(sr, "evaluation_of", lambda s: FailsOnChunk(2))
    run = run_sweep(spec, tmp_path, Engine())
    assert (run.computed, run.failed, run.done_before) == (2, 1, 0)
    store = ResultStore(tmp_path / "results.zarr")
    assert list(store.status()) == [1, FAILED, 1]
    assert "FloatingPointError: the plant diverged (test)" in store.errors()[1]
    ds = open_results(tmp_path)
    t63 = ds["time_to_63_s"].sel(setting="1 N", axis="x").values  # (mass, damping)
    assert np.isnan(t63[1, :]).all() and np.isfinite(t63[[0, 2], :]).all()
    # run again: only the failed chunk is computed, and now it succeeds
    monkeypatch.setattr(sr, "evaluation_of", lambda s: FailsOnChunk(-1))
    again = run_sweep(spec, tmp_path, Engine())
    assert (again.computed, again.failed, again.done_before) == (1, 0, 2)
    assert np.isfinite(open_results(tmp_path)["time_to_63_s"].values).all()
    assert ResultStore(tmp_path / "results.zarr").errors() == {}  # no stale error text


def test_a_store_of_another_spec_is_refused(tmp_path):
    run_sweep(parse_spec(spec_text(steps=2)), tmp_path, Engine())
    with pytest.raises(ParameterError, match="another spec"):
        run_sweep(parse_spec(spec_text(steps=3)), tmp_path, Engine())
    run = run_sweep(parse_spec(spec_text(steps=3)), tmp_path, Engine(), overwrite=True)
    assert run.computed == 3


def test_engine_arguments_are_checked():
    with pytest.raises(ParameterError, match="workers"):
        Engine(workers=0)
    with pytest.raises(ParameterError, match="tcp://"):
        Engine(scheduler="localhost:8786")
    with pytest.raises(ParameterError, match="cannot connect"):
        with Engine(scheduler="tcp://127.0.0.1:9", connect_timeout_s=1.0):
            pass


def test_a_one_parameter_grid_opens_with_the_parameter_as_its_dimension(tmp_path):
    text = spec_text(steps=3).split("[[parameter]]\nkey = \"mechanics.viscous")[0]
    run_sweep(parse_spec(text), tmp_path, Engine())
    ds = open_results(tmp_path)
    assert set(ds["time_to_63_s"].dims) == {"setting", "axis", "mechanics.moving_mass_kg"}
    np.testing.assert_allclose(ds["mechanics.moving_mass_kg"].values, [0.08, 0.12, 0.16])


def test_stiffness_limit_stable_on_the_whole_grid_keeps_the_grid_top(write_spec, tmp_path):
    """A grid far below the limit: every variant is stable on all of it, its limit is
    inf (above the grid) and its largest stiffness found stable the grid's top (the
    search's own bracket keeps 0 there); the report counts the inf apart and gives no
    sensitivity of the limit."""
    import json

    from palpsim.cli import main

    text = spec_text(steps=2, chunk_size=4).replace('"force_step"', '"stiffness_limit"') \
        .replace("quick = true", "").replace('metrics = ["time_to_63_s", "overshoot_pct"]',
                                             "stiffness_grid_n_per_m = [200.0, 400.0]\n"
                                             "refine = 1")
    out = tmp_path / "lim"
    assert main(["sweep", str(write_spec(text)), "--out", str(out), "--inline"]) == 0
    ds = open_results(out)
    assert np.isinf(ds["limit_n_per_m"].values).all()
    assert (ds["limit_stable_n_per_m"].values == 400.0).all()
    assert (ds["stable"].values == 1.0).all()
    doc = json.loads((out / "report.json").read_text())
    row = next(o for o in doc["outputs"] if o["output"] == "limit_n_per_m")
    assert (row["n"], row["n_inf"]) == (4, 4)


def test_run_all_raises_the_evaluations_own_error():
    """The calibration calls run_all without an error handler: a ParameterError in an
    evaluation reaches the command as a ParameterError (one line), not wrapped."""
    from palpsim.params import ParameterError

    class Refuses:
        def __call__(self, cfgs, i0, seed):
            raise ParameterError("sensors.seed: refused (test)")

    with pytest.raises(ParameterError, match="refused"):
        run_all(VariantSpace(preset(), ()), Refuses(), np.zeros((2, 0)))

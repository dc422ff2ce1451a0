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

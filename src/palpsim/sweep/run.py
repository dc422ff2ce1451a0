"""``palpsim sweep``: a spec's variants through the engine into the store, resumable."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .engine import Chunk, Engine, chunks_of
from .evaluate import ExperimentEvaluation, LimitEvaluation, VariantSpace
from .spec import LIMIT_EVALUATION, SweepSpec, n_variants
from .store import DONE, STORE_NAME, ResultStore


def evaluation_of(spec: SweepSpec):
    if spec.evaluation == LIMIT_EVALUATION:
        return LimitEvaluation(spec.stiffness_grid_n_per_m, spec.refine)
    return ExperimentEvaluation(spec.evaluation, spec.quick)


def space_of(spec: SweepSpec) -> VariantSpace:
    targets = None
    if spec.derive:
        from ..targets import shipped_targets

        targets = shipped_targets()
    return VariantSpace(spec.base, spec.keys, targets)


@dataclass(frozen=True)
class SweepRun:
    """What one invocation did: chunks computed now, found done before, failed."""

    store: Path
    n_variants: int
    n_chunks: int
    computed: int
    done_before: int
    failed: int
    elapsed_s: float
    where: str


def run_sweep(spec: SweepSpec, out_dir: str | Path, engine: Engine, *,
              overwrite: bool = False,
              progress: Callable[[int, int], None] | None = None) -> SweepRun:
    """Run the chunks of ``spec`` not yet done in ``out_dir``/results.zarr.

    A store made by another spec is refused unless ``overwrite``; failed chunks of an
    earlier run are computed again. ``progress(done, total)`` after each chunk."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    store = ResultStore(out / STORE_NAME)
    values = spec.samples()
    chunks = chunks_of(n_variants(spec), spec.chunk_size)
    fresh = overwrite or not store.exists()
    if fresh:
        status = np.zeros(len(chunks), np.int8)  # the store is created once chunks run
    else:
        store.check_same_spec(spec)
        status = store.status()
    todo = [c for c in chunks if status[c.index] != DONE]
    failed: list[Chunk] = []

    def on_error(ch: Chunk, text: str, compute_s: float) -> None:
        failed.append(ch)
        store.fail(ch, text, compute_s)

    def prog(done: int) -> None:
        if progress is not None:
            progress(done, len(todo))

    try:
        with engine.session() as eng:
            eng.run(space_of(spec), evaluation_of(spec), values, todo,
                    lambda ch, res, s: store.write(spec, ch, res, s), on_error, prog,
                    (lambda: store.create(spec, values, len(chunks))) if fresh else None)
    finally:  # also on Ctrl-C or an error: what finished is kept
        store.flush()
    return SweepRun(store.path, n_variants(spec), len(chunks), len(todo) - len(failed),
                    len(chunks) - len(todo), len(failed), time.perf_counter() - t0,
                    engine.where)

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
from .store import DONE, STORE_NAME, ResultStore, tables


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
    if fresh:  # the store is created when the first chunk comes back (checked)
        status = np.zeros(len(chunks), np.int8)
    else:
        store.check_same_spec(spec)
        status = store.status()
    todo = [c for c in chunks if status[c.index] != DONE]
    failed: list[Chunk] = []
    created = [not fresh]

    def create() -> None:
        if not created[0]:
            store.create(spec, values, len(chunks))
            created[0] = True

    def on_result(ch: Chunk, res: list, compute_s: float) -> None:
        if not created[0]:
            tables(spec, res)  # a metric the evaluation does not report: refused, no store
            create()
        store.write(spec, ch, res, compute_s)

    def on_error(ch: Chunk, text: str, compute_s: float) -> None:
        create()
        failed.append(ch)
        store.fail(ch, text, compute_s)

    def prog(done: int) -> None:
        if progress is not None:
            progress(done, len(todo))

    try:
        with engine.session() as eng:
            eng.run(space_of(spec), evaluation_of(spec), values, todo, on_result, on_error,
                    prog)
    finally:  # also on Ctrl-C or an error: what finished is kept
        if created[0]:
            store.flush()
    return SweepRun(store.path, n_variants(spec), len(chunks), len(todo) - len(failed),
                    len(chunks) - len(todo), len(failed), time.perf_counter() - t0,
                    engine.where)

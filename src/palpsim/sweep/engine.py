"""Run a study's chunks: in this process, on local worker processes, or on a Dask cluster.

One implementation for every study: the variants are cut into chunks of ``chunk_size``
(one batch-kernel call each, :func:`palpsim.sweep.evaluate.run_chunk`) and the chunks run

* ``inline``: one after the other in this process (the calibration's default: no
  process start-up, the same numbers as one batch of all variants);
* on a local Dask cluster of ``workers`` processes (``palpsim sweep``'s default, all
  cores), or on the Dask cluster at ``scheduler`` (``tcp://HOST:PORT``).

Dask (``distributed`` from PyPI) schedules the chunks; at most a few per worker are in
flight, so the driver's memory is bounded by the chunk size, not by the study's. Each
finished chunk is handed to ``on_result`` (the store writes it) and dropped. A chunk
whose evaluation raises is reported to ``on_error`` with the error's text and the study
goes on; a chunk that kills its workers repeatedly (Dask's ``allowed-failures``) is
reported the same way. A worker lost mid-chunk is not a failure: Dask runs the chunk
again on another worker.

Numba on workers: the kernels are compiled with ``cache=True`` next to the package, so
each worker process loads the machine code once, at its first chunk, and reuses it for
all later ones (no compile per task).
"""

from __future__ import annotations

import os
import re
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import islice
from typing import Any

import numpy as np

from ..params import ParameterError
from .evaluate import VariantSpace, run_chunk

LOCAL_DASK_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.worker.memory.monitor-interval": "1s",
}
"""A local cluster's settings (Dask's defaults are for interactive work): no statistical
profiler sampling each worker's stack every 10 ms, and the event-loop watchdog and memory
monitor ticking at 0.5-1 s instead of 20-100 ms. On a 2-core machine whose cores run
the workers, Dask's own background work at the defaults took about 8 % of a core. A
remote cluster keeps its own configuration."""

IN_FLIGHT_PER_WORKER = 2
"""Chunks queued per worker beyond the one it runs: enough to hide the scheduling
round trip, few enough that the results waiting in memory stay a handful of chunks."""


@dataclass(frozen=True)
class Chunk:
    index: int
    start: int
    stop: int


def chunks_of(n_variants: int, chunk_size: int) -> list[Chunk]:
    """Consecutive chunks of ``chunk_size`` variants (the last may be shorter)."""
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ParameterError(f"chunk_size: must be an integer >= 1, got {chunk_size!r}")
    return [Chunk(c, s, min(s + chunk_size, n_variants))
            for c, s in enumerate(range(0, n_variants, chunk_size))]


def timed_chunk(space: VariantSpace, evaluation, i0: int, values: np.ndarray
                ) -> tuple[str, Any, float]:
    """:func:`run_chunk` as ("ok", results, s); its errors propagate as they are (a
    caller without ``on_error`` gets the evaluation's own exception, e.g. a one-line
    ParameterError, not a wrapped one)."""
    t0 = time.perf_counter()
    return "ok", run_chunk(space, evaluation, i0, values), time.perf_counter() - t0


def safe_chunk(space: VariantSpace, evaluation, i0: int, values: np.ndarray
               ) -> tuple[str, Any, float]:
    """:func:`timed_chunk` with its error caught: ("ok", results, s) or ("error", text,
    s), with the seconds it took where it ran (the study's compute time, without the
    scheduling and transfer around it)."""
    t0 = time.perf_counter()
    try:
        return timed_chunk(space, evaluation, i0, values)
    except Exception as exc:  # noqa: BLE001 -- a failed chunk is recorded, not fatal
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
        return "error", f"{type(exc).__name__}: {exc}{where}", time.perf_counter() - t0


class InlineExecutor(Executor):
    """A ``concurrent.futures`` executor that runs each call at once, in this process:
    a study written against an executor runs the same inline and on an engine's
    workers (:meth:`Engine.executor`)."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 -- handed to the caller by result()
            fut.set_exception(exc)
        return fut


class Tasks:
    """Independent tasks of one study on ``executor`` (default: :class:`InlineExecutor`),
    ``progress(fraction)`` called as each of the ``n_tasks`` finishes."""

    def __init__(self, executor: Executor | None, n_tasks: int,
                 progress: Callable[[float], None] | None = None) -> None:
        self.executor = InlineExecutor() if executor is None else executor
        self.n_tasks = max(1, int(n_tasks))
        self.progress = progress
        self.done = 0

    def _tick(self, _fut: Future) -> None:
        self.done += 1
        if self.progress is not None:
            self.progress(min(1.0, self.done / self.n_tasks))

    def submit(self, fn, /, *args) -> Future:
        fut = self.executor.submit(fn, *args)
        fut.add_done_callback(self._tick)
        return fut


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


class Engine:
    """Where chunks run: ``Engine()`` inline, ``Engine(workers=N)`` on a local Dask
    cluster of N processes, ``Engine(scheduler="tcp://...")`` on a running cluster.
    Use as a context manager (the local cluster is stopped on exit)."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 inline: bool | None = None, connect_timeout_s: float = 10.0) -> None:
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                    or workers < 1):
            raise ParameterError(f"workers: must be an integer >= 1, got {workers!r}")
        if scheduler is not None and workers is not None:
            raise ParameterError("give either a scheduler address or a number of local "
                                 "workers, not both")
        if scheduler is not None and not re.fullmatch(r"(tcp|tls)://[^\s:/]+:\d{1,5}",
                                                      str(scheduler)):
            raise ParameterError(f"scheduler: expected an address like tcp://HOST:PORT, "
                                 f"got {scheduler!r}")
        self.inline = inline if inline is not None else (workers is None and scheduler is None)
        self.workers, self.scheduler = workers, scheduler
        self.connect_timeout_s = connect_timeout_s
        self._client = self._cluster = None

    @property
    def where(self) -> str:
        if self.inline:
            return "inline (this process)"
        if self.scheduler is not None:
            return f"Dask cluster at {self.scheduler}"
        return f"local Dask cluster of {self.workers} worker processes"

    def __enter__(self) -> Engine:
        if self.inline:
            return self
        from distributed import Client, LocalCluster

        if self.scheduler is not None:
            try:
                self._client = Client(self.scheduler, timeout=f"{self.connect_timeout_s}s")
            except (OSError, ValueError) as exc:
                raise ParameterError(f"scheduler {self.scheduler}: cannot connect "
                                     f"({exc})") from None
        else:
            import dask

            with dask.config.set(LOCAL_DASK_CONFIG):
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                             processes=True, host="127.0.0.1",
                                             dashboard_address=None)
                self._client = Client(self._cluster)
        return self

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    @contextmanager
    def session(self):
        """This engine, started for the block unless it already runs (or is inline)."""
        if self.inline or self._client is not None:
            yield self
            return
        with self:
            yield self

    def executor(self) -> Executor:
        """A ``concurrent.futures`` executor of this engine: calls run inline, or as
        Dask tasks on its workers (whole study parts, not variant chunks; the engine
        must be entered)."""
        if self.inline:
            return InlineExecutor()
        if self._client is None:
            raise RuntimeError("Engine.executor: enter the engine first (with Engine(...))")
        return self._client.get_executor(pure=False)

    def n_workers(self) -> int:
        if self.inline:
            return 1
        return max(1, len(self._client.scheduler_info().get("workers", {})))

    def run(self, space: VariantSpace, evaluation, values: np.ndarray,
            todo: Sequence[Chunk], on_result: Callable[[Chunk, list, float], None],
            on_error: Callable[[Chunk, str, float], None] | None = None,
            progress: Callable[[int], None] | None = None) -> None:
        """Run the chunks ``todo`` of ``values`` (one row per variant); each finished
        chunk goes to ``on_result(chunk, results, compute_s)`` or ``on_error(chunk, text,
        compute_s)`` (raised when ``on_error`` is None); ``progress(n_done)`` after each."""
        values = np.asarray(values, float)

        def finish(chunk: Chunk, status: str, payload: Any, compute_s: float,
                   done: int) -> None:
            if status == "ok":
                on_result(chunk, payload, compute_s)
            elif on_error is None:
                raise RuntimeError(f"chunk {chunk.index}: {payload}")
            else:
                on_error(chunk, payload, compute_s)
            if progress is not None:
                progress(done)

        call = safe_chunk if on_error is not None else timed_chunk
        if self.inline:
            for k, ch in enumerate(todo):
                finish(ch, *call(space, evaluation, ch.start, values[ch.start:ch.stop]), k + 1)
            return
        self._run_dask(space, evaluation, values, list(todo), finish, call)

    def _run_dask(self, space, evaluation, values, todo: list[Chunk], finish, call) -> None:
        from distributed import as_completed

        client = self._client
        [space_f] = client.scatter([space], broadcast=True, hash=False)
        queue = iter(todo)
        limit = self.n_workers() * (1 + IN_FLIGHT_PER_WORKER)
        by_key: dict[str, Chunk] = {}

        def submit(ch: Chunk):
            f = client.submit(call, space_f, evaluation, ch.start, values[ch.start:ch.stop],
                              pure=False)
            by_key[f.key] = ch
            return f

        first = [submit(ch) for ch in islice(queue, limit)]
        ac = as_completed(first)
        done = 0
        in_flight = len(first)
        for fut in ac:
            ch = by_key.pop(fut.key)
            try:
                status, payload, compute_s = fut.result()
            except Exception as exc:  # noqa: BLE001 -- e.g. KilledWorker: recorded
                if call is timed_chunk:
                    raise  # no on_error: the evaluation's own exception, as it is
                status, payload, compute_s = "error", f"{type(exc).__name__}: {exc}", 0.0
            fut.release()
            done += 1
            in_flight -= 1
            finish(ch, status, payload, compute_s, done)
            if done % 8 == 1:  # workers that joined (or left) since: as many in flight
                limit = self.n_workers() * (1 + IN_FLIGHT_PER_WORKER)
            for nxt in list(islice(queue, max(1, limit - in_flight))):
                ac.add(submit(nxt))
                in_flight += 1


def run_all(space: VariantSpace, evaluation, values: np.ndarray, chunk_size: int | None = None,
            engine: Engine | None = None,
            progress: Callable[[float], None] | None = None) -> list:
    """Every variant's result, in order (failures raise): what the calibration's search,
    its Monte Carlo and the Z-width map call. ``chunk_size`` None: one chunk of all
    variants (one batch, as before the engine existed)."""
    values = np.asarray(values, float).reshape(len(values), len(space.keys))
    n = len(values)
    todo = chunks_of(n, chunk_size or max(n, 1))
    out: list = [None] * n

    def keep(ch: Chunk, res: list, _compute_s: float) -> None:
        out[ch.start:ch.stop] = res

    def prog(done: int) -> None:
        if progress is not None:
            progress(done / len(todo))

    with (engine if engine is not None else Engine()).session() as eng:
        eng.run(space, evaluation, values, todo, keep, None, prog)
    return out

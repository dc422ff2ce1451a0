"""Study engine benchmark (issue 18's targets), as JSON:
python bench/sweep.py [--variants 8000] [--chunk 400] [--big 100000] [--big-chunk 2000]

One run, one phase after the other, nothing else should run on the machine:

Chunks of 400 quick force steps take about half a second at the 1 ms plant step
(docs/sweep.md: chunks should take half a second or more).

1. The equivalent calls without the engine, in this process: ``inline_one_batch_s``,
   all variants as one batch-kernel call per level (``ExperimentEvaluation`` on all
   variants at once), and ``inline_batches_s``, a plain loop of batch calls of
   --chunk variants (no engine, no store). ``fastest_alternative_s`` is the faster of
   the two (one batch of 8000 no longer fits the caches).
2. ``one_worker_s``, ``two_workers_s``: ``run_sweep`` of the spec (chunks of --chunk,
   store written chunk by chunk) on a local Dask cluster of 1, then 2 worker processes,
   started and warmed first (each worker has loaded the compiled kernels), so the time
   is the study's, not the cluster's start-up (``cluster_start_s`` is given apart).
   Each is the best of two runs on the same warmed cluster.
   ``speed_up`` = one_worker_s / two_workers_s (target >= 1.8 on 2 cores).
3. ``overhead_per_chunk_pct``: of the 2-worker run, (wall time x workers - the chunks'
   compute time on the workers, from Dask's task stream) / chunks, against the mean
   chunk compute time (target <= 5 %): everything that is not the chunks' own work --
   scheduling, serialisation, the store's creation and writes, the start and the tail.
   ``worker_gap_between_chunks_ms`` is the mean idle time of a worker between two of
   its chunks; ``driver_write_ms_per_chunk`` the store's write time per chunk on the
   driver (a kept chunk costs little; every second the kept ones are written).
4. ``identical``: the 1-worker, 2-worker and inline (engine in this process) stores
   hold the same numbers, bit for bit.
5. ``big_*``: a --big-variant sweep on 2 workers, results streamed to disk chunk by
   chunk, run by a new driver process of its own (``--big-only``) once the kernels are
   compiled and cached, so that its peak resident memory (the workers
   are other processes) is the study's, not that of an earlier phase or of a first
   compile (1.1 GiB in the benchmark's own process right after a first compile):
   target < 1 GiB. The peak is VmHWM (the
   process's own memory map; ``ru_maxrss`` would keep the parent's across exec).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

SPEC = """
[sweep]
base = "takaiwa2014"
evaluation = "force_step"
quick = true
metrics = ["time_to_63_s", "overshoot_pct"]
sampling = "random"
n = {n}
seed = 7
chunk_size = {chunk}

[[parameter]]
key = "mechanics.moving_mass_kg"
low = 0.08
high = 0.16

[[parameter]]
key = "mechanics.viscous_damping_n_s_per_m"
low = 5.0
high = 15.0
"""


def _rss_mib() -> float:
    """This process's peak resident memory (MiB): VmHWM of /proc/self/status on Linux
    (the new memory map's own peak: ``ru_maxrss`` keeps the parent's across exec),
    ``ru_maxrss`` elsewhere."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _warm() -> None:
    """Load the compiled kernels in a worker (one tiny batch)."""
    from palpsim.params import preset
    from palpsim.sweep import ExperimentEvaluation, VariantSpace, run_all

    run_all(VariantSpace(preset(), ()), ExperimentEvaluation("force_step", True),
            np.zeros((1, 0)))


def _timed_study(spec, out: Path, engine, writes: list | None = None) -> tuple[float, object]:
    from palpsim.sweep import store as st
    from palpsim.sweep.run import run_sweep

    original = st.ResultStore.write

    def write(self, *a, **k):
        t0 = time.perf_counter()
        original(self, *a, **k)
        if writes is not None:
            writes.append(time.perf_counter() - t0)

    st.ResultStore.write = write
    try:
        t0 = time.perf_counter()
        run = run_sweep(spec, out, engine)
        return time.perf_counter() - t0, run
    finally:
        st.ResultStore.write = original


def _on_cluster(spec, out: Path, workers: int, writes: list | None = None,
                repeat: int = 2) -> dict:
    """Best of ``repeat`` runs of the study on one warmed local cluster, with Dask's task
    stream of that run: each chunk's compute interval on its worker."""
    from distributed import get_task_stream

    from palpsim.sweep import Engine

    t0 = time.perf_counter()
    best: dict = {}
    with Engine(workers=workers) as eng:
        eng._client.run(_warm)
        start = time.perf_counter() - t0
        for k in range(repeat):
            cpu0 = _cpu_s()
            w: list = []
            with get_task_stream(eng._client) as ts:
                wall, run = _timed_study(spec, out / f"run{k}", eng, w)
            if not best or wall < best["wall_s"]:
                best = {"wall_s": wall, "cluster_start_s": start, "run": run,
                        "driver_cpu_s": _cpu_s() - cpu0, "stream": ts.data, "dir": out / f"run{k}"}
                if writes is not None:
                    writes[:] = w
    return best


def _busy(stream: list) -> dict:
    """Per worker: the chunks' compute intervals; their total and the gaps between them."""
    by: dict = {}
    for task in stream:
        if not str(task["key"]).startswith("safe_chunk"):
            continue
        for ss in task["startstops"]:
            if ss["action"] == "compute":
                by.setdefault(task["worker"], []).append((ss["start"], ss["stop"]))
    busy = sum(b - a for iv in by.values() for a, b in iv)
    gaps = [max(0.0, iv[i + 1][0] - iv[i][1]) for iv in (sorted(v) for v in by.values())
            for i in range(len(iv) - 1)]
    n = sum(len(v) for v in by.values())
    return {"busy_s": busy, "n": n, "gap_ms_mean": 1e3 * float(np.mean(gaps)) if gaps else 0.0}


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _arrays(path: Path) -> dict:
    import zarr

    g = zarr.open_group(path / "results.zarr", mode="r")
    return {k: np.asarray(g[k][:]) for k in ("time_to_63_s", "overshoot_pct")}


def _same(a: dict, b: dict) -> bool:
    return all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def _big(n: int, chunk: int) -> dict:
    """The big study in this (new) process: its driver's peak resident memory."""
    from palpsim.sweep.spec import parse_spec

    tmp = Path(tempfile.mkdtemp(prefix="palpsim-bench-sweep-big-"))
    try:
        _warm()  # the kernels load from the cache (compiled by the parent)
        before = _rss_mib()
        r = _on_cluster(parse_spec(SPEC.format(n=n, chunk=chunk)), tmp, 2, repeat=1)
        return {"big_variants": n, "big_chunk_size": chunk, "big_rss_before_mib": before,
                "big_wall_s": r["wall_s"], "big_rss_after_mib": _rss_mib(),
                "big_failed_chunks": r["run"].failed,
                "big_store_mib": sum(f.stat().st_size for f in tmp.rglob("*")
                                     if f.is_file()) / 2**20}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", type=int, default=8000)
    ap.add_argument("--chunk", type=int, default=400)
    ap.add_argument("--big", type=int, default=100_000)
    ap.add_argument("--big-chunk", type=int, default=2000)
    ap.add_argument("--big-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.big_only:
        print(json.dumps(_big(args.big, args.big_chunk)))
        return

    from palpsim.sweep import ExperimentEvaluation, run_all
    from palpsim.sweep.run import space_of
    from palpsim.sweep.spec import parse_spec

    tmp = Path(tempfile.mkdtemp(prefix="palpsim-bench-sweep-"))
    out: dict = {}
    try:
        spec = parse_spec(SPEC.format(n=args.variants, chunk=args.chunk))
        x = spec.samples()
        _warm()
        t0 = time.perf_counter()
        run_all(space_of(spec), ExperimentEvaluation("force_step", True), x)
        out["inline_one_batch_s"] = time.perf_counter() - t0
        space, ev = space_of(spec), ExperimentEvaluation("force_step", True)
        t0 = time.perf_counter()
        for i0 in range(0, len(x), args.chunk):
            ev(space.configs(x[i0:i0 + args.chunk]), i0, space.seed)
        out["inline_batches_s"] = time.perf_counter() - t0
        out["fastest_alternative_s"] = min(out["inline_one_batch_s"], out["inline_batches_s"])
        from palpsim.sweep import Engine

        out["inline_engine_s"], _ = _timed_study(spec, tmp / "inline", Engine())
        one = _on_cluster(spec, tmp / "w1", 1)
        writes: list = []
        two = _on_cluster(spec, tmp / "w2", 2, writes)
        out.update({"variants": args.variants, "chunk_size": args.chunk,
                    "n_chunks": two["run"].n_chunks,
                    "one_worker_s": one["wall_s"], "two_workers_s": two["wall_s"],
                    "cluster_start_s": two["cluster_start_s"],
                    "driver_cpu_s_two_workers": two["driver_cpu_s"],
                    "speed_up": one["wall_s"] / two["wall_s"],
                    "speed_up_vs_fastest_alternative": out["fastest_alternative_s"]
                    / two["wall_s"]})
        b2 = _busy(two["stream"])
        per_chunk = b2["busy_s"] / b2["n"]
        over = (two["wall_s"] * 2 - b2["busy_s"]) / b2["n"]
        out.update({"chunk_compute_s_mean": per_chunk,
                    "overhead_per_chunk_s": float(over),
                    "overhead_per_chunk_pct": float(100 * over / per_chunk),
                    "worker_gap_between_chunks_ms": b2["gap_ms_mean"],
                    "driver_write_ms_per_chunk": 1e3 * float(np.mean(writes))})
        a, b, c = (_arrays(d) for d in (one["dir"], two["dir"], tmp / "inline"))
        out["identical"] = bool(_same(a, b) and _same(a, c))
        if args.big:
            import subprocess
            import sys

            child = subprocess.run([sys.executable, __file__, "--big-only", "--big",
                                    str(args.big), "--big-chunk", str(args.big_chunk)],
                                   check=True, capture_output=True, text=True)
            out.update(json.loads(child.stdout.strip().splitlines()[-1]))
        out["targets"] = {
            "speed_up >= 1.8": out["speed_up"] >= 1.8,
            "overhead_per_chunk_pct <= 5": out["overhead_per_chunk_pct"] <= 5.0,
            "identical": out["identical"],
            **({"big_rss_after_mib < 1024": out["big_rss_after_mib"] < 1024.0}
               if args.big else {})}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

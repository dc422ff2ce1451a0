"""Studies on a real Dask cluster (scheduler and two workers on 127.0.0.1, started and
stopped here): a worker killed mid-study loses nothing, and the result is identical to
the local run; a study killed mid-run resumes with only the missing chunks."""

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from conftest import spec_text

from palpsim.sweep import Engine
from palpsim.sweep.run import run_sweep
from palpsim.sweep.spec import parse_spec
from palpsim.sweep.store import DONE, ResultStore, open_results

pytestmark = pytest.mark.slow  # starts Dask clusters


BIN = Path(sys.executable).parent
N_CHUNKS = 96
SPEC = spec_text(chunk_size=1, steps=N_CHUNKS // 2)  # one variant per chunk


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_workers(address: str, n: int, timeout_s: float = 120.0) -> None:
    from distributed import Client

    with Client(address, timeout="30s") as c:
        c.wait_for_workers(n, timeout=timeout_s)


@pytest.fixture
def cluster(tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = [open(tmp_path / f"dask{i}.log", "w") for i in range(3)]
    procs = [subprocess.Popen([BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], stdout=logs[0], stderr=logs[0])]
    time.sleep(1.0)
    for i in (1, 2):  # no nanny: a killed worker stays dead
        procs.append(subprocess.Popen(
            [BIN / "dask", "worker", address, "--nthreads", "1", "--no-nanny", "--host",
             "127.0.0.1", "--no-dashboard", "--name", f"w{i}"],
            stdout=logs[i], stderr=logs[i]))
    try:
        _wait_for_workers(address, 2)
        yield address, procs[1:]
    finally:
        for p in procs[::-1]:
            with contextlib.suppress(ProcessLookupError):
                p.terminate()
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(20)
            if p.poll() is None:
                p.kill()
        for f in logs:
            f.close()


def _kernel_compilations() -> dict:
    """In a worker: the closed-loop kernels' signatures and where their code came from
    (numba's cache counters: a hit is machine code loaded from the cache)."""
    from palpsim.simulate.kernel import KERNELS

    return {"signatures": sum(len(k.signatures) for k in KERNELS.values()),
            "cache_hits": sum(sum(k.stats.cache_hits.values()) for k in KERNELS.values()),
            "cache_misses": sum(sum(k.stats.cache_misses.values())
                                for k in KERNELS.values())}


def _done(path: Path) -> int:
    store = ResultStore(path / "results.zarr")
    try:
        return int(np.sum(store.status() == DONE)) if store.exists() else 0
    except Exception:  # noqa: BLE001 -- the store is being created
        return 0


def _identical(a: Path, b: Path) -> None:
    da, db = open_results(a), open_results(b)
    for name in ("time_to_63_s", "overshoot_pct"):
        xr.testing.assert_identical(da[name].load(), db[name].load())


def test_a_worker_killed_mid_study_loses_nothing(cluster, tmp_path):
    address, workers = cluster
    spec = parse_spec(SPEC)
    result: dict = {}

    def study():
        result["run"] = run_sweep(spec, tmp_path / "dask", Engine(scheduler=address))

    t = threading.Thread(target=study)
    t.start()
    deadline = time.monotonic() + 180
    while _done(tmp_path / "dask") < 3 and time.monotonic() < deadline and t.is_alive():
        time.sleep(0.02)
    done_at_kill = _done(tmp_path / "dask")
    workers[0].send_signal(signal.SIGKILL)
    t.join(300)
    assert not t.is_alive()
    run = result["run"]
    assert 3 <= done_at_kill < N_CHUNKS, "the worker was not killed mid-study"
    assert (run.computed, run.failed, run.n_chunks) == (N_CHUNKS, 0, N_CHUNKS)
    assert (ResultStore(tmp_path / "dask" / "results.zarr").status() == DONE).all()
    # the surviving worker ran most chunks with one compiled kernel, not one per task
    import cloudpickle
    from distributed import Client

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers lack tests/
    with Client(address, timeout="30s") as c:
        comp = list(c.run(_kernel_compilations).values())
    assert len(comp) == 1 and comp[0]["signatures"] == 1
    assert comp[0]["cache_hits"] + comp[0]["cache_misses"] == 1
    local = run_sweep(spec, tmp_path / "local", Engine())
    assert local.computed == N_CHUNKS
    _identical(tmp_path / "dask", tmp_path / "local")


def test_a_killed_study_resumes_with_only_the_missing_chunks(write_spec, tmp_path):
    path = write_spec(SPEC)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([BIN / "palpsim", "sweep", str(path), "--out", str(out), "--inline"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + 180
    while _done(out) < 4 and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.01)
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    status = ResultStore(out / "results.zarr").status()
    n_done = int(np.sum(status == DONE))
    assert 4 <= n_done < N_CHUNKS, "the study was not killed mid-run"
    run = run_sweep(parse_spec(SPEC, path.parent), out, Engine())
    assert (run.done_before, run.computed, run.failed) == (n_done, N_CHUNKS - n_done, 0)
    straight = run_sweep(parse_spec(SPEC, path.parent), tmp_path / "straight", Engine())
    assert straight.computed == N_CHUNKS
    _identical(out, tmp_path / "straight")

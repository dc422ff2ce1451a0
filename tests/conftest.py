"""Suite-wide fixtures.

Every loop the tests run in this process (``rt_check``, ``run_backend``, the CLI's
``main``) would write this machine's per-CPU wake-up latency file as root, and a test
killed half-way would leave the CPU polling: the file is a scratch file here, except
for tests marked ``real_cpu_latency``. A test that runs a loop in a subprocess passes
``--cpu-latency-us off``.
"""

from __future__ import annotations

import os
import tempfile

import pytest

# the parts beyond the paper that ``palpsim reproduce`` caches by content: a folder of
# this session's, so that no test reuses what an earlier session computed
os.environ["PALPSIM_STUDY_CACHE"] = tempfile.mkdtemp(prefix="palpsim-studies-")


def pytest_configure(config):
    """Compile the simulation kernels once, side by side, before any test runs: the
    parallel tier's workers (pytest-xdist) then load them from the cache instead of each
    compiling them again (palpsim.simulate.compile; nothing happens when cached)."""
    if hasattr(config, "workerinput"):  # an xdist worker: its controller compiled them
        return
    from palpsim.simulate.compile import ensure_compiled

    ensure_compiled()


@pytest.fixture(autouse=True)
def _scratch_cpu_latency_files(request, tmp_path_factory, monkeypatch):
    if request.node.get_closest_marker("real_cpu_latency"):
        yield None
        return
    from palpsim.runtime import loop as loop_mod

    folder = tmp_path_factory.mktemp("cpu_latency")
    for cpu in range(os.cpu_count() or 1):
        (folder / f"cpu{cpu}").write_text("0")
    pattern = str(folder / "cpu{cpu}")
    monkeypatch.setattr(loop_mod, "CPU_RESUME_LATENCY_PATH", pattern)
    yield folder


@pytest.fixture
def load_bench():
    """``load_bench("rt_wait")``: the script ``bench/rt_wait.py`` as a module (bench/ is
    scripts, not a package), for the tests of its bookkeeping."""
    import importlib.util
    from pathlib import Path

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "bench" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load

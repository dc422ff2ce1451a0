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


SERVER_FIXTURES = {"server", "server3", "server_exam"}
"""tests/ui/conftest.py's trainer servers: a module that uses one waits on a real server."""


def _module_weight(items) -> int:
    """0 for a module of browser tests or one on a trainer server, 1 for other slow ones,
    2 for the rest."""
    marks = {m.name for it in items for m in it.iter_markers()}
    uses = {f for it in items for f in getattr(it, "fixturenames", ())}
    return 0 if "browser" in marks or uses & SERVER_FIXTURES else 1 if "slow" in marks else 2


def pytest_collection_modifyitems(config, items):
    """The longest modules first (browser or server, then slow, then the rest; each module's tests
    in their order): the parallel tier hands out whole modules (--dist loadfile), and the
    short ones at the end fill the workers evenly instead of one long module finishing
    alone."""
    modules: dict = {}
    for it in items:
        modules.setdefault(it.nodeid.split("::")[0], []).append(it)
    order = sorted(modules.values(), key=_module_weight)  # stable: the file order within
    items[:] = [it for group in order for it in group]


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

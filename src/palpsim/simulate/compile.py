"""Compile the simulation kernels ahead of a run, side by side, and say so.

numba compiles a kernel the first time it is called and keeps the machine code in
its cache (``NUMBA_CACHE_DIR``, keyed by the kernels' sources in
:mod:`palpsim`'s ``__init__``). A cold first call of the closed-loop kernel takes
about 25 s on this project's reference machine, silently. :func:`ensure_compiled`
instead compiles the kernels a command needs, each in a process of its own (as many
side by side as there are cores), before the command starts, with a progress bar
("compiling the simulation kernels, first run only: 3/5"); later runs find them in the
cache and print nothing.

Each task compiles by running the real code path on a tiny input (two controller
ticks), so the compiled signature is exactly the one a run uses. A finished task
leaves a stamp file in the cache folder; a task whose stamp is there is not run
again. Under ``NUMBA_DISABLE_JIT=1`` nothing is compiled.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable
from pathlib import Path

# task name -> what it compiles (in the order they are started: the paper's first)
TASKS = {
    "closed_loop_small": "closed loop, one device",
    "closed_loop_batch": "closed loop, a batch of variants",
    "controller_step": "the controller's real-time step",
    "closed_loop_small_series": "closed loop with the silicone breast model, one device",
    "closed_loop_batch_series": "closed loop with the silicone breast model, a batch",
}
ALL = tuple(TASKS)
RIGID = ("closed_loop_small", "closed_loop_batch")
"""The closed loop on the rigid contact (the paper's device): simulations and studies."""
CLOSED_LOOP = tuple(t for t in TASKS if t.startswith("closed_loop_"))
"""Every closed-loop kernel: the studies that put the silicone in series too."""
RUNTIME = RIGID + ("controller_step",)
"""The real-time loop: the simulated device and the controller's step."""

DESCRIPTION = "compiling the simulation kernels, first run only"


def cache_dir() -> Path:
    """numba's cache folder for this code (``palpsim/__init__`` sets it)."""
    return Path(os.environ["NUMBA_CACHE_DIR"])


def jit_disabled() -> bool:
    """``NUMBA_DISABLE_JIT`` set in the environment (read here, without importing numba)."""
    return os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")


def _stamp(name: str) -> Path:
    return cache_dir() / f"compiled-{name}.stamp"


def missing(tasks: Iterable[str] = ALL) -> list[str]:
    """The tasks among ``tasks`` whose kernels are not in the cache yet."""
    out = []
    for t in tasks:
        if t not in TASKS:
            raise ValueError(f"unknown compile task {t!r} ({', '.join(TASKS)})")
        if not _stamp(t).exists():
            out.append(t)
    return out


def _tiny_run(n_var: int, series: bool) -> None:
    from ..params import in_series, preset
    from .run import ClosedLoopRun

    cfg = in_series(preset()) if series else preset()
    run = ClosedLoopRun([cfg] * n_var, 2 * cfg.controller.control_period_s)
    run.run()


def _controller_step() -> None:
    from ..control import ForceController
    from ..messages import Measurement
    from ..params import preset

    cfg = preset()
    ctl = ForceController(cfg)
    meas = Measurement(cfg.n_axes)
    meas.data[:] = 0.0
    meas.data[:2] = cfg.pneumatic.atmospheric_pressure_pa  # both chambers vented
    ctl.step(meas)
    ctl.prime()


def run_task(name: str) -> str:
    """Compile the kernels of task ``name`` in this process (into the cache) and stamp
    it; returns ``name``."""
    if name not in TASKS:
        raise ValueError(f"unknown compile task {name!r}")
    if name.startswith("closed_loop_"):
        _tiny_run(1 if "small" in name else 4, name.endswith("_series"))
    else:
        _controller_step()
    p = _stamp(name)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(f"{time.strftime('%Y-%m-%dT%H:%M:%S')}\n", encoding="utf-8")
    except OSError as exc:  # a cache folder that cannot be written: compiled, not kept
        print(f"palpsim: the kernel cache {p.parent} cannot be written ({exc}); the "
              "kernels compile again in every run", file=sys.stderr)
    return name


class Compilation:
    """The compile processes of :func:`start` (``python -m palpsim.simulate.compile
    TASK``, at most ``workers`` at a time): :meth:`wait` for them with the progress
    bar, or :meth:`cancel` them."""

    def __init__(self, tasks: list[str], workers: int, stream):
        from .._progress import count_bar

        self.tasks = tasks
        self._workers = workers
        self._bar = count_bar(DESCRIPTION, len(tasks), unit="kernel", file=stream)
        self._queue = list(tasks)
        self._running: dict[str, tuple] = {}
        self._fill()

    def _fill(self) -> None:
        import subprocess
        import tempfile

        while self._queue and len(self._running) < self._workers:
            name = self._queue.pop(0)
            log = tempfile.TemporaryFile()
            proc = subprocess.Popen([sys.executable, "-m", "palpsim.simulate.compile", name],
                                    stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL)
            self._running[name] = (proc, log)

    def wait(self) -> None:
        """Block until every task is compiled (the bar's clock ticks every second);
        RuntimeError naming a task that failed, with the end of its output."""
        try:
            while self._running:
                time.sleep(1.0)
                for name, (proc, log) in list(self._running.items()):
                    rc = proc.poll()
                    if rc is None:
                        continue
                    del self._running[name]
                    log.seek(0)
                    text = log.read().decode(errors="replace").strip()
                    log.close()
                    if rc != 0:
                        what = TASKS.get(name, name)
                        raise RuntimeError(f"compiling the kernels of {what!r} failed "
                                           f"(exit {rc}): {text[-2000:]}")
                    self._bar.update(1)
                self._fill()
                self._bar.refresh()
        finally:
            self.cancel()

    def cancel(self) -> None:
        """Stop the processes still compiling (their kernels compile again later)."""
        self._queue.clear()
        for proc, log in self._running.values():
            proc.kill()
            proc.wait()
            log.close()
        self._running.clear()
        self._bar.close()


def start(tasks: Iterable[str] = ALL, workers: int | None = None,
          stream=None) -> Compilation | None:
    """Start compiling the tasks among ``tasks`` that are not cached (None when there
    are none, or when the compiler is disabled); the bar is shown at once."""
    if jit_disabled():
        return None
    todo = missing(tasks)
    if not todo:
        return None
    n = workers or min(len(todo), os.cpu_count() or 1)
    return Compilation(todo, max(1, n), sys.stderr if stream is None else stream)


def ensure_compiled(tasks: Iterable[str] = ALL, workers: int | None = None,
                    stream=None) -> list[str]:
    """Compile the tasks among ``tasks`` that are not cached, side by side on
    ``workers`` processes (default: one per core), with a progress bar on ``stream``
    (stderr); returns the tasks compiled (empty when all were cached)."""
    c = start(tasks, workers, stream)
    if c is None:
        return []
    c.wait()
    return c.tasks


if __name__ == "__main__":  # a compile process of Compilation
    for arg in sys.argv[1:]:
        run_task(arg)

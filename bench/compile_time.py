"""The cold compile of the simulation kernels: per kernel, and all side by side.

    python bench/compile_time.py [--json]

Each compile task of :mod:`palpsim.simulate.compile` is run alone in a process of its
own with an empty numba cache folder (``NUMBA_CACHE_DIR``): its whole cold cost, the
helpers it calls included. Then every task together as a command starts them
(:func:`palpsim.simulate.compile.ensure_compiled`: one process per core, from one empty
cache folder), and a warm start (everything cached: what a second run pays).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def _run(code_or_task: list[str], cache: str) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    t0 = time.perf_counter()
    subprocess.check_call([sys.executable, *code_or_task], env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    from palpsim.simulate.compile import TASKS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print only the JSON")
    a = ap.parse_args()
    say = (lambda s: None) if a.json else (lambda s: print(s, file=sys.stderr, flush=True))
    res: dict = {"cores": os.cpu_count(), "alone_s": {}}
    for name, what in TASKS.items():
        with tempfile.TemporaryDirectory() as cache:
            s = _run(["-m", "palpsim.simulate.compile", name], cache)
        res["alone_s"][name] = round(s, 1)
        say(f"{name:28s} {s:6.1f} s alone, from an empty cache ({what})")
    ensure = ["-c", "from palpsim.simulate.compile import ensure_compiled; ensure_compiled()"]
    with tempfile.TemporaryDirectory() as cache:
        res["all_side_by_side_s"] = round(_run(ensure, cache), 1)
        res["warm_s"] = round(_run(ensure, cache), 2)
    say(f"all {len(TASKS)} side by side: {res['all_side_by_side_s']:.1f} s; "
        f"warm (cached): {res['warm_s']:.2f} s")
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

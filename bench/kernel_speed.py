"""Closed-loop kernel speed: single-run real-time factor and batch throughput.

    python bench/kernel_speed.py [--single-s 20] [--batch 1000] [--batch-s 1]

Prints the real-time factor of one ``simulate`` run (simulated s per wall s)
and the variant-seconds per wall second of a ``simulate_batch`` of identical
variants without recording (divide by the cores used; the kernel is
single-threaded). The first call of each compiles or loads the cache and is not
timed.
"""

from __future__ import annotations

import argparse
import time

from palpsim.params import preset
from palpsim.simulate.run import simulate, simulate_batch


def single_rtf(duration_s: float = 20.0, repeats: int = 3) -> float:
    cfg = preset()
    simulate(cfg, 0.1, settle_s=0)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(cfg, duration_s, settle_s=0)
        best = min(best, time.perf_counter() - t0)
    return duration_s / best


def batch_throughput(n_var: int = 1000, duration_s: float = 1.0, repeats: int = 2) -> float:
    cfg = preset()
    cfgs = [cfg] * n_var
    simulate_batch(cfgs[:2], 0.05, record=False)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate_batch(cfgs, duration_s, record=False)
        best = min(best, time.perf_counter() - t0)
    return n_var * duration_s / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--single-s", type=float, default=20.0)
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--batch-s", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    print(f"single run   real-time factor  {single_rtf(a.single_s, a.repeats):8.0f} x")
    thr = batch_throughput(a.batch, a.batch_s, a.repeats)
    print(f"batch {a.batch:5d}   variant-s per s   {thr:8.0f} (one core)")


if __name__ == "__main__":
    main()

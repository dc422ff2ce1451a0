"""Closed-loop kernel speed: single-run real-time factor and batch throughput.

    python bench/kernel_speed.py [--single-s 20] [--batch 1000] [--batch-s 1]

Like the closed-loop keys of ``palpsim bench`` (palpsim.bench), with fewer trials and
identical variants, and without the python-control comparison, the accuracy and the
cold start: the closed loop alone (inputs and noise prepared) and end to end
(``simulate`` / ``simulate_batch``).
"""

from __future__ import annotations

import argparse

from palpsim.bench import _best_of, _time_closed_loop
from palpsim.params import preset
from palpsim.simulate.run import ClosedLoopRun, simulate, simulate_batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--single-s", type=float, default=20.0)
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--batch-s", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    cfg = preset()
    simulate(cfg, 0.05, settle_s=0)
    loop, _ = _time_closed_loop(lambda: ClosedLoopRun([cfg], a.single_s), a.repeats)
    e2e = _best_of(lambda: simulate(cfg, a.single_s, settle_s=0), a.repeats)
    print(f"single run   real-time factor  {a.single_s / loop:8.0f} x  "
          f"(end to end {a.single_s / e2e:.0f} x)")
    cfgs = [cfg] * a.batch
    simulate_batch(cfgs[:2], 0.05, record=False)
    loop, _ = _time_closed_loop(lambda: ClosedLoopRun(cfgs, a.batch_s, record=False),
                                a.repeats)
    e2e = _best_of(lambda: simulate_batch(cfgs, a.batch_s, record=False), a.repeats)
    print(f"batch {a.batch:5d}   variant-s per s   {a.batch * a.batch_s / loop:8.0f} (one core; "
          f"end to end {a.batch * a.batch_s / e2e:.0f})")


if __name__ == "__main__":
    main()

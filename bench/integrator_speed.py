"""The cost of the plant's integration, side by side in one run, as JSON:
python bench/integrator_speed.py [--candidates etdrk4:1,rk4:1,rk4:0.125] [--rounds 2]

For each candidate (integrator:step_ms) and round, the two closed-loop keys of
``palpsim bench`` on the preset: ``hifi_single_rtf`` (one device for 20 s, best of 15
trials) and ``hifi_batch_variant_s_per_s_per_core`` (1000 variants, moving mass +-20 %,
1 s, best of 7), with their medians. The candidates alternate within each round, so a
slow phase of the host touches them alike. A candidate outside RK4's region (RK4 at
1 ms, whose chamber mode is unstable in the laminar band) is timed all the same: its
speed is what the exponential step is measured against (docs/simulation.md).
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--candidates", default="etdrk4:1,rk4:1,rk4:0.125")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    import palpsim.simulate.stability as stability

    stability.check_plant_step = lambda cfg: None  # time steps the check would refuse
    from palpsim.bench import bench_hifi_batch, bench_hifi_single
    from palpsim.experiments.accuracy import with_plant_step
    from palpsim.params import preset

    cands = [(c.split(":")[0], float(c.split(":")[1]) * 1e-3)
             for c in args.candidates.split(",")]
    out: dict = {}
    for rnd in range(args.rounds):
        for integ, h in cands:
            cfg = with_plant_step(preset(), h, integ)
            a = bench_hifi_single(cfg, 20.0, lambda s: None)
            b = bench_hifi_batch(cfg, 1000, 1.0, lambda s: None)
            row = {k: v for k, v in {**a, **b}.items() if k.startswith("hifi_")
                   and "end_to_end" not in k}
            out.setdefault(f"{integ} {h * 1e3:g} ms", []).append(row)
            print(f"round {rnd}, {integ} {h * 1e3:g} ms: single "
                  f"{row['hifi_single_rtf']:.0f}x, batch "
                  f"{row['hifi_batch_variant_s_per_s_per_core']:.0f} variant-s/s", flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

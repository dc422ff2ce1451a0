"""The 1 kHz loop's timing side by side: how the loop waits for each deadline.

    python bench/rt_wait.py [ROUNDS] [--json]

Runs ``palpsim rt-check --rate 1000 --duration 5 --json`` as the user would, one fresh
process per run, in rounds: each round runs the configurations in turn (the host's
noise drifts over minutes, so they are compared round by round, not one
configuration's runs after the other's):

- ``halting``: ``--cpu-latency-us off --prime-us off``, the idle CPUs may halt and the
  controller is not primed (the defaults before issue 14);
- ``unprimed``: ``--prime-us off``, the loop's CPU polls when idle, no priming;
- ``default``: the defaults, the loop's CPU polls and the controller is primed 40 us
  before each deadline;
- each of them again with ``--record``, right after the run without it (issue 14's
  "misses no more slots than the same command without recording run right before it").

Prints one line per run (stderr) and tables of the medians and worst values of the
controller step's p99 and p50, the priming call's p99, the period error's p99, the
lateness's p99 and max and the missed slots (docs/runtime.md); with ``--json`` stdout
is one JSON document instead.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from statistics import median

BASE = (("halting", ["--cpu-latency-us", "off", "--prime-us", "off"]),
        ("unprimed", ["--prime-us", "off"]),
        ("default", []))
CONFIGS = tuple((name + (" --record" if record else ""), extra, record)
                for name, extra in BASE for record in (False, True))
KEYS = (("controller_step_us", "controller step p99 (us)"),
        ("controller_step_us_p50", "controller step p50 (us)"),
        ("prime_us_p99", "priming call p99 (us)"),
        ("p99_period_error_us", "period error p99 (us)"),
        ("p99_lateness_us", "lateness p99 (us)"),
        ("max_lateness_us", "lateness max (us)"),
        ("missed_slots", "missed slots"))
STEP_TARGET_US = 5.0  # issue 14: the controller step in the loop <= 5 us p99


def _spread(values: list) -> dict:
    """Median and worst of a measure over the runs (None where no run had it: NaN, as
    ``prime_us_p99`` of a run that was not primed)."""
    have = [v for v in values if v is not None and v == v]
    return {"median": median(have) if have else None, "worst": max(have) if have else None,
            "runs": [v if v is not None and v == v else None for v in values]}


def one_run(extra: list[str], record: bool, folder: str) -> dict:
    palpsim = os.path.join(os.path.dirname(sys.executable), "palpsim")
    cmd = [palpsim, "rt-check", "--rate", "1000", "--duration", "5", "--json", *extra]
    if record:
        path = os.path.join(folder, "run.h5")
        if os.path.exists(path):
            os.remove(path)
        cmd += ["--record", path]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode not in (0, 1):  # 1: a fault ended the run; it is reported, not hidden
        raise RuntimeError(f"{' '.join(cmd)} exited {out.returncode}: {out.stderr[-2000:]}")
    return json.loads(out.stdout)


def main(argv: list[str]) -> dict:
    rounds = int(next((a for a in argv if a.isdigit()), 4))
    out = sys.stderr if "--json" in argv else sys.stdout
    runs: dict[str, list[dict]] = {name: [] for name, _, _ in CONFIGS}
    with tempfile.TemporaryDirectory() as folder:
        for r in range(rounds):
            for name, extra, record in CONFIGS:
                res = one_run(extra, record, folder)
                runs[name].append(res)
                print(f"round {r + 1}/{rounds} {name:17s} step p50/p99 "
                      f"{res['controller_step_us_p50']:.2f}/{res['controller_step_us']:.2f} us, "
                      f"period error p99 {res['p99_period_error_us']:.1f} us, "
                      f"missed {res['missed_slots']}, cpu_latency_us {res['cpu_latency_us']}"
                      + ("" if res["prime_us_p99"] is None else
                         f", prime p99 {res['prime_us_p99']:.1f} us")
                      + (f", FAULT {res['fault']}" if res.get("fault") else ""),
                      file=sys.stderr, flush=True)
    summary = {}
    for name, _, _ in CONFIGS:
        rows = runs[name]
        summary[name] = {k: _spread([x[k] for x in rows]) for k, _ in KEYS}
        summary[name]["step_p99_at_most_target"] = sum(
            x["controller_step_us"] <= STEP_TARGET_US for x in rows)
        summary[name]["runs"] = len(rows)
    names = [name for name, _ in BASE]
    for rec in ("", " --record"):
        cols = [summary[name + rec] for name in names]
        print(f"\nrt-check{rec}: {rounds} rounds, median [worst]", file=out)
        print("| measure | " + " | ".join(names) + " |\n" + "|---" * (len(names) + 1) + "|",
              file=out)
        for k, label in KEYS:
            print(f"| {label} | " + " | ".join(
                "-" if c[k]["median"] is None else f"{c[k]['median']:.2f} [{c[k]['worst']:.2f}]"
                for c in cols) + " |", file=out)
        print(f"| runs with step p99 <= {STEP_TARGET_US:g} us | " + " | ".join(
            f"{c['step_p99_at_most_target']}/{c['runs']}" for c in cols) + " |", file=out)
    for name in names:
        pairs = list(zip(runs[name], runs[name + " --record"]))
        ok = sum(b["missed_slots"] <= a["missed_slots"] for a, b in pairs)
        print(f"{name}: the recorded run missed no more slots than the run right before it "
              f"in {ok}/{len(pairs)} rounds", file=out)
    return summary


if __name__ == "__main__":
    result = main(sys.argv[1:])
    if "--json" in sys.argv:
        print(json.dumps(result, indent=2))

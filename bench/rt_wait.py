"""The 1 kHz loop's timing side by side, with and without the CPU latency request.

    python bench/rt_wait.py [ROUNDS] [--json]

Runs ``palpsim rt-check --rate 1000 --duration 5 --json`` as the user would, one fresh
process per run, in rounds: each round runs the four configurations in turn (the
host's noise drifts over minutes, so they are compared round by round, not one
configuration's runs after the other's):

- ``halting``: ``--cpu-latency-us off``, the idle CPUs may halt (the former default);
- ``default``: the default, idle CPUs poll (``--cpu-latency-us 0``);
- each of them again with ``--record``, right after the run without it (issue 14's
  "misses no more slots than the same command without recording run right before it").

Prints one line per run (stderr) and tables of the medians and worst values of the
controller step's p99, the period error's p99 and the missed slots (docs/runtime.md);
with ``--json`` stdout is one JSON document instead of the tables.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from statistics import median

CONFIGS = (("halting", ["--cpu-latency-us", "off"], False),
           ("halting --record", ["--cpu-latency-us", "off"], True),
           ("default", [], False),
           ("default --record", [], True))
KEYS = (("controller_step_us", "controller step p99 (us)"),
        ("controller_step_us_p50", "controller step p50 (us)"),
        ("p99_period_error_us", "period error p99 (us)"),
        ("missed_slots", "missed slots"))
STEP_TARGET_US = 5.0  # issue 14: the controller step in the loop <= 5 us p99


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
                      + (f", FAULT {res['fault']}" if res.get("fault") else ""),
                      file=sys.stderr, flush=True)
    summary = {}
    for name, _, _ in CONFIGS:
        rows = runs[name]
        summary[name] = {k: {"median": median(x[k] for x in rows), "worst": max(x[k] for x in rows),
                             "runs": [x[k] for x in rows]} for k, _ in KEYS}
        summary[name]["step_p99_at_most_target"] = sum(
            x["controller_step_us"] <= STEP_TARGET_US for x in rows)
        summary[name]["runs"] = len(rows)
    for rec in ("", " --record"):
        base, new = summary["halting" + rec], summary["default" + rec]
        print(f"\nrt-check{rec or ''}: halting idle (off) against polling idle (default), "
              f"{rounds} rounds, median [worst]", file=out)
        print("| measure | halting | default |\n|---|---|---|", file=out)
        for k, label in KEYS:
            print(f"| {label} | {base[k]['median']:.2f} [{base[k]['worst']:.2f}] | "
                  f"{new[k]['median']:.2f} [{new[k]['worst']:.2f}] |", file=out)
        print(f"| runs with step p99 <= {STEP_TARGET_US:g} us | "
              f"{base['step_p99_at_most_target']}/{base['runs']} | "
              f"{new['step_p99_at_most_target']}/{new['runs']} |", file=out)
    for name in ("halting", "default"):
        pairs = list(zip(runs[name], runs[name + " --record"]))
        ok = sum(b["missed_slots"] <= a["missed_slots"] for a, b in pairs)
        print(f"{name}: the recorded run missed no more slots than the run right before it "
              f"in {ok}/{len(pairs)} rounds", file=out)
    return summary


if __name__ == "__main__":
    result = main(sys.argv[1:])
    if "--json" in sys.argv:
        print(json.dumps(result, indent=2))

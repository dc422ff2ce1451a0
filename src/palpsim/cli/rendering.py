"""CLI: ``palpsim rendering-compare`` (the lump-rendering methods side by side)."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import add_config_argument, config_of, exclusive, output_dir


def register(sub) -> None:
    p = sub.add_parser(
        "rendering-compare",
        help="compare the lump-rendering methods (paper, damped, passivity, coupling) at "
             "5 ms and 1 kHz on the simulated device: stiffness limits, felt stiffness, "
             "lump trace, free space, Z-width map (beyond the paper)")
    p.add_argument("--out", default="out/rendering", metavar="DIR",
                   help="output folder for report.md, rendering.json and figures "
                        "(default: %(default)s)")
    p.add_argument("--quick", action="store_true",
                   help="coarse grid and short runs (smoke check, about 20 s)")
    p.add_argument("--json", action="store_true",
                   help='print {"rows": [...]} (one row per method and rate) on stdout')
    add_config_argument(p, "configuration TOML (default: the paper preset); its controller "
                           "period is replaced by each compared rate, its [rendering] "
                           "damping and coupling values by the design rule's at that rate, "
                           "and every method is compared whatever its rendering.method")
    p.set_defaults(func=cmd_rendering_compare)


def cmd_rendering_compare(args) -> int:
    from ..report.rendering import run_with_progress_bar, write

    out = output_dir(args.out, "--out")
    cfg = config_of(args)
    with exclusive(out, "--out"):
        doc = run_with_progress_bar(cfg, args.quick)
        report = write(doc, out)
    if args.json:
        print(json.dumps({"rows": doc["rows"]}, indent=1))
        return 0
    for r in doc["rows"]:
        k = r["max_stable_stiffness_n_per_mm"]
        bound = ">= " if r["max_stable_is_lower_bound"] else ""
        felt = r["felt_stiffness_error_pct"]
        felt_s = "unstable" if felt is None else f"{felt:+.1f} %"
        print(f"{r['method']:9s} {r['control_period_s'] * 1e3:g} ms: stable to {bound}{k:.2f} "
              f"N/mm; at {r['evaluated_stiffness_n_per_mm']:g} N/mm felt {felt_s}, trace "
              f"{'stable' if r['trace_stable'] else 'unstable'}, radius error "
              f"{r['trace_radius_error_mm']:.2f} mm; free space "
              f"{r['free_space_resistance_n']:.2f} N resistance")
    met = [v["method"] for v in doc["verdicts"] if v["all_met"]]
    print(f"every target met by: {', '.join(met) if met else 'no method'} "
          f"(see {Path(report)})")
    return 0

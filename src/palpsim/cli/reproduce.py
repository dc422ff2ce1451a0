"""CLI: ``palpsim reproduce`` (the paper's experiments and the report)."""

from __future__ import annotations

from pathlib import Path

from ._common import add_config_argument, bounded, config_of, exclusive, output_dir


def register(sub) -> None:
    from ..experiments.registry import EXPERIMENTS

    p = sub.add_parser("reproduce", help="run the paper's experiments and write the report "
                                         "(index.html, report.md, metrics.json, figures)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quick", action="store_true",
                   help="shortened runs (smoke check; metrics not comparable with the paper)")
    p.add_argument("--only", metavar="NAME",
                   help=f"run one experiment: {', '.join(EXPERIMENTS)}")
    add_config_argument(p, "configuration TOML for every experiment")
    add_study_arguments(p)
    p.set_defaults(func=cmd_reproduce)


def add_study_arguments(p) -> None:
    """``--paper-only``, ``--workers`` and ``--no-cache`` (``reproduce`` and ``demo``)."""
    p.add_argument("--paper-only", action="store_true",
                   help="the paper's experiments only, not the parts beyond the paper")
    p.add_argument("--workers", type=bounded(1, 512, integer=True), default=None, metavar="N",
                   help="local worker processes for the parts beyond the paper (default: "
                        "one per core; 1: in this process)")
    p.add_argument("--no-cache", action="store_true",
                   help="run the parts beyond the paper again even if this code has "
                        "computed them for this configuration before")


def cmd_reproduce(args) -> int:
    from ..experiments.registry import get
    from ..report.reproduce import run_with_progress_bar

    if args.only:
        get(args.only)  # unknown name -> ParameterError before any work
    out = output_dir(args.out, "--out")
    cfg = config_of(args)
    with exclusive(out, "--out"):
        doc = run_with_progress_bar(out, args.quick, args.only, cfg, args.paper_only,
                                    args.workers, not args.no_cache)
    rows = doc["rows"]
    v = [r["verdict"] for r in rows]
    print(f"{len(rows)} metrics against the paper: {v.count('agrees')} agree, "
          f"{v.count('differs')} differ, {v.count('n/a')} have no "
          f"paper value ({doc['elapsed_s']:.1f} s)")
    bp = doc.get("beyond_the_paper")
    if bp is not None:
        reused = bp["from_cache"]
        print(f"beyond the paper: {', '.join(k for k in bp if k != 'from_cache')}"
              + (f" (reused from the cache: {', '.join(reused)}; --no-cache runs them again)"
                 if reused else "") + f"; the paper's experiments took "
              f"{doc['paper_elapsed_s']:.1f} s")
    print(f"report: {Path(args.out) / 'index.html'}")
    return 0

"""CLI: ``palpsim calibrate``."""

from __future__ import annotations

from ._common import SEED, bounded, exclusive, output_dir


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="fit the unstated design values on Figs. 7-8, predict "
                                         "Figs. 9-11, bisect the stiffness limit, Monte Carlo "
                                         "over the assumed values; writes a configuration TOML "
                                         "and a report")
    p.add_argument("--targets", metavar="FILE",
                   help="targets TOML (default: the shipped takaiwa2014 targets)")
    p.add_argument("--out", default="out/calibrate", metavar="DIR",
                   help="output folder (default out/calibrate)")
    p.add_argument("--draws", type=bounded(0, 100_000, integer=True), default=500,
                   metavar="N",
                   help="Monte Carlo draws over the assumed values (default 500; 0: none)")
    p.add_argument("--seed", type=bounded(*SEED, integer=True), default=None,
                   metavar="S",
                   help="seed of the search and the draws (default: the targets file's)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=bounded(1, 512, integer=True), metavar="N",
                       help="run the fit's population (one chunk per worker: the same "
                            "numbers) and the Monte Carlo's draws in chunks on N local "
                            "worker processes (default: in this process, one batch)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="the same on this Dask cluster")
    p.add_argument("--chunk", type=bounded(1, 100_000, integer=True), default=50, metavar="N",
                   help="draws per chunk with --workers or --scheduler (default 50); the "
                        "limit search refines each chunk in sub-batches, so its noise, and "
                        "only its, depends on the chunk size")
    p.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args) -> int:
    from .._progress import new_bar, set_fraction
    from ..calibration.run import calibrate, write_report
    from ..sweep import Engine
    from ..targets import load_targets

    out = output_dir(args.out, "--out")
    targets = load_targets(args.targets)
    bars = {}

    def progress(stage, f):
        b = bars.get(stage)
        if b is None:
            for o in bars.values():
                o.close()
            b = bars[stage] = new_bar(f"calibrate: {stage}")
        set_fraction(b, f)

    with exclusive(out, "--out"):
        if args.workers or args.scheduler:
            engine = Engine(workers=args.workers, scheduler=args.scheduler)
            with engine.session():
                rep = calibrate(targets, args.draws, args.seed, progress, engine=engine,
                                chunk_size=args.chunk)
        else:
            rep = calibrate(targets, args.draws, args.seed, progress)
        for b in bars.values():
            b.close()
        doc = write_report(rep, targets, out)
    for k, v in doc["fitted"].items():
        print(f"fitted {k} = {v['value']:.5g} +- {v['std']:.2g}"
              + ("" if v["identified"] else " (unidentified by the fit targets)"))
    n_ok = sum(r["holds"] for r in rep.predict_rows)
    print(f"predicted targets holding: {n_ok} of {len(rep.predict_rows)}; stiffness limit "
          f"{doc['simulated_max_stable_stiffness_n_per_mm']:.3g} N/mm simulated, "
          f"{doc['linear_max_stable_stiffness_n_per_mm']:.3g} N/mm linear")
    print(f"configuration: {out / 'calibrated.toml'}; report: {out / 'report.md'}")
    return 0

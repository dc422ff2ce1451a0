"""CLI: ``palpsim sweep SPEC.toml`` (parameter studies, local or on a Dask cluster)."""

from __future__ import annotations

import json
import sys

from ._common import bounded, exclusive, output_dir


def register(sub) -> None:
    text = ("run a parameter study from a TOML spec (grid, list, random, quasi-random, "
            "Sobol' or Morris sampling of configuration values; an experiment or the "
            "stiffness limit per variant): chunks of variants on local processes or a "
            "Dask cluster, results in a resumable labelled Zarr dataset, a report with "
            "maps and sensitivity indices")
    p = sub.add_parser("sweep", help=text, description=text[0].upper() + text[1:])
    p.add_argument("spec", metavar="SPEC.toml", help="the study's spec (docs/sweep.md)")
    p.add_argument("--out", default="out/sweep", metavar="DIR",
                   help="output folder: results.zarr, report.md, report.json, map_*.png "
                        "(default: %(default)s); a spec run again into it computes only the "
                        "chunks not done")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=bounded(1, 512, integer=True), metavar="N",
                       help="local worker processes (default: one per core)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="run the chunks on this Dask cluster instead")
    where.add_argument("--inline", action="store_true",
                       help="run the chunks one after the other in this process")
    p.add_argument("--overwrite", action="store_true",
                   help="discard results of another spec in --out instead of refusing")
    p.add_argument("--json", action="store_true", help="print the run's summary as JSON")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args) -> int:
    from tqdm import tqdm

    from .._progress import BAR_FORMAT
    from ..sweep.analysis import write_report
    from ..sweep.engine import Engine, default_workers
    from ..sweep.run import run_sweep
    from ..sweep.spec import load_spec, n_variants

    spec = load_spec(args.spec)  # every spec error before anything starts
    out = output_dir(args.out, "--out")
    if args.inline:
        engine = Engine(inline=True)
    elif args.scheduler:
        engine = Engine(scheduler=args.scheduler)
    else:
        engine = Engine(workers=args.workers or default_workers())
    with exclusive(out, "--out"):
        bar = tqdm(total=1, desc="sweep", unit="chunk", file=sys.stderr,
                   bar_format=BAR_FORMAT.replace("{bar}|", "{bar}| {n_fmt}/{total_fmt}"))

        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.n = done
            bar.refresh()

        with bar:
            run = run_sweep(spec, out, engine, overwrite=args.overwrite, progress=progress)
        doc = write_report(out, run)
    summary = {"store": str(run.store), "n_variants": n_variants(spec),
               "n_chunks": run.n_chunks, "computed": run.computed,
               "done_before": run.done_before, "failed": run.failed,
               "elapsed_s": run.elapsed_s, "where": run.where,
               "report": str(out / "report.md")}
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0 if not doc["errors"] else 1
    print(f"{summary['n_variants']} variants in {run.n_chunks} chunks on {run.where}: "
          f"{run.computed} computed, {run.done_before} done before, {run.failed} failed "
          f"({run.elapsed_s:.1f} s)")
    for e in doc["errors"]:
        print(f"  chunk {e['chunk']} failed: {e['error']}")
    print(f"results: {run.store}\nreport: {out / 'report.md'}")
    return 0 if not doc["errors"] else 1

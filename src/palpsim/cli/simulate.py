"""CLI: ``palpsim simulate``, ``palpsim bench`` and ``palpsim demo``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ._common import (
    DURATION_S,
    SEED,
    add_axes_argument,
    add_config_argument,
    add_rendering_argument,
    bounded,
    config_of,
    output_dir,
)


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run one closed-loop simulation on the simulated device")
    add_config_argument(p)
    add_rendering_argument(p)
    add_axes_argument(p)
    p.add_argument("--scenario", metavar="FILE",
                   help="scenario TOML: operator, tissue, reference (default: trace the "
                        "paper's lump; with --axes 3 press over a deep carcinoma)")
    p.add_argument("--duration", type=bounded(*DURATION_S, low_open=True),
                   metavar="S", help="override the scenario duration")
    p.add_argument("--out", default="out/simulate", metavar="DIR",
                   help="output folder (recording.h5, figure.png)")
    p.add_argument("--seed", type=bounded(*SEED, integer=True), help="sensor noise seed")
    p.set_defaults(func=cmd_simulate)

    b = sub.add_parser("bench", help="speed benchmark of the simulation kernels")
    b.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_config_argument(b)
    b.add_argument("--variants", type=bounded(1, 100_000, integer=True), default=1000,
                   help="batch size (default 1000)")
    b.set_defaults(func=cmd_bench)

    d = sub.add_parser("demo", help="the main job: reproduce the paper on the simulated device "
                                       "(README's make demo)")
    d.add_argument("--out", default="out/demo", metavar="DIR")
    add_config_argument(d)
    from .reproduce import add_study_arguments

    add_study_arguments(d)
    d.set_defaults(func=cmd_demo)


def cmd_simulate(args) -> int:
    from ..params import ParameterError
    from ..report.figures import plot_recording
    from ..simulate.run import simulate
    from ..simulate.scenario import default_scenario, load_scenario

    output_dir(args.out, "--out")
    cfg = config_of(args)
    sc = load_scenario(args.scenario, cfg.n_axes) if args.scenario else \
        default_scenario(cfg.n_axes)
    duration = args.duration if args.duration is not None else sc.duration_s
    if not duration > 0:
        raise ParameterError(f"--duration: must be > 0, got {duration!r}")
    if sc.tissue is not None:
        sc.tissue.validate_workspace(cfg.cylinder.stroke_m / 2, cfg.n_axes)
        sc.tissue.check_stiffness(cfg.controller.max_stiffness_n_per_m)
    from tqdm import tqdm

    with tqdm(total=100, desc="simulate", unit="%", file=sys.stderr,
              disable=not sys.stderr.isatty()) as bar:
        def progress(f):
            bar.n = round(100 * f)
            bar.refresh()

        rec = simulate(cfg, duration, sc.operator, sc.tissue,
                       force_reference=lambda t: sc.reference(t, cfg.n_axes), seed=args.seed,
                       progress=progress)
    out = Path(args.out)
    h5 = rec.save(out / "recording.h5")
    png = plot_recording(rec, out / "figure.png", sc.tissue, title="palpsim simulate")
    fg = rec["generation_force_n"]
    print(f"simulated {duration:g} s; peak |fg| = {abs(fg).max():.2f} N")
    print(f"recording: {h5}")
    print(f"figure:    {png}")
    return 0


def cmd_bench(args) -> int:
    from ..bench import run_benchmarks

    cfg = config_of(args)
    res = run_benchmarks(cfg, n_variants=args.variants,
                         log=None if args.json else (lambda s: print(s, flush=True)))
    if args.json:
        print(json.dumps(res))
    return 0


def cmd_demo(args) -> int:
    """The main job: reproduce the paper's experiments on the simulated device."""
    import argparse

    from .reproduce import cmd_reproduce

    ns = argparse.Namespace(out=args.out, quick=False, only=None, config=args.config,
                            paper_only=args.paper_only, workers=args.workers,
                            no_cache=args.no_cache)
    rc = cmd_reproduce(ns)
    print(f"open {Path(args.out) / 'index.html'} to read the report")
    return rc

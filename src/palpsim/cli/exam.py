"""CLI: ``palpsim exam`` (a simulated trainee takes an exam), ``palpsim cases`` (a
generated case set) and ``palpsim history`` (exam history: CSV and progress plot)."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import add_config_argument, config_of, exclusive, output_dir


def register(sub) -> None:
    from ..exam.cases import DIFFICULTIES
    from ..exam.trainee import OPERATORS

    p = sub.add_parser("exam", help="a scripted trainee (raster, strip or spiral search) takes "
                                    "a palpation exam on the simulated device; prints the "
                                    "scores")
    p.add_argument("--case", required=True, metavar="FILE", help="case TOML (a tissue)")
    p.add_argument("--operator", choices=OPERATORS, default="strip",
                   help="search pattern (default: %(default)s, the clinical one)")
    p.add_argument("--spacing-mm", type=float, default=8.0, help="between passes (default 8)")
    p.add_argument("--speed-mm-s", type=float, default=20.0, help="finger speed (default 20)")
    p.add_argument("--json", action="store_true", help="print the scores as JSON")
    p.add_argument("--out", default="out/exam", metavar="DIR",
                   help="report.md, exam.png, scores.json, recording.h5 (default: %(default)s)")
    p.add_argument("--db", metavar="FILE", help="also keep the exam in this history database")
    p.add_argument("--trainee", default="simulated", help="trainee name in --db")
    add_config_argument(p)
    p.set_defaults(func=cmd_exam)

    c = sub.add_parser("cases", help="generate a named set of exam cases (TOML) from a seed")
    c.add_argument("--difficulty", choices=list(DIFFICULTIES), default="medium")
    c.add_argument("--seed", type=int, default=1)
    c.add_argument("--n", type=int, default=5, help="how many cases (default 5)")
    c.add_argument("--name", default=None, help="set name (default: the difficulty)")
    c.add_argument("--out", default="cases", metavar="DIR", help="folder (default: %(default)s)")
    c.add_argument("--depth", action="store_true",
                   help="cases for the 3-axis trainer (palpsim serve --axes 3): the lumps "
                   "become inclusions of the layered breast bed, within that device's "
                   "stiffness guard")
    c.set_defaults(func=cmd_cases)

    h = sub.add_parser("history", help="the exam history of a database: per-trainee table, "
                                       "CSV export and progress plot")
    h.add_argument("--db", required=True, metavar="FILE")
    h.add_argument("--trainee", default=None)
    h.add_argument("--csv", metavar="FILE", help="write the exams as CSV")
    h.add_argument("--plot", metavar="FILE.png", help="progress over exams per trainee")
    h.set_defaults(func=cmd_history)


def cmd_exam(args) -> int:
    from ..exam.report import write
    from ..exam.scoring import Area
    from ..exam.trainee import Search, run_exam
    from ..tissue import dumps_tissue, load_tissue

    cfg = config_of(args)
    tissue = load_tissue(args.case)
    search = Search(args.operator, spacing_m=args.spacing_mm / 1e3,
                    speed_m_per_s=args.speed_mm_s / 1e3)
    out = output_dir(args.out, "--out")
    with exclusive(out, "--out"):
        doc = run_exam(cfg, tissue, search)
        rec = doc.pop("recording")
        doc["case"] = Path(args.case).stem
        report = write(doc, rec, Area(search.half_m + 2e-3), out)
    if args.db:
        import time

        from ..exam.history import History

        h = History(args.db)
        now = time.time()  # the simulated exam's times: its duration, ending now
        e = h.start_exam(args.trainee, doc["case"], dumps_tissue(tissue),
                         started_s=now - doc["scores"]["duration_s"])
        h.finish_exam(e, doc["markers"], doc["scores"], str(out / "recording.h5"),
                      finished_s=now)
    s = doc["scores"]
    if args.json:
        keep = ("detected", "missed", "false_positives", "localisation_error_mm",
                "diameter_error_mm", "coverage_fraction", "strip_adherence", "vertical_fraction",
                "strip_order", "duration_s",
                "n_lumps", "n_markers")
        print(json.dumps({**{k: s[k] for k in keep}, "operator": doc["operator"],
                          "markers": doc["markers"]}, indent=1))
        return 0
    loc = "-" if s["localisation_error_mm"] is None else f"{s['localisation_error_mm']:.1f} mm"
    print(f"{doc['operator']} search of {doc['case']}: {s['detected']} of {s['n_lumps']} "
          f"lumps found, {s['false_positives']} false positives, localisation error {loc}, "
          f"coverage {100 * s['coverage_fraction']:.0f} %, strip adherence "
          f"{s['strip_adherence']:.2f}, {s['duration_s']:.1f} s")
    print(f"report: {report}")
    return 0


def cmd_cases(args) -> int:
    from ..exam.cases import generate_set
    from ..tissue import save_tissue

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    limit = None
    if args.depth:  # the guard the 3-axis trainer checks each case against
        from ..params import three_axis
        from ..ui.guard import stiffness_guard

        limit = stiffness_guard(three_axis()).limit_n_per_m
    cases = generate_set(args.name or args.difficulty, args.seed, args.n, args.difficulty,
                         depth=args.depth, stiffness_limit_n_per_m=limit)
    for name, t in cases.items():
        save_tissue(t, out / f"{name}.toml")
        print(f"{out / (name + '.toml')}: {t.description}")
    return 0


def cmd_history(args) -> int:
    from ..exam.history import History

    p = Path(args.db)
    if not p.is_file():
        from ..params import ParameterError

        raise ParameterError(f"--db: no history database at {p}")
    h = History(p)
    everything = h.exams(args.trainee)
    for e in everything:
        if not e["scores"]:  # abandoned: no scores
            print(f"{e['trainee']}: exam {e['id']} ({e['case_name']}): {e['outcome']}")
    exams = [e for e in everything if e["scores"]]  # the scored ones, as /instructor
    for e in exams:
        s = e["scores"]
        print(f"{e['trainee']}: exam {e['id']} ({e['case_name']}): {s.get('detected')} of "
              f"{s.get('n_lumps')} found, {s.get('false_positives')} false, coverage "
              f"{100 * (s.get('coverage_fraction') or 0):.0f} %")
    if args.csv:
        Path(args.csv).write_text(h.to_csv(args.trainee), encoding="utf-8")
        print(f"csv: {args.csv}")
    if args.plot:
        from ..exam.report import progress_figure

        progress_figure(exams, Path(args.plot))
        print(f"plot: {args.plot}")
    return 0

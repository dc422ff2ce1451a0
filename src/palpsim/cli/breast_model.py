"""CLI: ``palpsim breast-model`` (does the silicone breast model in series change the
paper's results?)."""

from __future__ import annotations

import json

from ._common import add_config_argument, config_of, exclusive, output_dir


def register(sub) -> None:
    text = ("put the silicone breast model between finger and platform: the paper's "
            "experiments rigid against silicone, the calibration refitted with it, and "
            "both over the assumed modulus and thickness (beyond the paper)")
    p = sub.add_parser("breast-model", help=text, description=text[0].upper() + text[1:])
    p.add_argument("--out", default="out/breast_model", metavar="DIR",
                   help="output folder for report.md, breast_model.json, breast_model.png "
                        "(default: %(default)s)")
    p.add_argument("--quick", action="store_true",
                   help="short experiment scenarios and one assumed silicone (smoke check)")
    p.add_argument("--json", action="store_true",
                   help="print the study as JSON on stdout (free_key, rigid_free_value, "
                        "silicone, changed, stick, refit, limits, grid)")
    add_config_argument(p, "configuration TOML; its [breast_model] values are the silicone's "
                           "(default: the paper preset)")
    p.set_defaults(func=cmd_breast_model)


def cmd_breast_model(args) -> int:
    from .._progress import percent_bar
    from ..calibration.breast_model import study, write

    out = output_dir(args.out, "--out")
    cfg = config_of(args)
    with exclusive(out, "--out"), percent_bar("breast-model") as bar:
        doc = study(cfg, args.quick, progress=bar)
        report = write(doc, out)
    if args.json:
        keep = ("free_key", "rigid_free_value", "silicone", "changed", "stick", "refit",
                "limits", "grid")
        print(json.dumps({k: doc[k] for k in keep}, indent=1))
        return 0
    print(f"same calibration: the silicone changes {len(doc['changed'])} of {len(doc['rows'])} "
          "verdicts against the paper"
          + "".join(f"\n  {r['experiment']} {r['setting']} {r['axis']} {r['metric']}: "
                    f"{r['rigid_verdict']} -> {r['silicone_verdict']}" for r in doc["changed"]))
    r = doc["refit"]
    print(f"refitted ({doc['free_key']} {doc['rigid_free_value']:.4g} -> "
          f"{r['free_values'][doc['free_key']]:.4g}): fit {r['fit_holds']}/{r['n_fit']}, "
          f"predictions {r['predict_holds']}/{r['n_predict']}"
          + (f" (failing: {', '.join(r['failing'])})" if r["failing"] else ""))
    for g in doc["grid"]:
        print(f"  silicone {g['modulus_kpa']:g} kPa, {g['thickness_mm']:g} mm: fit "
              f"{g['fit_holds']}/{g['n_fit']}, predictions {g['predict_holds']}/"
              f"{g['n_predict']}" + (f" (failing: {', '.join(g['failing'])})"
                                     if g["failing"] else ""))
    print(f"every target holds after the refit at {len(doc['grid_all_hold'])} of "
          f"{len(doc['grid'])} assumed silicones")
    print(f"report: {report}")
    return 0

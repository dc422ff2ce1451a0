"""CLI: ``palpsim depth-press`` (pressing at three depths over a deep inclusion, 3 axes)."""

from __future__ import annotations

import json

from ._common import add_config_argument, config_of, exclusive, output_dir


def register(sub) -> None:
    p = sub.add_parser(
        "depth-press",
        help="press at light, medium and deep levels over a 15 mm carcinoma 20 mm deep "
             "with the 3-axis simulated device; force-indentation curves and whether each "
             "level shows the inclusion (beyond the paper)")
    p.add_argument("--out", default="out/depth", metavar="DIR",
                   help="output folder for report.md, depth.json, depth_press.png "
                        "(default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="shorter presses (smoke check)")
    p.add_argument("--json", action="store_true", help='print {"rows": [...]} on stdout')
    add_config_argument(p, "configuration TOML (default: the paper preset, given the z axis "
                           "by palpsim.params.three_axis)")
    p.set_defaults(func=cmd_depth_press)


def cmd_depth_press(args) -> int:
    from ..report.depth import compare, write

    out = output_dir(args.out, "--out")
    cfg = config_of(args)
    with exclusive(out, "--out"):
        doc = compare(args.quick, cfg)
        report = write(doc, out)
    if args.json:
        print(json.dumps({"rows": doc["rows"]}, indent=1))
    else:
        for i, r in enumerate(doc["rows"], 1):
            print(f"press {i} ({r['level']}, {r['indentation_mm']:.1f} mm): stiffness contrast "
                  f"{100 * r['stiffness_contrast']:+.0f} %, "
                  f"{'shows' if r['perceptible'] else 'does not show'} the inclusion")
        print(f"report: {report}")
    return 0

"""``palpsim commission``: from a bare rig to a configuration (palpsim.commission)."""

from __future__ import annotations

from ..params import ParameterError
from ._common import add_backend_arguments, add_config_argument, bounded, config_of, output_dir

__all__ = ["register", "cmd_commission"]


def register(subparsers) -> None:
    from ..commission import STEPS

    p = subparsers.add_parser(
        "commission", help="commission a rig: sensors, homing, identification, analysis, "
        "closed-loop check; writes a rig file and a configuration",
        description="A guided, safe sequence against a rig (every run through the real-time "
        "loop with the safety supervisor; valves to neutral on any fault): " + ", ".join(STEPS)
        + ". Each step can be run alone (--step) and re-run; results accumulate in OUT "
        "(commission.json, report.md, rig.toml, config.toml). Keep hands off the platform "
        "during the sensors, homing and identify steps.")
    add_backend_arguments(p, default="serial")
    add_config_argument(p, "starting configuration TOML")
    p.add_argument("--out", metavar="DIR", default="out/commission",
                   help="results folder (default out/commission)")
    p.add_argument("--step", action="append", choices=STEPS, metavar="STEP",
                   help=f"run only this step (repeatable; default all: {' '.join(STEPS)})")
    p.add_argument("--sweep", type=bounded(2.0, 600.0), default=None, metavar="S",
                   help="identification: duration of the chirp's sweep (s, default that of "
                   "palpsim.control.Excitation, 30)")
    p.add_argument("--amplitude", type=bounded(0.0, 0.1, low_open=True), default=None,
                   metavar="V", help="identification: chirp amplitude around the valve "
                   "null (V, default that of palpsim.control.Excitation, 0.006)")
    p.set_defaults(func=cmd_commission)


def cmd_commission(args) -> int:
    from ..commission import STEPS, Commissioning, run_steps
    from ..params.rig import load_rig

    out = output_dir(args.out, "--out")
    if args.backend == "sim":
        print("palpsim commission: a dry run on the simulated device (simulated clock)")
    c = Commissioning(args.backend, config_of(args), load_rig(args.rig), out,
                      port=args.device_port, reply_timeout_s=args.reply_timeout,
                      sweep_s=args.sweep, amplitude_v=args.amplitude,
                      progress=lambda m: print(m, flush=True))
    steps = args.step or list(STEPS)
    try:
        files = run_steps(c, steps)
    except ParameterError as exc:
        print(f"palpsim commission: error: {exc}")
        print(f"  (results so far: {out / 'report.md'})")
        return 1
    for f in files:
        print(f)
    return 0

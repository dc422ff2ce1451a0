"""CLI: ``palpsim analyze`` and ``palpsim identify``."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from ._common import add_config_argument, bounded, config_of, output_dir, output_file


def register(sub) -> None:
    a = sub.add_parser("analyze", help="linear stability analysis of the force and "
                                       "stiffness loops (limits, margins, Z-width)")
    add_config_argument(a)
    a.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    a.add_argument("--plots", metavar="DIR", help="write the figures (PNG) into DIR")
    a.add_argument("--gain-ratio", type=bounded(1.0, 100.0),
                   default=2.0, metavar="R",
                   help="robust Tq for plant gain Kp scaled in [1/R, R] (default 2)")
    a.add_argument("--validate", action="store_true",
                   help="bisect the stiffness limit on the nonlinear simulator too")
    a.add_argument("--recommend", action="store_true",
                   help="propose Tq, compensation gains and a stiffness limit")
    a.add_argument("--quick", action="store_true", help="skip the sweeps and the Z-width map")
    a.set_defaults(func=cmd_analyze)

    i = sub.add_parser("identify", help="fit Eq. (1)-(2) (Tp, Kp, Kv, m, b) to an open-loop "
                                        "recording and write a configuration TOML")
    i.add_argument("recording", nargs="?", metavar="RECORDING",
                   help="recording (.h5): an Excitation run (palpsim run --record, "
                        "commissioning) or a chirp test with a hand on a force sensor")
    i.add_argument("--out", metavar="FILE", help="write the identified configuration TOML")
    add_config_argument(i, "base configuration (default: the recording's, else takaiwa2014)")
    i.add_argument("--axis", type=bounded(0, 2, integer=True), default=0)
    i.add_argument("--free-platform", action="store_true",
                   help="nothing touched the platform (no hand, no force sensor): the load "
                        "in Eq. (2) is zero; say so, it is never guessed from a NaN sensor")
    i.add_argument("--start", type=bounded(0.0, 1e6), default=None, metavar="S",
                   help="fit from time_s = S (default: the recording's excitation_start_s, "
                        "else the first sample)")
    i.add_argument("--cutoff", type=bounded(0.0, 1000.0, low_open=True), default=None,
                   metavar="HZ",
                   help="low-pass corner before differentiating (default 1.25 x the "
                        "excitation's stop frequency, else 15 Hz)")
    g = i.add_mutually_exclusive_group()
    g.add_argument("--make-test-recording", metavar="FILE",
                   help="simulate an open-loop chirp test, hand on a force sensor, into FILE "
                        "(.h5) and stop")
    g.add_argument("--make-excitation-recording", metavar="FILE",
                   help="run the Excitation on the simulated device, free platform, through "
                        "the real-time loop into FILE (.h5) and stop")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_identify)


def _finite(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def cmd_analyze(args) -> int:
    if args.plots:
        output_dir(args.plots, "--plots")
    from ..analysis.summary import analyze_config, recommend

    cfg = config_of(args)
    res = analyze_config(cfg, args.gain_ratio, sweeps=not args.quick, zwidth=not args.quick)
    if args.validate:
        from ..analysis.validate import cross_validate

        v = cross_validate(cfg)  # the simulated limit with and without friction, once
        res["validation"] = v
        res["simulated_stiffness_n_per_mm"] = v["simulated_n_per_m"] / 1e3
        k_sim, bracket = v["simulated_n_per_m"], v["simulated_bracket_n_per_m"]
    else:
        from ..experiments.limit import simulated_stiffness_limit

        sim = simulated_stiffness_limit(cfg)
        k_sim = float(sim.limit_n_per_m[0])
        bracket = [float(sim.stable_n_per_m[0]), float(sim.unstable_n_per_m[0])]
    res["simulated_max_stable_stiffness_n_per_mm"] = k_sim / 1e3
    res["simulated_stable_bracket_n_per_mm"] = [b / 1e3 for b in bracket]
    lin, nl = res["max_stable_stiffness_n_per_mm"], res["simulated_max_stable_stiffness_n_per_mm"]
    res["linear_vs_simulated_rel_diff"] = abs(lin - nl) / nl if nl > 0 else None
    if args.recommend:
        res["recommendation"] = recommend(cfg, args.gain_ratio)
    if args.plots:
        from ..analysis.plots import write_plots

        res["plots"] = [str(p) for p in write_plots(res, args.plots)]
    if args.json:
        json.dump(_finite(res), sys.stdout, indent=1)
        print()
        return 0
    _print_text(res)
    return 0


def _print_text(res: dict) -> None:
    p = print
    p(f"force loop (platform held): bandwidth {res['force_bandwidth_hz']:.1f} Hz, "
      f"gain margin {res['force_loop_gain_margin_db']:.1f} dB, "
      f"phase margin {res['force_loop_phase_margin_deg']:.0f} deg "
      f"(crossover {res['force_loop_gain_crossover_hz']:.1f} Hz)")
    p(f"max stable lump stiffness: linear (at the probe's contact point) "
      f"{res['max_stable_stiffness_n_per_mm']:.3f} N/mm, nonlinear simulator (scan-then-refine)"
      f" {res['simulated_max_stable_stiffness_n_per_mm']:.3f} N/mm "
      f"(configured cap {res['configured_max_stiffness_n_per_mm']:g} N/mm)")
    p(f"min robust Tq for gain ratio {res['gain_ratio']:g}: {res['min_robust_tq_s'] * 1e3:.2f} ms"
      f" (configured {res['configured_tq_s'] * 1e3:g} ms: "
      f"{'robust' if res['configured_tq_robust'] else 'NOT robust'})")
    p(f"Colgate passivity bound K < 2 b / T: {res['colgate_max_stiffness_n_per_mm']:.2f} N/mm "
      f"with b = {res['colgate_damping_n_s_per_m']:g} N s/m; with b - b_hat = "
      f"{res['net_device_damping_n_s_per_m']:g} N s/m: "
      f"{res['colgate_max_stiffness_net_damping_n_per_mm']:.2f} N/mm")
    if "sweeps" in res:
        from ..analysis.stability import SWEEPS

        p("\nhow the limits move (one parameter at a time):")
        p(f"  {'parameter':34s} {'value':>8s} {'K_max N/mm':>11s} {'BW Hz':>7s} {'Tq_min ms':>10s}")
        for name, rows in res["sweeps"].items():
            label, unit, scale = SWEEPS[name]
            for r in rows:
                tq = r.get("min_robust_tq_s")
                p(f"  {label + ' (' + unit + ')':34s} {r['value'] * scale:8.3g} "
                  f"{r['max_stable_stiffness_n_per_m'] / 1e3:11.3f} "
                  f"{r['force_bandwidth_hz']:7.1f} "
                  f"{'' if tq is None else format(tq * 1e3, '10.2f')}")
    if "z_width" in res:
        z = res["z_width"]
        k = z["max_stable_stiffness_n_per_m"]
        i = max(range(len(k)), key=lambda j: k[j])
        p(f"\nZ-width: largest stable K {k[i] / 1e3:.3f} N/mm at virtual damping "
          f"{z['virtual_damping_n_s_per_m'][i]:g} N s/m")
    if "validation" in res:
        v = res["validation"]
        p(f"\ncross-validation ({v['wall_time_s']:.1f} s):")
        p(f"  linear at the contact point {v['predicted_contact_n_per_m'] / 1e3:.3f} N/mm vs "
          f"simulated {v['simulated_n_per_m'] / 1e3:.3f} N/mm "
          f"({v['linear_vs_simulated_error']:+.1%}); simulated without friction "
          f"{v['simulated_without_friction_n_per_m'] / 1e3:.3f} N/mm "
          f"({v['like_for_like_error']:+.1%})")
    if "recommendation" in res:
        r = res["recommendation"]
        p(f"\nrecommendation: Tq = {r['q_time_constant_s'] * 1e3:.1f} ms, m_hat = "
          f"{r['mass_compensation_kg']:.3g} kg, b_hat = {r['damping_compensation_n_s_per_m']:.3g}"
          f" N s/m, stiffness limit {r['max_stiffness_n_per_mm']:.2f} N/mm")
        for s in r["reasons"]:
            p(f"  - {s}")
    if "plots" in res:
        p("\nfigures: " + ", ".join(res["plots"]))


def cmd_identify(args) -> int:
    from ..analysis.identify import estimate_lines, identified_toml, identify
    from ..params import ParameterError, loads_config

    output_file(args.out, "--out")
    output_file(args.make_test_recording, "--make-test-recording")
    output_file(args.make_excitation_recording, "--make-excitation-recording")
    if args.make_test_recording or args.make_excitation_recording:
        return _make_identification_recording(args)
    if not args.recording:
        raise ParameterError("identify: give a RECORDING (or --make-test-recording FILE, "
                             "--make-excitation-recording FILE)")
    from ..recording import load_recording

    path = Path(args.recording)
    if not path.exists():
        raise ParameterError(f"{path}: no such recording")
    try:
        rec = load_recording(path)
    except (OSError, ValueError) as exc:
        raise ParameterError(f"{path}: not a readable recording ({exc})") from None
    # the base configuration: --config, else the recording's own, else the preset; its
    # valve's spool model refers the recorded command to the spool
    if args.config or "config_toml" not in rec.meta:
        cfg = config_of(args)
    else:
        cfg = loads_config(rec.meta["config_toml"], f"{path}: config_toml")
    ident = identify(rec, axis=args.axis, cutoff_hz=args.cutoff, start_s=args.start,
                     free_platform=args.free_platform,
                     spool_natural_frequency_hz=cfg.valve.spool_natural_frequency_hz,
                     spool_damping_ratio=cfg.valve.spool_damping_ratio)
    if args.out:
        Path(args.out).write_text(identified_toml(cfg, ident, source=str(path)))
    if args.json:
        json.dump(_finite(ident.to_dict()), sys.stdout, indent=1)
        print()
        return 0
    test = "free platform" if ident.free_platform else "load through the force sensor"
    print(f"axis {ident.axis}, {ident.n_samples} samples at {ident.sample_period_s * 1e3:g} ms "
          f"from t = {ident.start_s:g} s ({test}; filter {ident.cutoff_hz:g} Hz)")
    for line in estimate_lines(ident):
        print(line)
    print(f"fit R^2: Eq. (1) {ident.fit_r2_eq1:.4f}, Eq. (2) {ident.fit_r2_eq2:.4f}")
    for note in ident.notes:
        print(f"note: {note}")
    if args.out:
        print(f"configuration: {args.out}")
    return 0


def _make_identification_recording(args) -> int:
    from ..analysis.identify import make_excitation_recording, make_test_recording

    cfg = config_of(args)
    if args.make_test_recording:
        path = Path(args.make_test_recording)
        make_test_recording(cfg, path=path)
        print(f"test recording (open-loop chirp, hand-moved platform on a force sensor): {path}")
        return 0
    path = Path(args.make_excitation_recording)
    rec = make_excitation_recording(cfg, path)
    print(f"excitation recording (open-loop chirp on axis 0, free platform, "
          f"{rec.time_s[-1] + rec.time_s[1] - rec.time_s[0]:.0f} s): {path}; identify it "
          f"with: palpsim identify {path} --free-platform")
    return 0

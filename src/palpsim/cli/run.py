"""Subcommands of the runtime: rt-check, replay, virtual-rig, run."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from ..params import ParameterError
from ._common import (
    DURATION_S,
    add_axes_argument,
    add_backend_arguments,
    add_case_argument,
    add_config_argument,
    add_rendering_argument,
    add_wait_arguments,
    backend_of,
    bounded,
    checked_case,
    config_of,
    output_file,
)


def _print_summary(res: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(res, indent=2, default=str))
        return
    print(f"rate {res['rate_hz']:.0f} Hz, {res['ticks']} ticks, stop: {res['stop_reason']}"
          + (f", FAULT: {res['fault']}" if res.get("fault") else ""))
    print(f"  period error  p50 {res['p50_period_error_us']:8.1f}  p99 "
          f"{res['p99_period_error_us']:8.1f}  max {res['max_period_error_us']:8.1f} us")
    print(f"  lateness      p50 {res['p50_lateness_us']:8.1f}  p99 "
          f"{res['p99_lateness_us']:8.1f}  max {res['max_lateness_us']:8.1f} us")
    print(f"  controller    p50 {res['controller_step_us_p50']:8.1f}  p99 "
          f"{res['controller_step_us']:8.1f}  max {res['controller_step_us_max']:8.1f} us")
    print(f"  missed slots {res['missed_slots']} (resyncs {res['resyncs']})")
    print(f"  ran: device {res['device']}, controller {res['controller']}, "
          f"supervisor {res['supervisor']}")
    if "rendering_method" in res:
        print(f"  rendered: {res['case'] or 'no case (no lump)'} with the "
              f"'{res['rendering_method']}' method")
    for n in res.get("notes", []):
        print(f"  note: {n}")
    for n in res.get("not_checked", []):
        print(f"  not checked: {n}")


EXIT_COMPLETED, EXIT_FAULT, EXIT_STALLED = 0, 1, 3
"""Exit codes of ``run`` and ``rt-check`` (docs/runtime.md): 0 the run completed its
duration; 1 a fault ended it (device error, supervisor, watchdog, recording); 2 refused
before it started (bad input, device not found); 3 a device call blocked (stall
watchdog); 128 + N cut short by signal N (130 SIGINT, 143 SIGTERM)."""


def exit_code(res: dict) -> int:
    """The exit code of a run summary (see :data:`EXIT_COMPLETED`)."""
    reason = str(res.get("stop_reason") or "")
    if reason in ("SIGINT", "SIGTERM", "SIGHUP"):
        return 128 + int(getattr(signal, reason))
    if reason == "fault:stalled":
        return EXIT_STALLED
    if res.get("fault") is not None or reason != "completed":
        return EXIT_FAULT
    return EXIT_COMPLETED


def cmd_rt_check(args) -> int:
    from ..assemble import rt_check
    from ..runtime.rtcheck import config_for_rate
    output_file(args.record, "--record", force=args.force)
    cfg = config_of(args)
    # the guard of the rate rt-check runs at
    tissue = checked_case(args.case, config_for_rate(cfg, args.rate))
    res = rt_check(args.rate, args.duration, cfg, record=args.record, tissue=tissue,
                   spin_s=args.spin_us * 1e-6, cpu_latency_us=args.cpu_latency_us,
                   prime_lead_s=args.prime_us)
    res["rendering_method"], res["case"] = cfg.rendering.method, args.case
    _print_summary(res, args.json)
    return exit_code(res)


def cmd_replay(args) -> int:
    from ..runtime.recorder import replay
    src = Path(args.file)
    if not src.is_file():
        raise ParameterError(f"{src}: no such recording")
    out = Path(args.out) if args.out else src.with_suffix(".png")
    output_file(str(out), "--out")
    try:
        replay(src, out)
    except (OSError, ValueError) as exc:
        raise ParameterError(f"{src}: not a readable recording ({exc})") from None
    print(out)
    return 0


def cmd_virtual_rig(args) -> int:
    from ..device.sim import SimDevice
    from ..device.virtual_rig import RigServer, serve_pty, serve_tcp

    cfg = config_of(args)
    if args.free_platform:
        from ..assemble import free_platform
        server = RigServer(SimDevice(free_platform(cfg)), cfg)
    else:
        server = RigServer(SimDevice(cfg), cfg)
    stop = threading.Event()
    if args.port is not None:
        if not 0 <= args.port <= 65535:
            raise ParameterError(f"--port: {args.port} is not a TCP port")
        target, kw = serve_tcp, {"port": args.port, "on_ready": lambda p: print(
            f"virtual rig on socket://127.0.0.1:{p}", flush=True)}
    else:
        target, kw = serve_pty, {"on_ready": lambda p: print(
            f"virtual rig on {p}", flush=True)}
    t = threading.Thread(target=target, args=(server, stop), kwargs=kw, daemon=True)
    old = signal.signal(signal.SIGTERM, lambda s, f: stop.set())
    t.start()
    try:
        stop.wait(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        t.join(2.0)
        signal.signal(signal.SIGTERM, old)
    print(f"served {server.samples} samples, {server.commands} commands, "
          f"{server.bad_frames} bad frames, {server.faults_sent} faults", file=sys.stderr)
    return 0


def cmd_run(args) -> int:
    from ..assemble import run_backend
    from ..device.contract import DeviceError
    output_file(args.record, "--record", force=args.force)

    def end_stalled(message: str) -> None:
        # the safe command is written; the blocked device call may never return
        print(f"palpsim run: FAULT: {message}; the valves were set to neutral", file=sys.stderr,
              flush=True)
        time.sleep(0.5)  # a call that returns after all ends the run normally
        os._exit(EXIT_STALLED)

    cfg = config_of(args)
    tissue = checked_case(args.case, cfg)
    try:
        res = run_backend(args.backend, args.duration, cfg, record=args.record,
                          on_stall=end_stalled, tissue=tissue, spin_s=args.spin_us * 1e-6,
                          cpu_latency_us=args.cpu_latency_us, prime_lead_s=args.prime_us,
                          **backend_of(args))
    except DeviceError as exc:
        raise ParameterError(f"--backend {args.backend}: {exc}") from None
    _print_summary(res, args.json)
    if args.record:  # on stderr: stdout stays one JSON document with --json
        print(f"recorded to {args.record}", file=sys.stderr)
    return exit_code(res)


def register(subparsers) -> None:
    p = subparsers.add_parser("rt-check", help="measure the real-time loop on this machine",
                              description="Run the control loop (real controller, simulated "
                              "device) at a fixed rate and print its timing statistics.")
    p.add_argument("--rate", type=bounded(0.0, 20_000.0, low_open=True), default=1000.0,
                   help="rate (Hz)")
    p.add_argument("--duration", type=bounded(*DURATION_S, low_open=True),
                   default=5.0, help="length (s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--record", metavar="FILE", help="record the run to this HDF5 file (new): "
                   "measures the loop with the recorder in it")
    p.add_argument("--force", action="store_true", help="overwrite an existing --record file")
    add_case_argument(p, "default: none, no lump rendered; with a case the controller step "
                         "reported includes the rendering method's cost")
    add_config_argument(p)
    add_rendering_argument(p)
    add_axes_argument(p)
    add_wait_arguments(p)
    p.set_defaults(func=cmd_rt_check)

    p = subparsers.add_parser("replay", help="plot a recording to a PNG")
    p.add_argument("file", metavar="FILE", help="HDF5 recording")
    p.add_argument("--out", metavar="PNG", help="output image (default FILE.png)")
    p.set_defaults(func=cmd_replay)

    p = subparsers.add_parser("virtual-rig", help="serve the simulated device over the rig "
                              "protocol", description="Serve the simulated device behind the "
                              "serial protocol on a pty (default) or a local TCP port, for "
                              "'palpsim run --backend serial --port ...'.")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal")
    g.add_argument("--port", type=bounded(0, 65535, integer=True), metavar="N",
                   help="serve on TCP 127.0.0.1:N (0 = any)")
    add_config_argument(p)
    p.add_argument("--duration", type=bounded(*DURATION_S, low_open=True),
                   default=None,
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--free-platform", action="store_true",
                   help="no finger on the simulated platform (hands off, as for "
                   "'palpsim commission'); default: the configuration's finger holds it")
    p.set_defaults(func=cmd_virtual_rig)

    p = subparsers.add_parser("run", help="run the real-time loop against a backend",
                              description="The haptic loop (controller, safety supervisor, "
                              "stiffness rendering of --case) against the simulated device or "
                              "a rig. Exit codes: 0 completed, 1 fault, 2 refused, 3 device "
                              "blocked, 128+N cut short by signal N (docs/runtime.md).")
    add_backend_arguments(p)
    add_case_argument(p, "default: no lump, force reference 0")
    p.add_argument("--duration", type=bounded(*DURATION_S, low_open=True),
                   default=10.0, help="length (s)")
    p.add_argument("--record", metavar="FILE", help="record to this HDF5 file (new)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --record file")
    add_config_argument(p)
    add_rendering_argument(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_wait_arguments(p)
    p.set_defaults(func=cmd_run)

"""``palpsim serve``: the browser palpation trainer on the simulated device."""

from __future__ import annotations

import sys

from ..ui.app import DEFAULT_HOST, DEFAULT_PORT, build_app
from ._common import (
    add_axes_argument,
    add_backend_arguments,
    add_config_argument,
    add_rendering_argument,
    backend_of,
    bounded,
    config_of,
    output_dir,
)

__all__ = ["register", "cmd_serve"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="browser palpation trainer (closed loop on the simulated device or a rig)",
        description="Start the local web trainer: live 3-D view, virtual finger, case "
                    "editor, plots and recording. Bound to 127.0.0.1 unless --host is "
                    "given; any other address needs --token. With --backend serial|nidaq "
                    "the same loop, supervisor and stiffness guard drive the rig, and the "
                    "trainee's own finger moves the platform.")
    p.add_argument("--host", default=DEFAULT_HOST, help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=bounded(1, 65535, integer=True), default=DEFAULT_PORT,
                   help="TCP port (default 8765)")
    p.add_argument("--token", default=None,
                   help="access token, required as ?token= on the page and the WebSocket "
                        "(mandatory when --host is not a loopback address)")
    add_config_argument(p, "device configuration TOML")
    add_rendering_argument(p)
    p.add_argument("--case", default=None, help="tissue case TOML (default: the paper's lump; "
                                                "with --axes 3 a deep carcinoma in layered "
                                                "tissue)")
    add_axes_argument(p)
    add_backend_arguments(p, port_flag="--device-port")
    p.add_argument("--cases-dir", default="cases", help="server-side case files (default cases/)")
    p.add_argument("--record-dir", default="out/trainer",
                   help="where recordings go (default out/trainer/)")
    p.add_argument("--instructor-key", default=None, metavar="KEY",
                   help="with it, the page opened with ?instructor=KEY is the instructor's "
                        "(edits and assigns cases, sees the truth during exams) and every "
                        "other page a trainee's; without it every page may edit cases, "
                        "except during an exam")
    p.add_argument("--history", default=None, metavar="FILE",
                   help="exam history database (default RECORD_DIR/exams.db)")
    p.add_argument("--exam-resume-s", type=float, default=None, metavar="S",
                   help="how long an exam whose pages all left waits for its trainee to "
                        "come back before it ends as abandoned (default 120 s)")
    p.set_defaults(func=cmd_serve)


def cmd_serve(args) -> int:
    import uvicorn

    from ..ui.server import NodeModulesMissing

    output_dir(args.record_dir, "--record-dir")
    output_dir(args.cases_dir, "--cases-dir")
    cfg = config_of(args)
    try:
        web = build_app(host=args.host, token=args.token, config=cfg, case=args.case,
                        cases_dir=args.cases_dir, record_dir=args.record_dir,
                        backend=args.backend, instructor_key=args.instructor_key,
                        history_path=args.history, exam_resume_s=args.exam_resume_s,
                        **backend_of(args))
    except NodeModulesMissing as exc:
        print(f"palpsim serve: error: {exc}", file=sys.stderr)
        return 2
    shown = f"[{args.host}]" if ":" in args.host else args.host
    url = f"http://{shown}:{args.port}/" + (f"?token={args.token}" if args.token else "")
    print(f"palpsim trainer: {url}", flush=True)
    if args.instructor_key:
        sep = "&" if args.token else "?"
        print(f"  instructor: {url}{sep}instructor={args.instructor_key}", flush=True)
    s = web.session
    print(f"  ran by: device {type(s.device).__name__}, controller "
          f"{type(s.controller).__name__}, supervisor {type(s.supervisor).__name__}", flush=True)
    print(f"  stiffness guard: {s.guard.source}", flush=True)
    for n in web.notices:
        print(f"  note: {n}", flush=True)
    print(f"  (Ctrl-C to stop; the {'simulated device' if args.backend == 'sim' else 'rig'} "
          "is left in the safe state)", flush=True)
    uvicorn.run(web.app, host=args.host, port=args.port, log_level="warning",
                ws_max_size=1 << 20, ws_ping_interval=20.0)
    return 0

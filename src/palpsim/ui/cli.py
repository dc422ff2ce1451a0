"""``palpsim serve``: the browser palpation trainer on the simulated device."""

from __future__ import annotations

import sys
from pathlib import Path

from ..params import ParameterError, load_config, preset

__all__ = ["register", "cmd_serve", "build_app"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="browser palpation trainer (closed loop on the simulated device)",
        description="Start the local web trainer: live 3-D view, virtual finger, case "
                    "editor, plots and recording. Bound to 127.0.0.1 unless --host is "
                    "given; any other address needs --token.")
    p.add_argument("--host", default=DEFAULT_HOST, help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="TCP port (default 8765)")
    p.add_argument("--token", default=None,
                   help="access token, required as ?token= on the page and the WebSocket "
                        "(mandatory when --host is not a loopback address)")
    p.add_argument("--config", default=None, help="device configuration TOML")
    p.add_argument("--case", default=None, help="tissue case TOML (default: the paper's lump)")
    p.add_argument("--cases-dir", default="cases", help="server-side case files (default cases/)")
    p.add_argument("--record-dir", default="out/trainer",
                   help="where recordings go (default out/trainer/)")
    p.set_defaults(func=cmd_serve)


def build_app(*, host: str = DEFAULT_HOST, token: str | None = None, config=None,
              case: str | Path | None = None, cases_dir: str | Path = "cases",
              record_dir: str | Path = "out/trainer"):
    """The session and the web app, validated; the loop starts with the server.

    The stiffness guard is computed here, once, for ``config``
    (:func:`palpsim.ui.guard.stiffness_guard`). A ``case`` above it is
    refused (ParameterError with the limit and why); the default case (the
    paper's lump) above it is not loaded: the trainer starts with no lump and
    every tab is told why (``init.notices``).

    Raises
    ------
    ParameterError
        A non-loopback host without a token, a bad config or case, a case
        above the stiffness guard.
    NodeModulesMissing
        three.js is not installed (``npm ci``).
    """
    from ..tissue import load_tissue, paper_lump
    from .server import LOOPBACK_HOSTS, TrainerApp
    from .session import TrainerSession

    if host not in LOOPBACK_HOSTS and not token:
        raise ParameterError(f"--host {host}: serving beyond this machine needs --token T "
                             "(then open the printed URL, which carries ?token=T)")
    cfg = config if config is not None else preset()
    tissue = load_tissue(case) if case else None
    session = TrainerSession(cfg)
    notices = []
    if tissue is not None:
        try:
            session.set_tissue(tissue)
        except ParameterError as exc:
            raise ParameterError(f"--case {case}: {exc}") from None
    else:
        try:
            session.set_tissue(paper_lump())
        except ParameterError as exc:  # refused before anything changed: no lump
            notices.append(f"The default case (the paper's lump) was not loaded: {exc}. "
                           "The trainer starts with no lump; add one below the limit.")
    return TrainerApp(session, token=token, cases_dir=cases_dir, recordings_dir=record_dir,
                      notices=notices)


def cmd_serve(args) -> int:
    import uvicorn

    from .server import NodeModulesMissing

    if not 0 < args.port < 65536:
        raise ParameterError(f"--port: {args.port} is not a TCP port")
    cfg = load_config(args.config) if args.config else preset()
    try:
        web = build_app(host=args.host, token=args.token, config=cfg, case=args.case,
                        cases_dir=args.cases_dir, record_dir=args.record_dir)
    except NodeModulesMissing as exc:
        print(f"palpsim serve: error: {exc}", file=sys.stderr)
        return 2
    shown = f"[{args.host}]" if ":" in args.host else args.host
    url = f"http://{shown}:{args.port}/" + (f"?token={args.token}" if args.token else "")
    print(f"palpsim trainer: {url}", flush=True)
    print(f"  stiffness guard: {web.session.guard.source}", flush=True)
    for n in web.notices:
        print(f"  note: {n}", flush=True)
    print("  (Ctrl-C to stop; the simulated device is left in the safe state)", flush=True)
    uvicorn.run(web.app, host=args.host, port=args.port, log_level="warning",
                ws_max_size=1 << 20, ws_ping_interval=20.0)
    return 0

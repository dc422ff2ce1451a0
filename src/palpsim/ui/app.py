"""The trainer's web app, wired: a simulated system, its session and the server."""

from __future__ import annotations

from pathlib import Path

from ..assemble import STALL_TIMEOUT_S, backend_system, sim_system
from ..params import ParameterError, preset
from ..tissue import depth_case, load_tissue, paper_lump
from .server import LOOPBACK_HOSTS, TrainerApp
from .session import TrainerSession

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "TRAINER_WATCHDOG_S", "build_app"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
TRAINER_WATCHDOG_S = 2.0
"""The supervisor's watchdog for the trainer's simulated device (s). The simulated
plant only advances when written to, so a stalled tick (the server sharing a small
machine with a browser doing software WebGL) harms nothing; hardware keeps the
strict default of 10 periods."""


def build_app(*, host: str = DEFAULT_HOST, token: str | None = None, config=None,
              case: str | Path | None = None, cases_dir: str | Path = "cases",
              record_dir: str | Path = "out/trainer", backend: str = "sim",
              instructor_key: str | None = None, history_path: str | Path | None = None,
              exam_resume_s: float | None = None, **backend_kw):
    """The session and the web app, validated; the loop starts with the server.

    The stiffness guard is computed here, once, for ``config`` and each rendering
    method (:func:`palpsim.ui.guard.stiffness_guard`). A ``case`` above it is
    refused (ParameterError with the limit and why); the default case (the
    paper's lump) above it is not loaded: the trainer starts with no lump and
    every tab is told why (``init.notices``).

    ``backend`` other than ``sim`` drives a rig (``backend_kw``: ``port``, ``rig``,
    ``reply_timeout_s`` as for :func:`palpsim.assemble.backend_system`) with the same
    session, supervisor (strict watchdog) and stiffness guard; the trainee's finger is
    real there, and a stall watchdog ends the loop safe if the device blocks.

    Raises
    ------
    ParameterError
        A non-loopback host without a token, a bad config or case, a case
        above the stiffness guard.
    NodeModulesMissing
        three.js is not installed (``npm ci``).
    """
    if host not in LOOPBACK_HOSTS and not token:
        raise ParameterError(f"--host {host}: serving beyond this machine needs --token T "
                             "(then open the printed URL, which carries ?token=T)")
    cfg = config if config is not None else preset()
    tissue = load_tissue(case) if case else None
    if backend == "sim":
        session = TrainerSession(sim_system(cfg, watchdog_s=TRAINER_WATCHDOG_S))
    else:
        session = TrainerSession(backend_system(backend, cfg, **backend_kw),
                                 stall_timeout_s=STALL_TIMEOUT_S)
    session.precompute_guards()  # every method's, before the loop runs (a switch looks up)
    notices = []
    if tissue is not None:
        try:
            session.set_tissue(tissue)
        except ParameterError as exc:
            raise ParameterError(f"--case {case}: {exc}") from None
    elif cfg.n_axes == 3:  # tissue with depth: a deep carcinoma in a layered breast
        session.set_tissue(depth_case())
    else:
        try:
            session.set_tissue(paper_lump())
        except ParameterError as exc:  # refused before anything changed: no lump
            notices.append(f"The default case (the paper's lump) was not loaded: {exc}. "
                           "The trainer starts with no lump; add one below the limit.")
    return TrainerApp(session, token=token, cases_dir=cases_dir, recordings_dir=record_dir,
                      notices=notices, instructor_key=instructor_key,
                      history_path=history_path,
                      **({} if exam_resume_s is None else {"exam_resume_s": exam_resume_s}))

"""What several commands share: the ``--config`` option and the configuration it names."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
from pathlib import Path

from ..params import (
    RENDERING_METHODS,
    DeviceConfig,
    ParameterError,
    load_config,
    preset,
    three_axis,
)


def add_config_argument(p: argparse.ArgumentParser, what: str = "configuration TOML") -> None:
    """``--config FILE``: a configuration TOML; the takaiwa2014 preset without it."""
    default = "" if "default" in what else " (default: the takaiwa2014 preset)"
    p.add_argument("--config", metavar="FILE", default=None, help=f"{what}{default}")


def add_rendering_argument(p: argparse.ArgumentParser) -> None:
    """``--rendering METHOD``: the lump-rendering method, replacing the configuration's
    ``rendering.method`` (its other ``[rendering]`` values kept)."""
    p.add_argument("--rendering", choices=RENDERING_METHODS, default=None,
                   help="lump-rendering method (default: the configuration's "
                        "rendering.method; 'palpsim rendering-compare' compares them)")


def add_axes_argument(p: argparse.ArgumentParser) -> None:
    """``--axes 2|3``: 3 adds the z axis (``palpsim.params.three_axis``)."""
    p.add_argument("--axes", type=int, choices=(2, 3), default=None,
                   help="3: add the z axis (press into tissue with depth; beyond the paper, "
                        "docs/depth.md). Default: the configuration's n_axes (2 for the "
                        "preset)")


def config_of(args: argparse.Namespace) -> DeviceConfig:
    """The configuration ``--config`` names, or the preset (with ``--rendering`` and
    ``--axes`` applied)."""
    path = getattr(args, "config", None)
    cfg = load_config(path) if path else preset()
    axes = getattr(args, "axes", None)
    if axes == 3:
        cfg = three_axis(cfg)
    elif axes == 2 and cfg.n_axes != 2:
        raise ParameterError("--axes 2: the configuration has 3 axes (n_axes = 3)")
    method = getattr(args, "rendering", None)
    if method is not None:
        cfg = cfg.replace(rendering=cfg.rendering.replace(method=method))
    return cfg


def bounded(low: float, high: float, *, integer: bool = False,
            low_open: bool = False):
    """An argparse ``type``: a finite number in [low, high] (``(low, high]`` with
    ``low_open``), an integer with ``integer``; refused before any work starts."""
    def parse(text: str):
        try:
            v = int(text) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text[:40]!r}") from None
        ok = (low < v if low_open else low <= v) and v <= high
        if not ok or (not integer and not math.isfinite(v)):
            lo_s, hi_s = (f"{low}", f"{high}") if integer else (f"{low:g}", f"{high:g}")
            raise argparse.ArgumentTypeError(f"{text[:40]} is out of range, allowed "
                                             f"{'(' if low_open else '['}{lo_s}, {hi_s}]")
        return v
    return parse


DURATION_S = (0.01, 3600.0)
"""Run lengths a command accepts (s): more than 10 ms (two control periods of the
preset), at most an hour (3.6 million rows at 1 kHz)."""
SEED = (0, 2**63 - 1)
"""Seeds of numpy's generators."""


def output_file(path: str | None, option: str, *, force: bool = True) -> Path | None:
    """Check an output file before any work: not a folder, its folder writable, and (with
    ``force=False``) not already there. ParameterError naming ``option`` otherwise."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        raise ParameterError(f"{option} {p}: is a folder, not a file")
    if p.exists() and not force:
        raise ParameterError(f"{option} {p}: exists (pass --force to overwrite it)")
    output_dir(str(p.parent) if str(p.parent) else ".", option)
    return p


def output_dir(path: str, option: str) -> Path:
    """Create (if needed) and check a writable output folder before any work."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ParameterError(f"{option} {p}: exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"{option} {p}: cannot create the folder ({exc.strerror})") \
            from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ParameterError(f"{option} {p}: the folder is not writable")
    return p


@contextlib.contextmanager
def exclusive(folder: Path, option: str):
    """Hold an exclusive lock on an output folder for a command's run: a second run
    into the same folder is refused at once instead of mixing its files in."""
    import fcntl

    lock = folder / ".palpsim.lock"
    with open(lock, "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ParameterError(f"{option} {folder}: another palpsim run is writing into "
                                 "this folder") from None
        try:
            yield folder
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
    with contextlib.suppress(OSError):
        lock.unlink()


def add_backend_arguments(p: argparse.ArgumentParser, *, default: str = "sim",
                          backends: tuple[str, ...] | None = None,
                          port_flag: str = "--port") -> None:
    """``--backend``, ``--port``, ``--rig FILE`` and ``--reply-timeout S``: which device
    to drive and how to reach it (one set of options for run, serve and commission;
    ``serve`` calls the port ``--device-port``, its ``--port`` is the web server's)."""
    from ..params.rig import BACKENDS

    p.add_argument("--backend", choices=backends or BACKENDS, default=default,
                   help=f"device to drive (default {default})")
    p.add_argument(port_flag, dest="device_port", metavar="DEV",
                   help="serial device, pty or socket://HOST:PORT (overrides [serial] port "
                   "of --rig)")
    p.add_argument("--rig", metavar="FILE", help="rig file: [serial], [nidaq] channel map "
                   "and scales, [homing] offsets (written by 'palpsim commission')")
    p.add_argument("--reply-timeout", type=bounded(0.0, 1.0, low_open=True), metavar="S",
                   default=None, help="serial: longest wait for a reply (s; default "
                   "[serial] reply_timeout_s of --rig, else 0.05)")


def backend_of(args: argparse.Namespace) -> dict:
    """The keyword arguments of :func:`palpsim.assemble.backend_system` from the options."""
    from ..params.rig import load_rig

    return {"port": args.device_port, "rig": load_rig(args.rig),
            "reply_timeout_s": args.reply_timeout}


def add_wait_arguments(p: argparse.ArgumentParser) -> None:
    """``--spin-us US``, ``--cpu-latency-us US|off`` and ``--prime-us US|off``: how the
    loop waits for each deadline (docs/runtime.md, "The wait before each deadline")."""
    p.add_argument("--spin-us", type=bounded(0.0, 1e6), default=300.0, metavar="US",
                   help="busy-wait before each deadline (default 300 us; the loop sleeps "
                        "the rest of the period). The period or more: the loop never "
                        "sleeps and its core stays busy; on a core of its own that keeps "
                        "the caches warm (docs/runtime.md)")
    p.add_argument("--cpu-latency-us", type=_latency, default=0, metavar="US|off",
                   help="wake-up latency held on the loop's CPU while it runs (default 0: "
                        "the CPU polls instead of halting when idle, as cyclictest does; "
                        "needs write access to its pm_qos_resume_latency_us in sysfs and a "
                        "loop on one CPU, else a note says it was not held). 'off' leaves "
                        "it alone")
    # "40": runtime.rtcheck.PRIME_LEAD_S (not imported here: the CLI starts without NumPy)
    p.add_argument("--prime-us", type=_prime, default="40", metavar="US|off",
                   help="prime the controller this long before each deadline (default 40 "
                        "us, less than the period): its step runs once on a scratch copy "
                        "of its state, so the real step finds its code and data in the "
                        "caches. 'off': never")


def _off_or(text: str, parse, what: str):
    """A ``US|off`` option's value: None for 'off', else ``parse(text)``; a ValueError
    (not a number, or out of range: ParameterError) is argparse's one-line error."""
    if text.strip().lower() == "off":
        return None
    try:
        return parse(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what} or 'off'") from None


def _prime(text: str) -> float | None:
    """``--prime-us``: the lead in seconds, or None for 'off'."""
    from ..runtime.loop import check_prime_lead

    return _off_or(text, lambda t: check_prime_lead(float(t) * 1e-6),
                   "a number >= 1 and < 100000 (us; less than the period)")


def _latency(text: str) -> int | None:
    from ..runtime.loop import check_cpu_latency

    return _off_or(text, lambda t: check_cpu_latency(int(t)), "an integer from 0 to 1000000 (us)")


def add_case_argument(p: argparse.ArgumentParser, default_text: str) -> None:
    p.add_argument("--case", metavar="FILE", default=None,
                   help=f"tissue case TOML to render ({default_text})")


def checked_case(path: str | None, config: DeviceConfig):
    """The tissue of ``--case`` checked against the configuration's stiffness guard (the
    trainer's guard, :func:`palpsim.ui.guard.stiffness_guard`), or None."""
    if not path:
        return None
    from ..tissue import load_tissue
    from ..ui.guard import stiffness_guard

    tissue = load_tissue(path)
    try:
        stiffness_guard(config).check(tissue)
    except ParameterError as exc:
        raise ParameterError(f"--case {path}: {exc}") from None
    return tissue

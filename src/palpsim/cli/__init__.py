"""palpsim's one command tree.

Each command group is one module of this package with a ``register``
function (listed in ``COMMAND_MODULES``). The command tree is the top layer:
it parses arguments, wires parts (:mod:`palpsim.assemble`) and prints; the
packages below never import it. Bad input never gives a traceback:
``ParameterError`` (and other user errors) become one line on stderr and a
non-zero exit.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .. import __version__
from ..params import ParameterError
from ..simulate import compile as kernels

COMMAND_MODULES = [
    "palpsim.cli.analyze",
    "palpsim.cli.simulate",
    "palpsim.cli.run",
    "palpsim.cli.reproduce",
    "palpsim.cli.calibrate",
    "palpsim.cli.serve",
    "palpsim.cli.commission",
    "palpsim.cli.rendering",
    "palpsim.cli.depth",
    "palpsim.cli.breast_model",
    "palpsim.cli.exam",
    "palpsim.cli.sweep",
]


# the kernels each command runs (palpsim.simulate.compile), compiled before it starts
# (demo and reproduce: the studies beyond the paper put the silicone in series)
_KERNELS = {**dict.fromkeys(("demo", "reproduce", "breast-model", "calibrate", "sweep"),
                            kernels.CLOSED_LOOP),
            **dict.fromkeys(("simulate", "analyze", "rendering-compare", "depth-press",
                             "exam"), kernels.RIGID),
            **dict.fromkeys(("rt-check", "run", "serve", "virtual-rig", "commission"),
                            kernels.RUNTIME),
            "bench": kernels.ALL}


def _compile_kernels(args: argparse.Namespace) -> None:
    """On a cold cache, compile the kernels the command runs before it starts (the bar
    is its first line): every closed-loop kernel for the studies, the rigid contact's
    for the other simulating commands (the silicone's too when the configuration puts
    it in series). A configuration the command will refuse compiles nothing: the
    command then says why, before any work."""
    tasks = _KERNELS.get(args.command)
    if tasks is None:
        return
    if not kernels.missing(tasks) or kernels.jit_disabled():
        return
    from ._common import config_of

    try:
        cfg = config_of(args)
    except Exception:  # noqa: BLE001 -- the command refuses it, in its own words
        return
    if cfg.breast_model.contact == "silicone":
        tasks = tuple(dict.fromkeys(tasks + kernels.CLOSED_LOOP))
    kernels.ensure_compiled(tasks)


class _Parser(argparse.ArgumentParser):
    """Bad arguments are one line on stderr (``palpsim CMD: error: ...``), exit 2, like
    every other refusal; ``-h`` shows the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} -h)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="palpsim",
        description="Pneumatic haptic breast-palpation simulator (Takaiwa et al. 2014).")
    parser.add_argument("--version", action="version", version=f"palpsim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # -h, --version, or a bad argument (one line printed)
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        _compile_kernels(args)
    except RuntimeError as exc:  # a kernel that does not compile: a bug, said in full
        print(f"palpsim {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"palpsim {args.command}: interrupted", file=sys.stderr)
        return 130
    try:
        rc = args.func(args)
    except (ParameterError, FileNotFoundError, IsADirectoryError) as exc:
        print(f"palpsim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a vanished folder: one line, no traceback
        print(f"palpsim {args.command}: error: {exc.strerror or exc}"
              + (f" ({exc.filename})" if getattr(exc, "filename", None) else ""),
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"palpsim {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

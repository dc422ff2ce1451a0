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
_ALL_KERNELS = ("demo", "reproduce", "breast-model", "calibrate", "sweep", "bench")
_RIGID_KERNELS = ("simulate", "analyze", "rt-check", "run", "serve", "virtual-rig",
                  "commission", "rendering-compare", "depth-press", "exam")


def _kernels_of(argv: list[str]) -> tuple[str, ...]:
    """The compile tasks of the command in ``argv`` (its first word that is not an
    option): every closed-loop kernel for the studies, the rigid contact's for the
    rest (a silicone run compiles its kernel on first use), none for ``-h``."""
    from ..simulate.compile import ALL, RIGID

    words = [a for a in argv if not a.startswith("-")]
    if not words or "-h" in argv or "--help" in argv:
        return ()
    return ALL if words[0] in _ALL_KERNELS else RIGID if words[0] in _RIGID_KERNELS else ()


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
    from ..simulate import compile as kernels

    argv = sys.argv[1:] if argv is None else list(argv)
    # a cold cache: the kernels compile side by side while the commands are imported,
    # and the bar says so at once
    compiling = kernels.start(_kernels_of(argv))
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # -h, --version, or a bad argument (one line printed)
        if compiling is not None:
            compiling.cancel()
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if compiling is not None:
        try:
            compiling.wait()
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

"""palpsim's one command tree.

Each area of the package contributes its subcommands through a ``register``
function in its own ``cli`` module (listed in ``COMMAND_MODULES``), so the
commands live next to the code they drive. Bad input never gives a traceback:
``ParameterError`` (and other user errors) become one line on stderr and a
non-zero exit.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__
from .params import ParameterError

COMMAND_MODULES = [
    "palpsim.analysis.cli",
    "palpsim.simulate.cli",
    "palpsim.runtime.cli",
    "palpsim.experiments.cli",
    "palpsim.calibration.cli",
    "palpsim.ui.cli",
]


class UserError(Exception):
    """An error caused by the user's input; printed as one line."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="palpsim",
        description="Pneumatic haptic breast-palpation simulator (Takaiwa et al. 2014).")
    parser.add_argument("--version", action="version", version=f"palpsim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except (ParameterError, UserError, FileNotFoundError, IsADirectoryError) as exc:
        print(f"palpsim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"palpsim {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""What several commands share: the ``--config`` option and the configuration it names."""

from __future__ import annotations

import argparse

from ..params import DeviceConfig, load_config, preset


def add_config_argument(p: argparse.ArgumentParser, what: str = "configuration TOML") -> None:
    """``--config FILE``: a configuration TOML; the takaiwa2014 preset without it."""
    default = "" if "default" in what else " (default: the takaiwa2014 preset)"
    p.add_argument("--config", metavar="FILE", default=None, help=f"{what}{default}")


def config_of(args: argparse.Namespace) -> DeviceConfig:
    """The configuration ``--config`` names, or the preset."""
    path = getattr(args, "config", None)
    return load_config(path) if path else preset()

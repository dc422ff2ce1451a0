"""The one look of palpsim's progress bars (tqdm on stderr, in percent)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

BAR_FORMAT = "{l_bar}{bar}| [{elapsed}<{remaining}]"


def new_bar(desc: str):
    """A tqdm bar of 100 % on stderr."""
    from tqdm import tqdm

    return tqdm(total=100, desc=desc, unit="%", file=sys.stderr, bar_format=BAR_FORMAT)


def set_fraction(bar, fraction: float) -> None:
    bar.n = round(100 * fraction, 1)
    bar.refresh()


@contextmanager
def percent_bar(desc: str) -> Iterator[Callable[[float], None]]:
    """``with percent_bar("reproduce") as progress: work(progress)``; progress(0..1)."""
    with new_bar(desc) as bar:
        yield lambda f: set_fraction(bar, f)


def count_bar(desc: str, total: int, unit: str = "it", file=None):
    """A tqdm bar counting ``total`` items on ``file`` (stderr), drawn at once."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr if file is None else file,
                bar_format="{desc}: {n_fmt} of {total_fmt} [{elapsed}]")

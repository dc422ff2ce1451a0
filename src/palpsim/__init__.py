"""palpsim: a pneumatic haptic breast-palpation simulator.

Reference software for the device of Takaiwa et al. (JFPS 2014): a simulated
pneumatic x-y stage, disturbance-observer force control, stiffness rendering
against virtual lumps, the paper's experiments, and tools to run a real rig.
"""

import hashlib
import os
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

try:
    __version__ = version("palpsim")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"


def cache_root() -> str:
    """palpsim's cache folder: ``$XDG_CACHE_HOME/palpsim`` (``~/.cache/palpsim``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "palpsim")


def _digest_of(subs, suffixes=(".py",)) -> str:
    root = Path(__file__).parent
    h = hashlib.sha1(__version__.encode())
    for sub in subs:
        p = root / sub
        files = [f for f in sorted(p.rglob("*")) if f.suffix in suffixes] if p.is_dir() else [p]
        for f in files:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def code_digest() -> str:
    """A digest of palpsim's code and data (every module, preset, target and template):
    a result cached under it was computed by exactly this code."""
    root = Path(__file__).parent
    return _digest_of(sorted(p.name for p in root.iterdir() if p.name != "__pycache__"),
                      (".py", ".toml", ".j2"))


def _kernel_cache_dir() -> str:
    """A numba cache folder keyed by the source of every compiled module.

    numba's ``cache=True`` only checks the time stamp of the file that holds the
    ``@njit`` function, not of the functions it inlines from other files, so an
    edited ``plant/hifi.py`` could silently run stale machine code. Keying the
    cache folder by a hash of all kernel sources makes any edit recompile.
    """
    h = _digest_of(("_jit.py", "plant", "control", "simulate", "tissue", "device", "analysis"))
    return os.path.join(cache_root(), "numba-" + h[:16])


if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = _kernel_cache_dir()
    if "numba" in sys.modules:  # numba already imported by the caller: tell it too
        sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

__all__ = ["__version__", "cache_root", "code_digest"]

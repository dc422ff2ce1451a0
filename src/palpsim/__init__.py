"""palpsim: a pneumatic haptic breast-palpation simulator.

Reference software for the device of Takaiwa et al. (JFPS 2014): a simulated
pneumatic x-y stage, disturbance-observer force control, stiffness rendering
against virtual lumps, the paper's experiments, and tools to run a real rig.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("palpsim")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]

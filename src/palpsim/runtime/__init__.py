"""palpsim.runtime: clocks, the fixed-rate loop, the recorder, the state bus.

Knows only the Device contract (``palpsim.device.contract``) and the
controller contract (``step(meas, force_reference_n) -> Command``); its
caller wires the concrete parts (:mod:`palpsim.assemble`). See docs/runtime.md.
"""

from .bus import StateBus
from .clock import Clock, MonotonicClock, SimClock
from .control_loop import ControlLoop
from .loop import FixedRateLoop, LoopFault, LoopStats
from .recorder import Recorder, replay
from .rtcheck import run_system

__all__ = ["Clock", "ControlLoop", "FixedRateLoop", "LoopFault", "LoopStats",
           "MonotonicClock", "Recorder", "SimClock", "StateBus",
           "replay", "run_system"]

"""palpsim.runtime: clocks, the fixed-rate loop, the recorder, the state bus.

Knows only the Device contract (``palpsim.device.contract``) and the
controller contract (``step(meas, force_reference_n) -> Command``).
See docs/runtime.md.
"""

from .bus import StateBus
from .clock import Clock, MonotonicClock, SimClock
from .control_loop import ControlLoop, make_controller, make_device, make_supervisor
from .loop import FixedRateLoop, LoopFault, LoopStats
from .recorder import Recorder, read_recording, replay
from .rtcheck import rt_check, run_backend

__all__ = ["Clock", "ControlLoop", "FixedRateLoop", "LoopFault", "LoopStats",
           "MonotonicClock", "Recorder", "SimClock", "StateBus", "make_controller",
           "make_device", "make_supervisor", "read_recording", "replay", "rt_check",
           "run_backend"]

"""Simulated fingers and scripted palpation behaviours."""

from .behaviours import (
    Behaviour,
    FollowPath,
    ForceRamp,
    Hold,
    Press,
    Sinusoid,
    push_into,
    trace_circle,
)

__all__ = ["Behaviour", "FollowPath", "ForceRamp", "Hold", "Press", "Sinusoid", "push_into",
           "trace_circle"]

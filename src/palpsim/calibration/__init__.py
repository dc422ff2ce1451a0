"""Calibration of the unstated design and device values against the paper.

``palpsim calibrate``: fit the free parameters of a targets file on its ``fit``
targets (Figs. 7-8), predict its ``predict`` targets (Figs. 9-11) with the one
resulting configuration, bisect the stiffness limit on the nonlinear simulator,
and run a Monte Carlo over the assumed values. See ``docs/calibration.md``.
"""

from ..targets import AssumedParam, FreeParam, Target, Targets, apply_values, load_targets

__all__ = ["AssumedParam", "FreeParam", "Target", "Targets", "apply_values", "load_targets"]

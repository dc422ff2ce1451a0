"""Discrete-time control: DOB force control, compensation, stiffness rendering, and the
open-loop identification signal."""

from .controller import ForceController
from .excitation import Excitation

__all__ = ["Excitation", "ForceController"]

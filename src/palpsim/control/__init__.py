"""Discrete-time control: DOB force control, compensation, stiffness rendering."""

from .controller import ForceController

__all__ = ["ForceController"]

"""The messages exchanged with a device: ``Measurement`` in, ``Command`` out.

They sit below both ``control`` and ``device``: the controller reads a
Measurement and returns a Command, a device fills the one and takes the other,
and neither package imports the other. Rows of ``Measurement.data`` are the
measurement rows of :mod:`palpsim.layout`.
"""

from __future__ import annotations

import numpy as np

from .layout import ACCELERATION, FORCE_SENSOR, HEAD_PRESSURE, N_CHANNELS, POSITION, ROD_PRESSURE


class Measurement:
    """One sample of every sensor; ``data`` has shape (5, n_axes), SI units.

    ``force_sensor_n`` is NaN where the rig has no force sensor.
    """

    __slots__ = ("data", "time_s")

    def __init__(self, n_axes: int) -> None:
        self.data = np.full((N_CHANNELS, n_axes), np.nan)
        self.time_s = 0.0  # device time stamp of the sample (not a wall clock)

    @property
    def n_axes(self) -> int:
        return self.data.shape[1]

    @property
    def head_pressure_pa(self) -> np.ndarray:
        return self.data[HEAD_PRESSURE]

    @property
    def rod_pressure_pa(self) -> np.ndarray:
        return self.data[ROD_PRESSURE]

    @property
    def position_m(self) -> np.ndarray:
        return self.data[POSITION]

    @property
    def acceleration_m_per_s2(self) -> np.ndarray:
        return self.data[ACCELERATION]

    @property
    def force_sensor_n(self) -> np.ndarray:
        return self.data[FORCE_SENSOR]

    def copy(self) -> Measurement:
        m = Measurement(self.n_axes)
        m.data[:] = self.data
        m.time_s = self.time_s
        return m


class Command:
    """Valve command voltage per axis (V). ``Command.safe(n)`` is the valve at neutral."""

    __slots__ = ("valve_voltage_v",)

    def __init__(self, valve_voltage_v: np.ndarray) -> None:
        a = np.asarray(valve_voltage_v)
        # real numbers become float64; anything else (complex, strings, booleans) is kept
        # as it is, so that the safety supervisor latches COMMAND_INVALID instead of a
        # silent cast sending the real part (or a parse of a string) to the valve
        self.valve_voltage_v = a.astype(float) if a.dtype.kind in ("f", "i", "u") else a

    @classmethod
    def safe(cls, n_axes: int, neutral_voltage_v: float = 5.0) -> Command:
        return cls(np.full(n_axes, neutral_voltage_v))

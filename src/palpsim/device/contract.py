"""The Device contract shared by the simulated device and every hardware backend.

A device exchanges exactly what the rig's DAQ exchanges: measurements in
(per axis: head- and rod-side chamber pressure, encoder position,
accelerometer, optional force sensor) and commands out (valve voltage per
axis, already within the D/A range). Nothing else: ground truth of the
simulated device lives behind a separate accessor (``SimDevice.truth``).

Buffers are preallocated: ``read()`` overwrites and returns the device's own
``Measurement`` (valid until the next read), so a 1 kHz loop allocates nothing.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

# Row indices of Measurement.data (one column per axis).
HEAD_PRESSURE, ROD_PRESSURE, POSITION, ACCELERATION, FORCE_SENSOR = range(5)
N_CHANNELS = 5
CHANNEL_NAMES = ("head_pressure_pa", "rod_pressure_pa", "position_m",
                 "acceleration_m_per_s2", "force_sensor_n")


class DeviceError(RuntimeError):
    """The device did not answer, answered garbage, or refused a command."""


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
        self.valve_voltage_v = np.asarray(valve_voltage_v, dtype=float)

    @classmethod
    def safe(cls, n_axes: int, neutral_voltage_v: float = 5.0) -> Command:
        return cls(np.full(n_axes, neutral_voltage_v))


@runtime_checkable
class Device(Protocol):
    """open / read / write / close, as on CHAI3D's device contract."""

    n_axes: int
    neutral_voltage_v: float

    def open(self) -> None: ...

    def read(self) -> Measurement: ...

    def write(self, command: Command) -> None: ...

    def close(self) -> None: ...

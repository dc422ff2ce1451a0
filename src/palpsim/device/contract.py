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

from ..messages import Command, Measurement  # noqa: F401  (re-exported: the contract's messages)


class DeviceError(RuntimeError):
    """The device did not answer, answered garbage, or refused a command."""


class DeviceTimeout(DeviceError):
    """The device did not answer within its reply timeout (nothing, or a frame still
    incomplete). Unlike garbage or a refusal this can be transient: a stalled host or a
    lossy link. The runtime stops with ``fault:device_timeout``; a caller may retry."""


@runtime_checkable
class Device(Protocol):
    """open / read / write / close, as on CHAI3D's device contract."""

    n_axes: int
    neutral_voltage_v: float

    def open(self) -> None: ...

    def read(self) -> Measurement: ...

    def write(self, command: Command) -> None: ...

    def close(self) -> None: ...

"""NI-DAQmx backend behind the Device contract.

NOT VERIFIED AGAINST HARDWARE. Written from the nidaqmx-python API for a
typical multifunction card (e.g. PCIe-6323 / USB-6343); check every channel
name, range and scale on the bench before trusting a measurement, and test
the valve outputs with the supply pressure off first.

Software-timed, on-demand single samples: ``read()`` reads all analog inputs
and the encoder counters once, ``write()`` writes the valve voltages once;
the real-time loop supplies the timing. ``nidaqmx`` is imported inside
``open`` so that palpsim imports without the NI driver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..layout import ACCELERATION, FORCE_SENSOR, HEAD_PRESSURE, POSITION, ROD_PRESSURE
from .contract import Command, DeviceError, Measurement

__all__ = ["NidaqChannels", "NidaqDevice"]


@dataclass(frozen=True, slots=True)
class NidaqChannels:
    """Physical channels (one entry per axis) and linear sensor scales.

    SI value = (volts - offset_v) * gain for the analog sensors; the encoder
    uses a counter in X4 mode with ``encoder_m_per_tick`` per tick.
    """

    head_pressure: tuple[str, ...] = ("Dev1/ai0", "Dev1/ai1")
    rod_pressure: tuple[str, ...] = ("Dev1/ai2", "Dev1/ai3")
    acceleration: tuple[str, ...] = ("Dev1/ai4", "Dev1/ai5")
    force_sensor: tuple[str, ...] = ()  # empty: no force sensor (NaN)
    encoder: tuple[str, ...] = ("Dev1/ctr0", "Dev1/ctr1")
    valve: tuple[str, ...] = ("Dev1/ao0", "Dev1/ao1")
    pressure_pa_per_v: float = 100e3       # assumed 0-10 V = 0-1 MPa gauge
    pressure_offset_v: float = 0.0
    atmospheric_pressure_pa: float = 101325.0  # added: the device reports absolute
    accel_m_per_s2_per_v: float = 9.80665  # assumed 1 V/g
    accel_offset_v: float = 2.5
    force_n_per_v: float = 2.0
    force_offset_v: float = 0.0
    encoder_m_per_tick: float = 10e-6


class NidaqDevice:
    """Device on an NI-DAQmx card (not verified against hardware).

    Parameters
    ----------
    config : DeviceConfig
        Number of axes, D/A range, neutral voltage.
    channels : NidaqChannels
        Channel map and scales.
    """

    def __init__(self, config, channels: NidaqChannels | None = None) -> None:
        self.config = config
        self.channels = channels or NidaqChannels()
        self.n_axes = int(config.n_axes)
        self.neutral_voltage_v = float(config.valve.neutral_voltage_v)
        self._lo_v, self._hi_v = config.dac.min_voltage_v, config.dac.max_voltage_v
        c = self.channels
        for name in ("head_pressure", "rod_pressure", "acceleration", "encoder", "valve"):
            if len(getattr(c, name)) != self.n_axes:
                raise DeviceError(f"nidaq: {name} needs {self.n_axes} channels, "
                                  f"got {getattr(c, name)!r}")
        self._meas = Measurement(self.n_axes)
        self._ai = self._ci = self._ao = None
        self._t0 = 0.0

    def open(self) -> None:
        try:
            import nidaqmx
            from nidaqmx.constants import EncoderType, TerminalConfiguration
        except ImportError as exc:
            raise DeviceError("nidaq backend: the nidaqmx package is not installed "
                              "(pip install 'palpsim[nidaq]') and needs NI-DAQmx") from exc
        c = self.channels
        try:
            self._ai = nidaqmx.Task()
            for ch in (*c.head_pressure, *c.rod_pressure, *c.acceleration, *c.force_sensor):
                self._ai.ai_channels.add_ai_voltage_chan(
                    ch, terminal_config=TerminalConfiguration.RSE, min_val=-10.0, max_val=10.0)
            self._ci = []
            for ch in c.encoder:
                t = nidaqmx.Task()
                t.ci_channels.add_ci_lin_encoder_chan(
                    ch, decoding_type=EncoderType.X_4, dist_per_pulse=c.encoder_m_per_tick)
                t.start()
                self._ci.append(t)
            self._ao = nidaqmx.Task()
            for ch in c.valve:
                self._ao.ao_channels.add_ao_voltage_chan(ch, min_val=self._lo_v,
                                                         max_val=self._hi_v)
            self._ao.write([self.neutral_voltage_v] * self.n_axes, auto_start=True)
        except Exception as exc:  # noqa: BLE001 - nidaqmx.DaqError and OSError
            self.close()
            raise DeviceError(f"nidaq: open failed ({exc})") from exc
        self._t0 = time.perf_counter()

    def read(self) -> Measurement:
        if self._ai is None:
            raise DeviceError("nidaq: not open")
        c, n, d = self.channels, self.n_axes, self._meas.data
        try:
            v = np.asarray(self._ai.read(), dtype=float)
            pos = [t.read() for t in self._ci]
        except Exception as exc:  # noqa: BLE001
            raise DeviceError(f"nidaq: read failed ({exc})") from exc
        patm = c.atmospheric_pressure_pa
        d[HEAD_PRESSURE] = (v[0:n] - c.pressure_offset_v) * c.pressure_pa_per_v + patm
        d[ROD_PRESSURE] = (v[n:2 * n] - c.pressure_offset_v) * c.pressure_pa_per_v + patm
        d[ACCELERATION] = (v[2 * n:3 * n] - c.accel_offset_v) * c.accel_m_per_s2_per_v
        if c.force_sensor:
            d[FORCE_SENSOR] = (v[3 * n:4 * n] - c.force_offset_v) * c.force_n_per_v
        else:
            d[FORCE_SENSOR] = np.nan
        d[POSITION] = pos
        self._meas.time_s = time.perf_counter() - self._t0  # host time: DAQ is on demand
        return self._meas

    def write(self, command: Command) -> None:
        if self._ao is None:
            raise DeviceError("nidaq: not open")
        v = np.asarray(command.valve_voltage_v, dtype=float)
        if v.shape != (self.n_axes,) or not np.all(np.isfinite(v)):
            self._write_safe()
            raise DeviceError(f"nidaq: command refused, valves to neutral ({v!r})")
        try:
            self._ao.write(list(np.clip(v, self._lo_v, self._hi_v)))
        except Exception as exc:  # noqa: BLE001
            raise DeviceError(f"nidaq: write failed ({exc})") from exc

    def _write_safe(self) -> None:
        try:
            self._ao.write([self.neutral_voltage_v] * self.n_axes)
        except Exception:  # noqa: BLE001 - best effort
            pass

    def close(self) -> None:
        if self._ao is not None:
            self._write_safe()
        for t in [self._ai, self._ao, *(self._ci or [])]:
            if t is not None:
                try:
                    t.close()
                except Exception:  # noqa: BLE001
                    pass
        self._ai = self._ao = self._ci = None

"""NI-DAQmx backend behind the Device contract.

NOT VERIFIED AGAINST HARDWARE. Written from the nidaqmx-python API for a
typical multifunction card (e.g. PCIe-6323 / USB-6343) and tested only
against a stand-in of that API (``tests/device/fake_nidaqmx.py``) that
enforces the driver's rules we rely on. Check every channel name, range and
scale on the bench before trusting a measurement, and test the valve outputs
with the supply pressure off first.

Tasks: one analog-input task (every pressure, accelerometer and force
channel), one counter-input task per encoder (a counter task holds one
channel), one analog-output task (the valves). ``open`` creates, configures
and starts each exactly once; ``read`` and ``write`` only read and write, so
no tick pays for a commit/start/stop. Timing comes from the ``[nidaq]``
section of the rig file (:class:`~palpsim.params.rig.NidaqSection`):

* hardware-timed single point (``hardware_timed = true`` or a
  ``sample_clock_source``): the AI and AO tasks run on a sample clock at the
  control rate ``1 / controller.control_period_s``; a read returns the sample
  of the latest clock edge, a write is generated at the next edge, and a
  loop that falls behind the clock gets a driver error (a ``DeviceError``);
* on demand (the default): every read and write acts at once, the real-time
  loop supplies the timing.

The counters are read on demand in both modes (a started counter task
returns its current count). ``nidaqmx`` is imported inside ``open`` so that
palpsim imports without the NI driver.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from ..layout import ACCELERATION, FORCE_SENSOR, HEAD_PRESSURE, POSITION, ROD_PRESSURE
from ..params.rig import NidaqSection
from .contract import Command, DeviceError, Measurement

__all__ = ["NidaqDevice"]

_clock = time.perf_counter  # the host clock of the time stamps (a module name, for tests)

_PER_AXIS = ("head_pressure", "rod_pressure", "acceleration", "encoder", "valve")


class NidaqDevice:
    """Device on an NI-DAQmx card (not verified against hardware).

    Parameters
    ----------
    config : DeviceConfig
        Number of axes, D/A range (V), neutral valve voltage (V), control
        period (s: the sample-clock rate when hardware-timed).
    channels : NidaqSection, optional
        Channel map, sensor scales and timing: the ``[nidaq]`` section of the
        rig file. Default: ``NidaqSection()`` (``Dev1``, assumed scales).
    position_offset_m : sequence of float, optional
        Raw encoder position at mid-stroke, per axis (m), from homing (the
        rig file's ``[homing] position_offset_m``): the reported position is
        raw - offset, so that x = 0 is mid-stroke. Empty: 0 on every axis.

    Raises
    ------
    DeviceError
        A channel list of the wrong length (one line naming the key), a
        channel listed twice, or a bad ``position_offset_m``.
    """

    def __init__(self, config, channels: NidaqSection | None = None, *,
                 position_offset_m: Sequence[float] = ()) -> None:
        self.config = config
        self.channels = channels if channels is not None else NidaqSection()
        if not isinstance(self.channels, NidaqSection):
            raise DeviceError(f"nidaq: channels must be a NidaqSection, got "
                              f"{type(self.channels).__name__}")
        self.n_axes = n = int(config.n_axes)
        self.neutral_voltage_v = float(config.valve.neutral_voltage_v)
        self._lo_v, self._hi_v = float(config.dac.min_voltage_v), float(config.dac.max_voltage_v)
        self.sample_rate_hz = 1.0 / float(config.controller.control_period_s)
        c = self.channels
        for name in _PER_AXIS:
            got = getattr(c, name)
            if len(got) != n:
                raise DeviceError(f"nidaq.{name}: needs exactly {n} channels (one per axis), "
                                  f"got {len(got)}: {list(got)!r}")
        if len(c.force_sensor) not in (0, n):
            raise DeviceError(f"nidaq.force_sensor: needs 0 channels (no force sensor) or "
                              f"{n} (one per axis), got {len(c.force_sensor)}: "
                              f"{list(c.force_sensor)!r}")
        seen: dict[str, str] = {}
        for name in (*_PER_AXIS, "force_sensor"):
            for ch in getattr(c, name):
                key = ch.strip("/").lower()  # the driver ignores case and a leading slash
                if key in seen:
                    raise DeviceError(f"nidaq.{name}: channel {ch!r} is already used by "
                                      f"nidaq.{seen[key]}")
                seen[key] = name
        try:
            off = [float(x) for x in position_offset_m]
        except (TypeError, ValueError) as exc:
            raise DeviceError(f"position_offset_m: expected numbers (m), got "
                              f"{position_offset_m!r}") from exc
        if len(off) not in (0, n) or not all(math.isfinite(x) for x in off):
            raise DeviceError(f"position_offset_m: needs 0 or {n} finite values (m), "
                              f"got {off!r}")
        self.position_offset_m = np.array(off if off else [0.0] * n)
        self.hardware_timed = c.is_hardware_timed
        self._meas = Measurement(n)
        self._ai = self._ao = None
        self._ao_started = False  # neutral is written only to a running valve task
        self._ci: list = []
        self._t0 = 0.0
        self._last_t = -math.inf

    # -- open ------------------------------------------------------------------------
    def open(self) -> None:
        """Create, configure and start every task once; valves to neutral.

        Raises
        ------
        DeviceError
            nidaqmx missing, or any driver error (every task created so far
            is closed first).
        """
        if self._ai is not None:
            raise DeviceError("nidaq: already open")
        try:
            import nidaqmx
            from nidaqmx.constants import AcquisitionType, EncoderType, TerminalConfiguration
        except ImportError as exc:
            raise DeviceError("nidaq backend: the nidaqmx package is not installed "
                              "(pip install 'palpsim[nidaq]') and needs NI-DAQmx") from exc
        c = self.channels
        try:
            self._ai = nidaqmx.Task()
            term = getattr(TerminalConfiguration, c.ai_terminal_config)
            for ch in (*c.head_pressure, *c.rod_pressure, *c.acceleration, *c.force_sensor):
                self._ai.ai_channels.add_ai_voltage_chan(
                    ch, terminal_config=term, min_val=c.ai_min_v, max_val=c.ai_max_v)
            for ch in c.encoder:  # a counter task holds one counter channel
                t = nidaqmx.Task()
                self._ci.append(t)
                # initial_pos 0: the raw count starts where the piston is at open;
                # the homing offset (found at mid-stroke) is subtracted in read
                t.ci_channels.add_ci_lin_encoder_chan(
                    ch, decoding_type=EncoderType.X_4, dist_per_pulse=c.encoder_m_per_tick,
                    initial_pos=0.0)
            self._ao = nidaqmx.Task()
            for ch in c.valve:
                self._ao.ao_channels.add_ao_voltage_chan(ch, min_val=self._lo_v,
                                                         max_val=self._hi_v)
            if self.hardware_timed:
                for t in (self._ai, self._ao):
                    t.timing.cfg_samp_clk_timing(
                        self.sample_rate_hz, source=c.sample_clock_source,
                        sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
            # the valves first: until the AO task runs, the outputs hold whatever the
            # card last drove (0 V at power-up, a full-flow command on most valves)
            self._ao.start()
            self._ao_started = True
            self._ao.write(self._neutral(), auto_start=False)
            for t in self._ci:
                t.start()
            self._ai.start()
        except Exception as exc:  # noqa: BLE001 - nidaqmx.errors.DaqError and OSError
            self.close()
            raise DeviceError(f"nidaq: open failed ({_one_line(exc)})") from exc
        # host time: on demand there is no device clock to stamp a sample with, and in
        # hardware-timed mode counting clock edges would need the driver's lateness
        # reports to stay right; perf_counter is monotonic and is the clock the runtime
        # measures its own lateness against
        self._t0 = _clock()
        self._last_t = -math.inf

    # -- read / write ----------------------------------------------------------------
    def read(self) -> Measurement:
        """One sample of every channel, SI units (the device's own buffer)."""
        if self._ai is None:
            raise DeviceError("nidaq: not open")
        c, n, d = self.channels, self.n_axes, self._meas.data
        try:
            v = np.atleast_1d(np.asarray(self._ai.read(), dtype=float))
            pos = [float(t.read()) for t in self._ci]
        except Exception as exc:  # noqa: BLE001 - nidaqmx.errors.DaqError
            raise DeviceError(f"nidaq: read failed ({_one_line(exc)})") from exc
        n_ai = (4 if c.force_sensor else 3) * n
        if v.shape != (n_ai,):
            raise DeviceError(f"nidaq: the AI task returned {v.size} values, expected {n_ai}")
        patm = c.atmospheric_pressure_pa
        d[HEAD_PRESSURE] = (v[0:n] - c.pressure_offset_v) * c.pressure_pa_per_v + patm
        d[ROD_PRESSURE] = (v[n:2 * n] - c.pressure_offset_v) * c.pressure_pa_per_v + patm
        d[ACCELERATION] = (v[2 * n:3 * n] - c.accel_offset_v) * c.accel_m_per_s2_per_v
        if c.force_sensor:
            d[FORCE_SENSOR] = (v[3 * n:4 * n] - c.force_offset_v) * c.force_n_per_v
        else:
            d[FORCE_SENSOR] = np.nan
        d[POSITION] = pos
        d[POSITION] -= self.position_offset_m
        t = _clock() - self._t0
        # strictly increasing even if two reads fall within one tick of a coarse clock
        self._last_t = t if t > self._last_t else self._last_t + 1e-9
        self._meas.time_s = self._last_t
        return self._meas

    def write(self, command: Command) -> None:
        """Valve voltages (V), clipped to the D/A range.

        Raises
        ------
        DeviceError
            Not open, a command of the wrong shape or not finite (the valves
            are set to neutral first), or a driver error.
        """
        if self._ao is None:
            raise DeviceError("nidaq: not open")
        v = np.asarray(command.valve_voltage_v)
        ok = v.dtype.kind in "fiu" and v.shape == (self.n_axes,)
        if not ok or not np.all(np.isfinite(v)):
            self._write_safe()
            raise DeviceError(f"nidaq: command refused, valves to neutral ({v!r})")
        try:
            self._ao.write(np.clip(v.astype(float), self._lo_v, self._hi_v).tolist(),
                           auto_start=False)
        except Exception as exc:  # noqa: BLE001 - nidaqmx.errors.DaqError
            raise DeviceError(f"nidaq: write failed ({_one_line(exc)})") from exc

    # -- close -----------------------------------------------------------------------
    def close(self) -> None:
        """Valves to neutral, then stop and close every task. Idempotent."""
        if self._ao is not None and self._ao_started:
            self._write_safe()
            if self.hardware_timed:
                try:  # a hardware-timed write is generated at the next clock edge
                    self._ao.wait_for_next_sample_clock(
                        timeout=max(0.1, 10.0 / self.sample_rate_hz))
                except Exception:  # noqa: BLE001 - best effort: never started, or late
                    pass
        for t in [self._ao, *self._ci, self._ai]:
            if t is None:
                continue
            for step in (t.stop, t.close):
                try:
                    step()
                except Exception:  # noqa: BLE001 - best effort: close the rest
                    pass
        self._ai = self._ao = None
        self._ao_started = False
        self._ci = []

    # -- helpers ---------------------------------------------------------------------
    def _neutral(self) -> list[float]:
        return [self.neutral_voltage_v] * self.n_axes

    def _write_safe(self) -> None:
        try:
            self._ao.write(self._neutral(), auto_start=False)
        except Exception:  # noqa: BLE001 - best effort
            pass


def _one_line(exc: BaseException) -> str:
    """The driver's message on one line (DaqError messages span several)."""
    return " ".join(str(exc).split()) or type(exc).__name__

"""Safety supervisor: a Device wrapper that checks every sample and every command.

``SafetySupervisor(device, limits)`` is itself a Device (gymnasium-wrapper
style), so the runtime does not know whether it talks to a bare device or a
supervised one. On the first fault it

1. writes ``Command.safe`` (valve at neutral) to the inner device,
2. latches: every later ``write`` sends the safe command instead, until
   ``reset_fault()``,
3. records ``fault`` (cause, message, tick, time) and sets ``faulted`` so
   the controller sets its force reference to zero.

Reads keep returning the inner device's measurements while faulted (the
controller and the recorder still need them). The first fault is kept; later
ones do not overwrite it.

Exceptions: a :class:`~palpsim.device.contract.DeviceError` raised by the
inner device becomes a ``DEVICE_ERROR`` fault (safe state entered, best
effort) and is then **re-raised** unchanged, because there is no measurement
to return (read) or the command may not have been applied (write); the
runtime decides whether to stop or retry. Everything else the supervisor
detects is reported through ``fault`` and never raised.

The supervisor reads no clock: time comes in through ``tick(now_s)``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from palpsim.params import ParameterError

from ..layout import ACCELERATION, FORCE_SENSOR, HEAD_PRESSURE, POSITION, ROD_PRESSURE
from ..plant.hifi import piston_force_n
from .contract import Command, Device, DeviceError, Measurement

_ATM_PA = 101325.0
_PAPER_HEAD_AREA_M2 = math.pi * 9.3e-3**2 / 4.0  # 9.3 mm bore
_PAPER_ROD_AREA_M2 = math.pi * 3.0e-3**2 / 4.0  # 3 mm rod (assumed)


class FaultCause(enum.Enum):
    """Why the supervisor entered the safe state."""

    SENSOR_NAN = "sensor_nan"  # a pressure, position or acceleration reading is NaN
    SENSOR_RANGE = "sensor_range"  # a reading outside what the sensor can report
    POSITION_JUMP = "position_jump"  # encoder moved more in one tick than possible
    FORCE_LIMIT = "force_limit"  # generation force from the pressures beyond max_force_n
    STROKE_LIMIT = "stroke_limit"  # |position| beyond the soft limit
    COMMAND_INVALID = "command_invalid"  # NaN, wrong shape or out-of-range valve voltage
    SENSOR_STUCK = "sensor_stuck"  # readings frozen while the valve was driven hard
    WATCHDOG = "watchdog"  # no successful read for longer than watchdog_timeout_s
    DEVICE_ERROR = "device_error"  # the inner device raised DeviceError


@dataclass(frozen=True, slots=True)
class Fault:
    """A latched fault.

    Attributes
    ----------
    cause : FaultCause
    message : str
        One line naming the channel, axis, value and limit.
    tick : int
        Number of ``read()`` calls made when the fault occurred (one per
        control period).
    time_s : float
        Last time passed to ``tick()`` (NaN if never called).
    safe_command_sent : bool
        False if writing the safe command to the inner device failed too.
    """

    cause: FaultCause
    message: str
    tick: int
    time_s: float
    safe_command_sent: bool = True


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """Limits checked by :class:`SafetySupervisor`; SI units, pressures absolute.

    Defaults are those of the ``takaiwa2014`` device (9.3 mm bore, 3 mm rod
    (assumed), 50 mm stroke, 0-10 V D/A); build them from a configuration
    with :meth:`from_config`. A limit of ``math.inf`` disables its check.

    Parameters
    ----------
    head_area_m2, annulus_area_m2, rod_area_m2 : float
        Piston areas A1, A2 and rod area (m^2) for fg = p1 A1 - p2 A2 - p_atm A_rod.
    atmospheric_pressure_pa : float
        p_atm (Pa).
    max_force_n : float
        Largest allowed |fg| (N) computed from the measured pressures.
    force_limit_ticks : int
        Consecutive reads with |fg| > max_force_n before a FORCE_LIMIT fault
        (1 = at once).
    min_voltage_v, max_voltage_v : float
        Allowed valve command range (V); outside is COMMAND_INVALID.
    soft_limit_m : float
        Largest allowed |position| (m), x = 0 at mid-stroke; beyond is STROKE_LIMIT.
    max_position_m : float
        Largest |position| (m) the encoder can physically report; beyond is SENSOR_RANGE.
    min_pressure_pa, max_pressure_pa : float
        Plausible absolute chamber pressure range (Pa); outside is SENSOR_RANGE.
    max_acceleration_m_per_s2 : float
        Largest plausible |acceleration| (m/s^2); beyond is SENSOR_RANGE. Default
        50 g (490 m/s^2), the full scale of a typical MEMS accelerometer of such a
        stage (assumed): the platform's own force (15 N on 0.12 kg) gives about
        125 m/s^2, so a larger reading is a broken sensor or a garbled frame (the
        int32 wire maximum reads 2147 m/s^2), and feeding it to the mass
        compensation would drive the valve to its rail.
    max_position_jump_m : float
        Largest plausible encoder change between two reads (m); beyond is POSITION_JUMP.
    watchdog_timeout_s : float
        Longest time (s) between successful reads, checked by ``tick(now_s)``.
    stuck_reads : int
        Consecutive bit-identical samples (every channel) after which, if the valve
        was commanded at least ``stuck_command_v`` away from neutral meanwhile, the
        sensors are taken as frozen (SENSOR_STUCK). Real sensors have noise and a
        hard-driven valve moves the pressure within milliseconds: a sample that
        repeats to the last bit is a dead DAQ or a replayed frame. 0 disables it.
    stuck_command_v : float
        The command deviation from neutral (V) the sensors must respond to.
    """

    head_area_m2: float = _PAPER_HEAD_AREA_M2
    annulus_area_m2: float = _PAPER_HEAD_AREA_M2 - _PAPER_ROD_AREA_M2
    rod_area_m2: float = _PAPER_ROD_AREA_M2
    atmospheric_pressure_pa: float = _ATM_PA
    max_force_n: float = 15.0
    force_limit_ticks: int = 1
    min_voltage_v: float = 0.0
    max_voltage_v: float = 10.0
    soft_limit_m: float = 0.023
    max_position_m: float = 0.030
    min_pressure_pa: float = 0.5 * _ATM_PA
    max_pressure_pa: float = 1.0e6
    max_acceleration_m_per_s2: float = 50.0 * 9.80665
    max_position_jump_m: float = 5e-3
    watchdog_timeout_s: float = 0.05
    stuck_reads: int = 50
    stuck_command_v: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ParameterError(f"SafetyLimits.{f.name}: expected a number, got {v!r}")
        positive = ("head_area_m2", "annulus_area_m2", "max_force_n", "soft_limit_m",
                    "max_position_m", "max_pressure_pa", "max_acceleration_m_per_s2",
                    "max_position_jump_m", "watchdog_timeout_s")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ParameterError(
                    f"SafetyLimits.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("rod_area_m2", "atmospheric_pressure_pa", "min_pressure_pa"):
            if not getattr(self, name) >= 0.0:
                raise ParameterError(
                    f"SafetyLimits.{name}: must be >= 0, got {getattr(self, name)!r}")
        if not (isinstance(self.stuck_reads, int) and self.stuck_reads >= 0):
            raise ParameterError("SafetyLimits.stuck_reads: must be an integer >= 0, "
                                 f"got {self.stuck_reads!r}")
        if not (isinstance(self.force_limit_ticks, int) and self.force_limit_ticks >= 1):
            raise ParameterError("SafetyLimits.force_limit_ticks: must be an integer >= 1, "
                                 f"got {self.force_limit_ticks!r}")
        if not self.max_voltage_v > self.min_voltage_v:
            raise ParameterError(f"SafetyLimits.max_voltage_v: {self.max_voltage_v!r} must be "
                                 f"> min_voltage_v ({self.min_voltage_v!r})")
        if not self.max_pressure_pa > self.min_pressure_pa:
            raise ParameterError(f"SafetyLimits.max_pressure_pa: {self.max_pressure_pa!r} "
                                 f"must be > min_pressure_pa ({self.min_pressure_pa!r})")
        if not self.soft_limit_m <= self.max_position_m:
            raise ParameterError(f"SafetyLimits.soft_limit_m: {self.soft_limit_m!r} must be "
                                 f"<= max_position_m ({self.max_position_m!r})")

    @classmethod
    def from_config(cls, cfg: Any, *, max_force_n: float | None = None,
                    soft_limit_margin_m: float = 2e-3, max_missed_ticks: int = 10,
                    **overrides: Any) -> SafetyLimits:
        """Limits derived from a :class:`palpsim.params.DeviceConfig`.

        Parameters
        ----------
        cfg : DeviceConfig
        max_force_n : float, optional
            Default 1.25 x ``cfg.controller.force_limit_n`` (the reference
            clamp), i.e. 15 N for the paper device, about its full-supply force.
        soft_limit_margin_m : float
            Soft limit = stroke / 2 - margin (m).
        max_missed_ticks : int
            Watchdog timeout = this many control periods.
        **overrides
            Any other :class:`SafetyLimits` field.
        """
        cyl = cfg.cylinder
        half = cyl.stroke_m / 2.0
        values: dict[str, Any] = dict(
            head_area_m2=cyl.head_area_m2,
            annulus_area_m2=cyl.annulus_area_m2,
            rod_area_m2=cyl.rod_area_m2,
            atmospheric_pressure_pa=cfg.pneumatic.atmospheric_pressure_pa,
            max_force_n=(1.25 * cfg.controller.force_limit_n if max_force_n is None
                         else max_force_n),
            min_voltage_v=cfg.dac.min_voltage_v,
            max_voltage_v=cfg.dac.max_voltage_v,
            soft_limit_m=half - soft_limit_margin_m,
            max_position_m=half + 5e-3,  # end stops give a little; more is a broken encoder
            min_pressure_pa=0.5 * cfg.pneumatic.atmospheric_pressure_pa,
            max_pressure_pa=cfg.sensors.pressure_max_pa,
            watchdog_timeout_s=max_missed_ticks * cfg.controller.control_period_s,
            # frozen for 0.25 s (at least 10 samples) while driven hard
            stuck_reads=max(10, int(round(0.25 / cfg.controller.control_period_s))),
        )
        values.update(overrides)
        return cls(**values)

    def generation_force_n(self, head_pressure_pa: float, rod_pressure_pa: float) -> float:
        """fg = p1 A1 - p2 A2 - p_atm A_rod (N), :func:`palpsim.plant.hifi.piston_force_n`."""
        return piston_force_n(head_pressure_pa, rod_pressure_pa, self.head_area_m2,
                              self.annulus_area_m2, self.atmospheric_pressure_pa,
                              self.rod_area_m2)


class SafetySupervisor:
    """A Device that supervises another Device (see the module docstring).

    Parameters
    ----------
    device : Device
        The inner device (simulated or hardware).
    limits : SafetyLimits
        What is checked.

    Notes
    -----
    Typical loop, once per control period::

        sup.tick(now_s)              # watchdog
        m = sup.read()               # sample checks
        fr = 0.0 if sup.faulted else fr
        sup.write(controller(m, fr)) # command checks; safe command when faulted
    """

    def __init__(self, device: Device, limits: SafetyLimits | None = None) -> None:
        self.device = device
        self.limits = limits if limits is not None else SafetyLimits()
        self.n_axes = int(device.n_axes)
        self.neutral_voltage_v = float(device.neutral_voltage_v)
        self._safe = Command.safe(self.n_axes, self.neutral_voltage_v)
        self.fault: Fault | None = None
        self.read_count = 0
        self._now_s = math.nan
        self._last_ok_read_s = math.nan  # tick time of the last successful read
        self._prev_position_m: list[float] | None = None
        self._over_force_ticks = 0
        self._last_sample: list[float] | None = None
        self._cmd_drive_v = 0.0
        self._same_reads = 0  # consecutive bit-identical samples
        self._drive_v = 0.0  # largest |command - neutral| sent during that streak

    # -- status --------------------------------------------------------------
    @property
    def faulted(self) -> bool:
        """True while a fault is latched: the controller must zero its force reference."""
        return self.fault is not None

    @property
    def unwrapped(self) -> Device:
        """The innermost device (through nested wrappers)."""
        d = self.device
        return d.unwrapped if hasattr(d, "unwrapped") else d

    def reset_fault(self) -> Fault | None:
        """Clear the latched fault (operator acknowledgement); return it.

        The jump and watchdog references restart, so the next read is not
        compared with a sample taken before the reset.
        """
        fault, self.fault = self.fault, None
        self._prev_position_m = None
        self._last_sample, self._same_reads, self._drive_v = None, 0, 0.0
        self._last_ok_read_s = math.nan
        self._over_force_ticks = 0
        return fault

    # -- Device contract -----------------------------------------------------
    def open(self) -> None:
        try:
            self.device.open()
        except DeviceError as exc:
            self._trip(FaultCause.DEVICE_ERROR, f"open: {exc}")
            raise

    def read(self) -> Measurement:
        """Read the inner device and check the sample; faults never raise (except
        DeviceError from the inner device, which is re-raised after the fault)."""
        self.read_count += 1
        try:
            m = self.device.read()
        except DeviceError as exc:
            self._trip(FaultCause.DEVICE_ERROR, f"read: {exc}")
            raise
        problem = self._check_measurement(m) or self._check_stuck(m.data)
        if problem is None:
            self._last_ok_read_s = self._now_s
        elif self.fault is None:
            self._trip(*problem)
        return m

    def write(self, command: Command) -> None:
        """Send ``command`` if valid and no fault is latched, otherwise the safe command."""
        if self.fault is None:
            problem = self._check_command(command)
            if problem is not None:
                self._trip(FaultCause.COMMAND_INVALID, problem)  # sends the safe command
                return
            if self._cmd_drive_v > self._drive_v:  # for the frozen-sensor check
                self._drive_v = self._cmd_drive_v
        else:
            command = self._safe
        try:
            self.device.write(command)
        except DeviceError as exc:
            self._trip(FaultCause.DEVICE_ERROR, f"write: {exc}")
            raise

    def close(self) -> None:
        """Valve to neutral (best effort), then close the inner device."""
        try:
            self.device.write(self._safe)
        except DeviceError:
            pass  # closing anyway; the inner close reports a dead device
        self.device.close()

    # -- watchdog ------------------------------------------------------------
    def tick(self, now_s: float) -> bool:
        """Advance the supervisor's time to ``now_s`` (s) and run the watchdog.

        Call once per control period before ``read()``. Returns ``faulted``.
        """
        t_s = self._finite_time(now_s)
        if t_s is None:
            return self.faulted
        self._now_s = t_s
        if math.isnan(self._last_ok_read_s):
            self._last_ok_read_s = self._now_s  # the watchdog starts at the first tick
        self.check_watchdog(self._now_s)
        return self.faulted

    def check_watchdog(self, now_s: float) -> bool:
        """Fault with WATCHDOG if no successful read happened within the timeout.

        Returns ``faulted``. Does not advance time (see :meth:`tick`).
        """
        if self._finite_time(now_s) is None:
            return self.faulted
        if self.fault is None and not math.isnan(self._last_ok_read_s):
            gap = now_s - self._last_ok_read_s
            if gap > self.limits.watchdog_timeout_s:
                self._trip(FaultCause.WATCHDOG,
                           f"watchdog: no successful read for {gap:.6g} s "
                           f"(limit {self.limits.watchdog_timeout_s:g} s)")
        return self.faulted

    # -- internals -----------------------------------------------------------
    def _finite_time(self, now_s: Any) -> float | None:
        """``now_s`` as a float, or None after a WATCHDOG fault when it is not a finite
        number: a broken clock must not switch the watchdog off."""
        try:
            t_s = float(now_s)
        except (TypeError, ValueError):
            t_s = math.nan
        if math.isfinite(t_s):
            return t_s
        self._trip(FaultCause.WATCHDOG, f"watchdog: time stamp {now_s!r} is not a finite "
                                        "number")
        return None

    def _trip(self, cause: FaultCause, message: str) -> None:
        """Enter the safe state and latch the first fault."""
        sent = True
        try:
            self.device.write(self._safe)
        except DeviceError:
            sent = False
        if self.fault is None:
            self.fault = Fault(cause, message, self.read_count, self._now_s, sent)

    def _check_command(self, command: Command) -> str | None:
        v = getattr(command, "valve_voltage_v", None)
        if v is None or getattr(v, "shape", None) != (self.n_axes,):
            return (f"command: expected valve_voltage_v of shape ({self.n_axes},), got "
                    f"{getattr(v, 'shape', v)!r}")
        if getattr(getattr(v, "dtype", None), "kind", "") not in ("f", "i", "u"):
            return (f"command: valve_voltage_v must be real numbers, got dtype "
                    f"{getattr(v, 'dtype', type(v).__name__)}")
        lim = self.limits
        drive = 0.0
        for i in range(self.n_axes):
            u = float(v[i])
            if math.isnan(u):
                return f"command: valve_voltage_v[{i}] is NaN"
            if not lim.min_voltage_v <= u <= lim.max_voltage_v:
                return (f"command: valve_voltage_v[{i}] = {u:g} V outside "
                        f"[{lim.min_voltage_v:g}, {lim.max_voltage_v:g}] V")
            drive = max(drive, abs(u - self.neutral_voltage_v))
        self._cmd_drive_v = drive  # largest |command - neutral| (V)
        return None

    def _check_measurement(self, m: Measurement) -> tuple[FaultCause, str] | None:
        """The first problem of the sample, in order NaN, range, jump, stroke, force."""
        d = m.data
        if d.shape[1] != self.n_axes:
            return FaultCause.SENSOR_RANGE, (f"measurement: {d.shape[1]} axes, expected "
                                             f"{self.n_axes}")
        return (self._check_nan(d) or self._check_ranges(d) or self._check_jump(d)
                or self._check_stroke(d) or self._check_force(d))

    _SENSORS = (("head_pressure_pa", HEAD_PRESSURE), ("rod_pressure_pa", ROD_PRESSURE),
                ("position_m", POSITION), ("acceleration_m_per_s2", ACCELERATION))

    def _check_stuck(self, d: np.ndarray) -> tuple[FaultCause, str] | None:
        """Frozen sensors: ``stuck_reads`` bit-identical samples while the valve was
        driven at least ``stuck_command_v`` from neutral."""
        lim = self.limits
        if lim.stuck_reads == 0:
            return None
        # plain floats, NaN (an absent force sensor) left out: a cheap exact comparison
        sample = [x for x in d.ravel().tolist() if x == x]
        if sample == self._last_sample:
            self._same_reads += 1
        else:
            self._last_sample = sample
            self._same_reads, self._drive_v = 0, 0.0
        if self._same_reads >= lim.stuck_reads and self._drive_v >= lim.stuck_command_v:
            return FaultCause.SENSOR_STUCK, (
                f"sensor: every reading unchanged for {self._same_reads} samples while the "
                f"valve was driven {self._drive_v:.3g} V from neutral (stuck sensors or DAQ)")
        return None

    def _check_nan(self, d: np.ndarray) -> tuple[FaultCause, str] | None:
        for name, row in self._SENSORS:  # the force sensor may be NaN: not fitted
            for i in range(self.n_axes):
                if math.isnan(d[row, i]):
                    return FaultCause.SENSOR_NAN, f"sensor: {name}[{i}] is NaN"
        return None

    def _check_ranges(self, d: np.ndarray) -> tuple[FaultCause, str] | None:
        lim = self.limits
        for name, row in self._SENSORS[:2]:
            for i in range(self.n_axes):
                p = float(d[row, i])
                if not lim.min_pressure_pa <= p <= lim.max_pressure_pa:
                    return FaultCause.SENSOR_RANGE, (
                        f"sensor: {name}[{i}] = {p:g} Pa outside "
                        f"[{lim.min_pressure_pa:g}, {lim.max_pressure_pa:g}] Pa")
        for i in range(self.n_axes):
            x = float(d[POSITION, i])
            if not abs(x) <= lim.max_position_m:
                return FaultCause.SENSOR_RANGE, (
                    f"sensor: position_m[{i}] = {x:g} m beyond +-{lim.max_position_m:g} m")
            a = float(d[ACCELERATION, i])
            if not abs(a) <= lim.max_acceleration_m_per_s2:
                return FaultCause.SENSOR_RANGE, (
                    f"sensor: acceleration_m_per_s2[{i}] = {a:g} beyond "
                    f"+-{lim.max_acceleration_m_per_s2:g} m/s^2")
            f = float(d[FORCE_SENSOR, i])
            if math.isinf(f):  # NaN means "no force sensor": allowed
                return FaultCause.SENSOR_RANGE, f"sensor: force_sensor_n[{i}] = {f!r}"
        return None

    def _check_jump(self, d: np.ndarray) -> tuple[FaultCause, str] | None:
        prev = self._prev_position_m
        self._prev_position_m = [float(d[POSITION, i]) for i in range(self.n_axes)]
        if prev is not None:
            for i in range(self.n_axes):
                jump = abs(self._prev_position_m[i] - prev[i])
                if jump > self.limits.max_position_jump_m:
                    return FaultCause.POSITION_JUMP, (
                        f"sensor: position_m[{i}] jumped {jump:g} m in one tick "
                        f"(limit {self.limits.max_position_jump_m:g} m)")
        return None

    def _check_stroke(self, d: np.ndarray) -> tuple[FaultCause, str] | None:
        for i in range(self.n_axes):
            x = float(d[POSITION, i])
            if abs(x) > self.limits.soft_limit_m:
                return FaultCause.STROKE_LIMIT, (
                    f"stroke: position_m[{i}] = {x:g} m beyond the soft limit "
                    f"+-{self.limits.soft_limit_m:g} m")
        return None

    def _check_force(self, d: np.ndarray) -> tuple[FaultCause, str] | None:
        """|fg| beyond the limit for ``force_limit_ticks`` consecutive reads."""
        lim = self.limits
        problem = None
        for i in range(self.n_axes):
            fg = lim.generation_force_n(float(d[HEAD_PRESSURE, i]), float(d[ROD_PRESSURE, i]))
            if abs(fg) > lim.max_force_n:
                problem = (FaultCause.FORCE_LIMIT, f"force: generation force fg[{i}] = "
                           f"{fg:.4g} N beyond +-{lim.max_force_n:g} N")
                break
        self._over_force_ticks = self._over_force_ticks + 1 if problem else 0
        if problem and self._over_force_ticks >= lim.force_limit_ticks:
            return problem
        return None

"""The haptic loop: device.read -> controller.step -> device.write, at a fixed rate.

Knows only the Device contract and the controller contract
(``step(meas, force_reference_n) -> Command``); the caller builds the device,
controller and supervisor and hands them in (:mod:`palpsim.assemble`). A safety supervisor, if
given, *is* the device the loop talks to (it wraps the raw one) and is asked
``check_watchdog(now_s)`` every tick; once it reports ``faulted`` the loop
stops. Every exit writes ``Command.safe`` straight to the raw device and
flushes the recording.
"""

from __future__ import annotations

import gc
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..device.contract import Device, DeviceError, DeviceTimeout
from ..messages import Command
from ..recording import CHANNELS
from .bus import StateBus
from .clock import NS_PER_S, Clock
from .loop import FixedRateLoop, LoopFault, LoopStats
from .recorder import Recorder

__all__ = ["ControlLoop", "bus_layout", "recorder_channels", "warm_up"]

WARM_UP_TIMEOUT_S = 300.0
"""How long the untimed warm-up may take before it counts as a stalled device (s): the
first calls compile the kernels, which took 78 s for the simulated device on a cold
cache on a busy 2-core host. The warm-up writes only the safe command, so a long limit
here leaves the valves at neutral while it waits."""

# recorded names of the Measurement rows (palpsim.layout order) and of the controller's
# arrays, in the one recording schema (palpsim.recording.CHANNELS: units from there)
MEASUREMENT_CHANNELS = ("head_pressure_pa", "rod_pressure_pa", "encoder_position_m",
                        "accelerometer_m_per_s2", "force_sensor_n")
_CONTROLLER_ARRAYS = (("force_n", "measured_force_n"), ("force_demand_n", "force_demand_n"),
                      ("reference_force_n", "reference_force_n"))


def warm_up(dev, ctl, n_ticks: int = 3) -> None:
    """A few untimed read/step/write cycles (valves at neutral) before the loop starts.

    The first calls compile numba kernels and fill caches; inside the loop they
    would be a late tick or a supervisor watchdog fault. The controller is reset
    afterwards. A controller that is primed before each deadline (``prime()``) is primed
    here too: its first, slowest priming calls are spent outside the loop.
    """
    safe = Command.safe(dev.n_axes, dev.neutral_voltage_v)
    prime = getattr(ctl, "prime", None)
    for _ in range(n_ticks):
        ctl.step(dev.read(), None)
        if prime is not None:
            prime()
        dev.write(safe)
    reset = getattr(ctl, "reset", None)
    if reset is not None:
        reset()



def recorder_channels(n_axes: int, controller: Any = None) -> dict[str, tuple[tuple, str]]:
    """``name -> (shape, unit)`` of what the loop records, in the recording schema."""
    names = ["lateness_s", "device_time_s", *MEASUREMENT_CHANNELS, "valve_voltage_v"]
    names += [rec for attr, rec in _CONTROLLER_ARRAYS
              if controller is not None and hasattr(controller, attr)]
    return {n: (() if n in ("lateness_s", "device_time_s") else (n_axes,), CHANNELS[n][0])
            for n in names}


def bus_layout(n_axes: int) -> dict[str, tuple]:
    return {"time_s": (), "tick": (), "faulted": (),
            "position_m": (n_axes,), "force_n": (n_axes,), "reference_force_n": (n_axes,),
            "force_sensor_n": (n_axes,), "head_pressure_pa": (n_axes,),
            "rod_pressure_pa": (n_axes,), "valve_voltage_v": (n_axes,)}


class ControlLoop:
    """Run a controller against a device at a fixed rate, fail-safe.

    Parameters
    ----------
    device : Device
        The raw device (the safe command is always written to it directly).
    controller : object
        ``step(meas, force_reference_n) -> Command``.
    period_s : float
        Control period (s).
    clock : Clock, optional
        Real clock by default; ``SimClock`` in tests.
    supervisor : object, optional
        A Device wrapping ``device`` (``palpsim.device.safety.SafetySupervisor``)
        with ``faulted``, ``fault`` and ``tick(now_s)`` or ``check_watchdog(now_s)``,
        called before each read; the loop reads and writes through it.
    recorder : Recorder, optional
        Receives one row per tick (channels from ``recorder_channels``).
    bus : StateBus, optional
        Receives one snapshot per tick (layout ``bus_layout``).
    reference : callable, optional
        ``reference(t_s, out)`` fills the force reference (N) for time ``t_s``.
    max_lateness_s : float, optional
        Lateness watchdog (s), default 5 periods; ``None`` = off.
    stall_timeout_s : float, optional
        Stall watchdog (s, wall time), off by default: a thread outside the loop
        writes the safe command straight to the raw device when no tick has
        finished for this long (a ``read()`` or ``write()`` that blocks), stops
        the loop, and calls ``on_stall(message)``. The supervisor's own watchdog
        cannot do this: it runs in the blocked thread.
    on_stall : callable, optional
        Called from the watchdog thread after the safe command (the CLI ends the
        process there, since the blocked call may never return).
    **loop_kw
        ``realtime``, ``cpu``, ``cpu_latency_us``, ``prime_lead_s``, ``handle_signals``,
        ``window`` for ``FixedRateLoop``; with ``prime_lead_s`` the controller's
        ``prime()``, if it has one, runs that long before each deadline.
    """

    def __init__(self, device: Device, controller: Any, *, period_s: float,
                 clock: Clock | None = None, supervisor: Any = None,
                 recorder: Recorder | None = None, bus: StateBus | None = None,
                 reference: Callable[[float, np.ndarray], None] | None = None,
                 max_lateness_s: float | None | str = "default",
                 stall_timeout_s: float | None = None,
                 on_stall: Callable[[str], None] | None = None, **loop_kw: Any) -> None:
        self.device = device
        self.stall_timeout_s = stall_timeout_s
        self.on_stall = on_stall
        self.stalled: str | None = None
        self._progress_ns = 0
        self.io = supervisor if supervisor is not None else device
        self.supervisor = supervisor
        self.controller = controller
        self.recorder = recorder
        self.bus = bus
        self.reference = reference
        if max_lateness_s == "default":
            max_lateness_s = 5.0 * period_s
        self.loop = FixedRateLoop(period_s, clock, max_lateness_s=max_lateness_s, **loop_kw)
        self.n_axes = int(device.n_axes)
        self.safe_command = Command.safe(self.n_axes, device.neutral_voltage_v)
        self._ref = np.zeros(self.n_axes)
        self.safe_writes = 0
        self.safe_error: str | None = None

    # Longer than 60 lines on purpose: ``tick`` is the 1 kHz path. It closes over
    # buffers and bound methods resolved once here (recorder rows, bus fields, the
    # supervisor's tick), so a slot does no attribute look-up or allocation.
    def run(self, *, duration_s: float | None = None,
            n_ticks: int | None = None) -> LoopStats:
        """Run until the duration, a fault, a signal or ``stop()``; device left safe."""
        io, ctl, rec, bus, sup = (self.io, self.controller, self.recorder, self.bus,
                                  self.supervisor)
        loop = self.loop
        clock = loop.clock
        ref = self._ref
        reference = self.reference
        ref_arg = ref if reference is not None else None
        perf = time.perf_counter_ns
        arrays = [getattr(ctl, n, None) for n, _ in _CONTROLLER_ARRAYS]
        if rec is not None:
            rb_lat, rb_dev_t = rec.buffer("lateness_s"), rec.buffer("device_time_s")
            rb_t = rec.buffer("time_s")
            rb_meas = [rec.buffer(n) for n in MEASUREMENT_CHANNELS]
            rb_u = rec.buffer("valve_voltage_v")
            rb_ctl = [(rec.buffer(n), a) for (_, n), a in zip(_CONTROLLER_ARRAYS, arrays)
                      if a is not None and n in rec.channels]
        if bus is not None:
            bf = {k: bus.field(k) for k in bus.layout}
            # a new run is not faulted: a bus shared with an earlier run that faulted (the
            # trainer's "restart the loop") kept faulted = 1 and its banner after restart
            bf["faulted"][...] = 0.0
        sup_tick = getattr(sup, "tick", None)
        t_start_ns = clock.now_ns()

        watched = self.stall_timeout_s is not None  # no stall bookkeeping when it is off

        def tick(k: int, t_s: float) -> None:
            if watched and not self._progress_ns:  # the watchdog counts from the first tick
                self._progress_ns = time.monotonic_ns()
            try:
                if sup is not None:
                    now_s = (clock.now_ns() - t_start_ns) / NS_PER_S
                    if sup_tick is not None:
                        sup_tick(now_s)  # advances the supervisor's time, runs its watchdog
                    else:
                        sup.check_watchdog(now_s)
                    if sup.faulted:
                        raise LoopFault("supervisor", _fault_text(sup))
                meas = io.read()
                if sup is not None and sup.faulted:
                    raise LoopFault("supervisor", _fault_text(sup))
                if reference is not None:
                    reference(t_s, ref)
                t0 = perf()
                cmd = ctl.step(meas, ref_arg)
                loop.record_step_ns(perf() - t0)
                if watched and self.stalled is not None:  # the watchdog set the valves safe
                    raise LoopFault("stalled", self.stalled)
                io.write(cmd)
            except DeviceError as exc:
                cause = "device_timeout" if isinstance(exc, DeviceTimeout) else "device_error"
                raise LoopFault(cause, str(exc)) from exc
            if sup is not None and sup.faulted:
                raise LoopFault("supervisor", _fault_text(sup))
            if rec is not None:
                r = rec.begin_row()
                rb_t[r] = t_s
                rb_lat[r] = (clock.now_ns() - t_start_ns) / NS_PER_S - t_s
                rb_dev_t[r] = meas.time_s
                for buf, row in zip(rb_meas, meas.data):
                    buf[r] = row
                rb_u[r] = cmd.valve_voltage_v
                for buf, a in rb_ctl:
                    buf[r] = a
                try:
                    rec.end_row()
                except OSError as exc:  # disk full (checked before HDF5 fails) or gone
                    raise LoopFault("recorder", str(exc)) from exc
            if bus is not None:
                bf["time_s"][...] = t_s
                bf["tick"][...] = k
                bf["position_m"][:] = meas.position_m
                bf["force_sensor_n"][:] = meas.force_sensor_n
                bf["head_pressure_pa"][:] = meas.head_pressure_pa
                bf["rod_pressure_pa"][:] = meas.rod_pressure_pa
                bf["valve_voltage_v"][:] = cmd.valve_voltage_v
                if arrays[0] is not None:
                    bf["force_n"][:] = arrays[0]
                bf["reference_force_n"][:] = ref if arrays[2] is None else arrays[2]
                bus.publish()
            if watched:
                self._progress_ns = time.monotonic_ns()

        self._progress_ns = 0  # set by the first tick: entering the loop (gc) is not a stall
        self.stalled = None
        watchdog = self._start_stall_watchdog()

        def safe() -> None:
            if watchdog is not None:  # disarmed before the final safe write and flush
                watchdog[0].set()
                watchdog[1].join(1.0)
            self._safe()

        try:
            stats = loop.run(tick, duration_s=duration_s, n_ticks=n_ticks, safe=safe,
                             prime=getattr(ctl, "prime", None))
        finally:
            if watchdog is not None:
                watchdog[0].set()
        if self.stalled is not None:
            stats.fault = self.stalled
            stats.stop_reason = "fault:stalled"
        if sup is not None and getattr(sup, "faulted", False) and stats.fault is None:
            stats.fault = f"supervisor: {_fault_text(sup)}"
        if self.safe_error:
            stats.notes.append(f"safe command write failed: {self.safe_error}")
        return stats

    def stop(self, reason: str = "stopped") -> None:
        self.loop.stop(reason)

    def warm_up(self, n_ticks: int = 3, timeout_s: float = WARM_UP_TIMEOUT_S) -> None:
        """:func:`warm_up` of the raw device and the controller, watched like the loop:
        with a stall watchdog set, a device call that blocks here (the very first read)
        also ends in the safe state (after ``timeout_s``: the first calls compile)."""
        # the loop's start collects and freezes the heap (no GC pause in a tick); done here,
        # before the warm-up's last command, that full collection (half a second in a big
        # process) cannot open a gap in which the rig's firmware watchdog fires; the
        # loop's own collection then only sees what came after
        gc.collect()
        gc.freeze()
        watchdog = None
        if self.stall_timeout_s is not None:
            self._progress_ns = time.monotonic_ns()
            self.stalled = None
            watchdog = self._start_stall_watchdog(max(timeout_s, self.stall_timeout_s))
        try:
            warm_up(self.device, self.controller, n_ticks)
        except BaseException:
            gc.unfreeze()  # no loop will run to undo the freeze
            raise
        finally:
            if watchdog is not None:
                watchdog[0].set()
        if self.stalled is not None:
            raise DeviceError(f"warm-up: {self.stalled}")

    def _start_stall_watchdog(self, timeout_s: float | None = None
                              ) -> tuple[threading.Event, threading.Thread] | None:
        """The stall watchdog thread (see ``stall_timeout_s``) and its stop event."""
        timeout_s = self.stall_timeout_s if timeout_s is None else timeout_s
        if timeout_s is None:
            return None
        done = threading.Event()
        limit_ns = int(timeout_s * 1e9)

        def watch() -> None:
            while not done.wait(min(timeout_s / 4, 0.25)):
                last = self._progress_ns
                quiet = time.monotonic_ns() - last
                if last and quiet > limit_ns:
                    self.stalled = (f"stalled: no tick finished for {quiet / 1e9:.3g} s "
                                    f"(limit {timeout_s:g} s): the device blocked")
                    try:
                        self.device.write(self.safe_command)  # straight to the raw device
                        self.safe_writes += 1
                    except Exception as exc:  # noqa: BLE001 - report, still stop
                        self.safe_error = f"{type(exc).__name__}: {exc}"
                    self.loop.stop("fault:stalled")
                    # on_stall may end the process: a per-CPU request would outlive it
                    self.loop.release_cpu_latency()  # (says so itself if it cannot)
                    if self.on_stall is not None:
                        self.on_stall(self.stalled)
                    return
        th = threading.Thread(target=watch, name="palpsim-stall-watchdog", daemon=True)
        th.start()
        return done, th

    def _safe(self) -> None:
        """Valves to neutral (straight to the raw device), then flush the recording."""
        try:
            self.device.write(self.safe_command)
            self.safe_writes += 1
        except Exception as exc:  # noqa: BLE001 - the device may be gone; still flush
            self.safe_error = f"{type(exc).__name__}: {exc}"
        finally:
            if self.bus is not None:
                self.bus.field("faulted")[...] = 1.0 if self.loop._stop_reason and \
                    self.loop._stop_reason.startswith(("fault", "exception")) else 0.0
                self.bus.field("valve_voltage_v")[:] = self.safe_command.valve_voltage_v
                self.bus.publish()
            if self.recorder is not None:
                try:
                    self.recorder.flush()
                except OSError as exc:  # a full disk: the rows flushed before stay readable
                    self.loop.stats.notes.append(f"recording ended early: {exc}")


def _fault_text(sup: Any) -> str:
    f = getattr(sup, "fault", None)
    if f is None:
        return "faulted"
    if isinstance(f, tuple):
        return ": ".join(str(x) for x in f)
    cause, msg = getattr(f, "cause", None), getattr(f, "message", None)
    cause = getattr(cause, "value", cause)  # an enum member
    return f"{cause}: {msg}" if cause is not None else str(f)

"""rt-check: how well does this machine hold a control rate? And the ``run`` driver.

``rt_check`` runs the real loop (MonotonicClock, SCHED_FIFO and CPU pinning
when permitted) with the real controller against the simulated device, the
safety supervisor and the state bus in between, exactly as ``palpsim run
--backend sim`` does, and returns the timing statistics.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..device.contract import Command
from ..params import DeviceConfig, ParameterError, preset
from .bus import StateBus
from .control_loop import (
    ControlLoop,
    bus_layout,
    make_controller,
    make_device,
    make_supervisor,
    recorder_channels,
)
from .loop import LoopStats
from .recorder import Recorder

__all__ = ["config_for_rate", "open_backend", "rt_check", "run_backend", "warm_up"]


def config_for_rate(config: DeviceConfig, rate_hz: float) -> DeviceConfig:
    """``config`` with ``control_period_s = 1/rate_hz`` (plant step adjusted to divide it)."""
    if not (isinstance(rate_hz, (int, float)) and 0.0 < rate_hz <= 20_000.0):
        raise ParameterError(f"rate_hz: {rate_hz!r} is out of range, allowed > 0 and <= 20000")
    period = 1.0 / rate_hz
    c = config.controller
    sub = max(1, round(period / c.plant_step_s))
    return config.replace(controller=c.replace(control_period_s=period,
                                               plant_step_s=period / sub))


def _pick_cpu() -> int | None:
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    return cpus[-1] if len(cpus) > 1 else None


def _summary(stats: LoopStats, **extra: Any) -> dict:
    out = {
        "rate_hz": 1.0 / stats.period_s,
        "ticks": stats.ticks,
        "missed_slots": stats.missed_slots,
        "resyncs": stats.resyncs,
        "p50_period_error_us": stats.period_error_us_p50,
        "p99_period_error_us": stats.period_error_us_p99,
        "max_period_error_us": stats.period_error_us_max,
        "p50_lateness_us": stats.lateness_us_p50,
        "p99_lateness_us": stats.lateness_us_p99,
        "max_lateness_us": stats.lateness_us_max,
        "controller_step_us": stats.step_us_p99,
        "controller_step_us_p50": stats.step_us_p50,
        "controller_step_us_max": stats.step_us_max,
        "p99_tick_work_us": stats.work_us_p99,
        "elapsed_s": stats.elapsed_s,
        "stop_reason": stats.stop_reason,
        "fault": stats.fault,
        "realtime": stats.realtime,
        "notes": list(stats.notes),
    }
    out.update(extra)
    return out


def rt_check(rate_hz: float, duration_s: float, config: DeviceConfig | None = None, *,
             realtime: bool = True, record: str | Path | None = None) -> dict:
    """Run the control loop at ``rate_hz`` for ``duration_s`` and report its timing.

    Parameters
    ----------
    rate_hz : float
        Control rate (Hz); the configuration's control period is replaced.
    duration_s : float
        Run length (s).
    config : DeviceConfig, optional
        Default ``palpsim.params.preset()``.
    realtime : bool
        Try SCHED_FIFO and CPU pinning (falls back silently, see ``notes``).
    record : path, optional
        Also record the run to HDF5 (adds the recorder's cost to the loop).

    Returns
    -------
    dict
        ``p99_period_error_us``, ``p99_lateness_us``, ``missed_slots``,
        ``controller_step_us`` (p99) plus p50/max values, the stop reason,
        fault, scheduling notes and which device/controller ran.
    """
    if not (isinstance(duration_s, (int, float)) and 0.0 < duration_s <= 3600.0):
        raise ParameterError(f"duration_s: {duration_s!r} is out of range, allowed > 0 "
                             "and <= 3600")
    cfg = config_for_rate(config if config is not None else preset(), rate_hz)
    dev = make_device(cfg)
    ctl = make_controller(cfg)
    sup = make_supervisor(dev, cfg)
    stats, _ = _run(cfg, dev, ctl, sup, duration_s, record, realtime=realtime,
                    max_lateness_s=None, handle_signals=True)
    return _summary(stats, duration_s=duration_s, device=type(dev).__name__,
                    controller=type(ctl).__name__,
                    supervisor=type(sup).__name__ if sup is not None else None)


def _run(cfg, dev, ctl, sup, duration_s, record, **loop_kw) -> tuple[LoopStats, ControlLoop]:
    period = cfg.controller.control_period_s
    rec = None
    if record is not None:
        rec = Recorder(record, recorder_channels(cfg.n_axes, ctl), sample_period_s=period,
                       flush_interval_s=0.25, config=cfg,
                       attrs={"device": type(dev).__name__, "controller": type(ctl).__name__})
    bus = StateBus(bus_layout(cfg.n_axes), history=512,
                   history_decimation=max(1, round(0.01 / period)))
    io = sup if sup is not None else dev
    loop = ControlLoop(dev, ctl, period_s=period, supervisor=sup, recorder=rec, bus=bus,
                       cpu=_pick_cpu(), **loop_kw)
    stats = None
    try:
        io.open()
        warm_up(dev, ctl)
        stats = loop.run(duration_s=duration_s)
    finally:
        try:
            io.close()
        finally:
            if rec is not None:
                final = {} if stats is None else {
                    k: v for k, v in stats.as_dict().items() if not isinstance(v, float)
                    or v == v}
                rec.close(final_attrs={f"stats_{k}": v for k, v in final.items()})
    return stats, loop


def warm_up(dev, ctl, n_ticks: int = 3) -> None:
    """A few untimed read/step/write cycles (valves at neutral) before the loop starts.

    The first calls compile numba kernels and fill caches; inside the loop they
    would be a late tick or a supervisor watchdog fault. The controller is reset
    afterwards.
    """
    safe = Command.safe(dev.n_axes, dev.neutral_voltage_v)
    for _ in range(n_ticks):
        ctl.step(dev.read(), None)
        dev.write(safe)
    reset = getattr(ctl, "reset", None)
    if reset is not None:
        reset()


def open_backend(backend: str, cfg: DeviceConfig, port: str | None = None):
    """The Device for ``run --backend``: ``sim``, ``serial`` (needs ``port``) or ``nidaq``."""
    if backend == "sim":
        return make_device(cfg)
    if backend == "serial":
        if not port:
            raise ParameterError("--port: the serial backend needs a port (a device path, "
                                 "a pty from 'palpsim virtual-rig --pty', or socket://HOST:PORT)")
        from ..device.serial_backend import SerialDevice
        return SerialDevice(port, cfg)
    if backend == "nidaq":
        from ..device.nidaq_backend import NidaqDevice
        return NidaqDevice(cfg)
    raise ParameterError(f"--backend: unknown backend {backend!r} (sim, serial, nidaq)")


def run_backend(backend: str, duration_s: float, config: DeviceConfig | None = None, *,
                port: str | None = None, record: str | Path | None = None,
                realtime: bool = True) -> dict:
    """The real-time loop (real controller, supervisor) against a backend; returns the summary.

    Faults (device errors, watchdog, supervisor) end the run in the safe state
    and are reported in the summary's ``fault``; the recording is closed.
    """
    cfg = config if config is not None else preset()
    dev = open_backend(backend, cfg, port)
    ctl = make_controller(cfg)
    sup = make_supervisor(dev, cfg)
    stats, _ = _run(cfg, dev, ctl, sup, duration_s, record, realtime=realtime,
                    handle_signals=True)
    return _summary(stats, duration_s=duration_s, backend=backend, device=type(dev).__name__,
                    controller=type(ctl).__name__, record=str(record) if record else None)

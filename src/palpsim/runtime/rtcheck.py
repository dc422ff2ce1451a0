"""Run wired parts at a fixed rate and summarise the timing: the core of ``rt-check`` and ``run``.

The runtime builds nothing: :func:`run_system` receives the raw device, the
controller and the safety supervisor from its caller (:mod:`palpsim.assemble`
wires them for the CLI and the trainer), runs the real loop (MonotonicClock,
SCHED_FIFO and CPU pinning when permitted) with the state bus, and returns the
timing statistics with the names of the three parts that ran.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from ..device.contract import Device
from ..params import DeviceConfig, ParameterError
from .bus import StateBus
from .clock import MonotonicClock
from .control_loop import ControlLoop, bus_layout, recorder_channels, warm_up
from .loop import LoopStats, check_cpu_latency, check_prime_lead
from .recorder import Recorder

BLOCKING_NOT_CHECKED = ("a device call that blocks: no stall watchdog in this run (the "
                        "supervisor's own watchdog runs in the loop's thread)")
"""Named in a run summary (``not_checked``) when the run has no stall watchdog."""

__all__ = ["BLOCKING_NOT_CHECKED", "CPU_LATENCY_US", "PRIME_LEAD_S", "SLEEP_SPIN_S",
           "check_cpu_latency", "check_duration", "check_prime_lead", "check_spin",
           "config_for_rate", "parts_named", "run_system", "warm_up"]

SLEEP_SPIN_S = 300e-6
"""The final busy-wait before each deadline by default (s): the loop sleeps the rest."""


CPU_LATENCY_US = 0
"""The wake-up latency ``rt-check`` and ``run`` hold on the loop's CPU by default (us;
``FixedRateLoop(cpu_latency_us)``): 0, the CPU polls instead of halting when idle
(docs/runtime.md has what it gains and costs)."""


PRIME_LEAD_S = 40e-6
"""How long before each deadline :func:`run_system` and the trainer prime the controller
by default (s; ``ForceController.prime``, ``FixedRateLoop(prime_lead_s)``): longer than
most cold priming calls (their p99 4-27 us in most runs of bench/rt_wait.py, 166 us in
a noisy hour's worst), short enough that little runs between it and the step
(docs/runtime.md has what it gains)."""


def check_spin(spin_s: float, period_s: float) -> float:
    """The busy-wait before each deadline (s), at most the period (the loop then never
    sleeps and its core stays busy; docs/runtime.md has what it gains and costs)."""
    if isinstance(spin_s, bool) or not isinstance(spin_s, (int, float)) \
            or not 0.0 <= spin_s <= 1.0:
        raise ParameterError(f"spin_s: {spin_s!r} is out of range, allowed >= 0 and <= 1 s")
    return min(float(spin_s), float(period_s))


def config_for_rate(config: DeviceConfig, rate_hz: float) -> DeviceConfig:
    """``config`` with ``control_period_s = 1/rate_hz`` and the plant step the longest that
    divides it and is no longer than ``config``'s (the accuracy study validated that
    step, not a coarser one: docs/simulation.md)."""
    if not (isinstance(rate_hz, (int, float)) and 0.0 < rate_hz <= 20_000.0):
        raise ParameterError(f"rate_hz: {rate_hz!r} is out of range, allowed > 0 and <= 20000")
    period = 1.0 / rate_hz
    c = config.controller
    sub = max(1, math.ceil(period / c.plant_step_s - 1e-9))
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
        "prime_us_p99": stats.prime_us_p99 if stats.primed else None,  # None: not primed
        "prime_us_max": stats.prime_us_max if stats.primed else None,
        "primed": stats.primed,
        "elapsed_s": stats.elapsed_s,
        "stop_reason": stats.stop_reason,
        "fault": stats.fault,
        "realtime": stats.realtime,
        "notes": list(stats.notes),
    }
    out.update(extra)
    return out


def check_duration(duration_s: float) -> float:
    if not (isinstance(duration_s, (int, float)) and 0.0 < duration_s <= 3600.0):
        raise ParameterError(f"duration_s: {duration_s!r} is out of range, allowed > 0 "
                             "and <= 3600")
    return float(duration_s)


def parts_named(device: Any, controller: Any, supervisor: Any) -> dict[str, str | None]:
    """The names every run summary carries: which device, controller and supervisor ran."""
    return {"device": type(device).__name__, "controller": type(controller).__name__,
            "supervisor": type(supervisor).__name__ if supervisor is not None else None}


def run_system(cfg: DeviceConfig, device: Device, controller: Any, supervisor: Any,
               duration_s: float, record: str | Path | None = None, *,
               n_ticks: int | None = None, spin_s: float = SLEEP_SPIN_S,
               cpu_latency_us: int | None = None, prime_lead_s: float | None = PRIME_LEAD_S,
               **loop_kw: Any) -> dict:
    """Run ``controller`` against ``device`` through ``supervisor`` for ``duration_s``.

    Parameters
    ----------
    cfg : DeviceConfig
        The configuration the parts were built from (period, recording attributes).
    device : Device
        The raw device (the safe command is written straight to it on every exit).
    controller : object
        ``step(meas, force_reference_n) -> Command``.
    supervisor : Device
        The safety supervisor wrapping ``device`` (required).
    duration_s, record : float, path or None
        Run length (s); the HDF5 file to record to (none by default).
    n_ticks : int, optional
        End after this many ticks ran, or at ``duration_s`` (a scripted test that counts
        ticks, as commissioning does, is not cut short by slots a busy host missed).
    spin_s, cpu_latency_us, prime_lead_s : float, int or None
        How the loop waits: the busy-wait before each deadline (:func:`check_spin`; the
        period or more: no sleep), the loop CPU's wake-up latency held (none by default;
        ``rt-check`` and ``run`` hold :data:`CPU_LATENCY_US`) and the priming's lead
        (:data:`PRIME_LEAD_S`; None: never). Reported as ``spin_us``, ``cpu_latency_us``
        (None when not held; both None with the caller's own ``clock``) and
        ``prime_lead_us``, ``prime_us_p99``, ``prime_us_max``, ``primed``.
    **loop_kw
        ``realtime``, ``max_lateness_s``, ``handle_signals`` for the loop.

    Returns
    -------
    dict
        ``p99_period_error_us``, ``p99_lateness_us``, ``missed_slots``,
        ``controller_step_us`` (p99) plus p50/max values, the stop reason, fault,
        scheduling notes and the names of the parts (``device``, ``controller``,
        ``supervisor``).
    """
    if supervisor is None:
        raise ValueError("run_system: a supervisor is required (build_system makes one)")
    duration_s = check_duration(duration_s)
    spin, lead, own_clock = _wait_settings(cfg.controller.control_period_s, spin_s,
                                           cpu_latency_us, prime_lead_s, loop_kw)
    stats, _ = _run(cfg, device, controller, supervisor, duration_s, record, n_ticks,
                    **loop_kw)
    stats.notes += _wait_notes(stats, None if own_clock else spin,
                               cfg.controller.control_period_s, lead, controller)
    return _summary(stats, duration_s=duration_s, spin_us=None if own_clock else spin * 1e6,
                    cpu_latency_us=stats.cpu_latency_us,
                    prime_lead_us=None if lead is None else lead * 1e6,
                    **parts_named(device, controller, supervisor),
                    record=str(record) if record else None,
                    not_checked=[] if loop_kw.get("stall_timeout_s") else [BLOCKING_NOT_CHECKED])


def _wait_settings(period_s: float, spin_s: float, cpu_latency_us: int | None,
                   prime_lead_s: float | None, loop_kw: dict) -> tuple:
    """Check the wait's settings and put them into ``loop_kw``; ``(spin_s, lead_s,
    own_clock)``: a caller's own (simulated) clock waits its own way."""
    spin = check_spin(spin_s, period_s)
    latency = check_cpu_latency(cpu_latency_us)
    loop_kw["prime_lead_s"] = lead = check_prime_lead(prime_lead_s, period_s)
    own_clock = loop_kw.get("clock") is not None
    if not own_clock:
        loop_kw.update(clock=MonotonicClock(spin_s=spin), cpu_latency_us=latency)
    return spin, lead, own_clock


def _wait_notes(stats: LoopStats, spin_s: float | None, period_s: float,
                lead_s: float | None, controller: Any) -> list[str]:
    """What the summary says of the wait: the spin (None: the caller's clock) and the
    priming."""
    notes = []
    if spin_s is not None:
        notes.append("waits by spinning the whole period (its core busy)" if spin_s >= period_s
                     else f"waits by sleeping, then spinning the last {spin_s * 1e6:.0f} us")
    if lead_s is not None:
        head = f"primes the controller {lead_s * 1e6:.0f} us before each deadline"
        notes.append(f"{head}: {type(controller).__name__} has no prime()"
                     if not hasattr(controller, "prime") else
                     f"{head} ({stats.primed} of {stats.ticks} ticks"
                     + (f", p99 {stats.prime_us_p99:.2f} us, max {stats.prime_us_max:.1f} us)"
                        if stats.primed else ")"))
    return notes


def _run(cfg, dev, ctl, sup, duration_s, record, n_ticks=None,
         **loop_kw) -> tuple[LoopStats, ControlLoop]:
    """Open the device first, then create the recording: a device that does not open
    leaves no file behind (nor an earlier one overwritten)."""
    period = cfg.controller.control_period_s
    io = sup if sup is not None else dev
    io.open()
    rec = None
    stats = None
    try:
        if record is not None:
            rec = Recorder(record, recorder_channels(cfg.n_axes, ctl), sample_period_s=period,
                           flush_interval_s=0.25, config=cfg,
                           attrs={k: v or "none" for k, v in parts_named(dev, ctl, sup).items()})
        bus = StateBus(bus_layout(cfg.n_axes), history=512,
                       history_decimation=max(1, round(0.01 / period)))
        loop = ControlLoop(dev, ctl, period_s=period, supervisor=sup, recorder=rec, bus=bus,
                           cpu=_pick_cpu(), **loop_kw)
        loop.warm_up()  # under the stall watchdog: a first read that blocks ends safe
        stats = loop.run(duration_s=duration_s, n_ticks=n_ticks)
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

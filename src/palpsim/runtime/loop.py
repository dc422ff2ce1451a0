"""The fixed-rate loop: absolute deadlines, missed-slot resync, timing statistics.

One tick per slot ``t0 + k * period``. If a wake-up is so late that one or
more later slots have already passed, those slots are counted as missed and
the loop re-synchronises to the slot it is in: it never runs a burst of
catch-up ticks (a burst of stale commands is worse than a skipped one).

Inside ``run`` the garbage collector is frozen and disabled (restored on
exit) and timing is written into preallocated numpy rings, so a tick
allocates no numpy arrays and triggers no collection. Optionally the thread
is switched to SCHED_FIFO and pinned to a CPU, and the wake-up latency of that CPU
(PM QoS, :data:`CPU_RESUME_LATENCY_PATH`) is held so that it polls instead of halting
when idle; when the OS refuses, the loop runs anyway and says so in
``LoopStats.notes``.

Every exit path -- end of run, ``stop()``, SIGINT/SIGTERM/SIGHUP, the lateness
watchdog, a ``LoopFault`` raised by the tick, any other exception -- calls
the ``safe`` callback before ``run`` returns or re-raises.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..params import ParameterError
from .clock import NS_PER_S, Clock, MonotonicClock

__all__ = ["CPU_RESUME_LATENCY_PATH", "STOP_SIGNALS", "FixedRateLoop", "LoopFault", "LoopStats",
           "check_cpu_latency", "check_prime_lead"]

CPU_RESUME_LATENCY_PATH = "/sys/devices/system/cpu/cpu{cpu}/power/pm_qos_resume_latency_us"
"""One CPU's resume latency limit (PM QoS): "n/a" is 0 us, "0" no limit. It stays as
written until written again: the loop writes back the value it found when it ends (a
process killed by SIGKILL, or one that crashes, leaves it; ``echo 0 >`` the file
clears it, and the next run's summary notes a value it finds already held)."""

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""Signals that stop the loop cleanly (main thread, ``handle_signals``): safe command,
settings undone, recording closed; ``palpsim run`` exits 128 + N."""


def check_cpu_latency(cpu_latency_us: int | None) -> int | None:
    """The CPU wake-up latency request (us), or None to leave the CPU's alone."""
    if cpu_latency_us is None:
        return None
    if isinstance(cpu_latency_us, bool) or not isinstance(cpu_latency_us, int) \
            or not 0 <= cpu_latency_us <= 1_000_000:
        raise ParameterError(f"cpu_latency_us: {cpu_latency_us!r} is out of range, allowed "
                             "None or an integer >= 0 and <= 1000000 us")
    return cpu_latency_us


def check_prime_lead(prime_lead_s: float | None,
                     period_s: float | None = None) -> float | None:
    """How long before each deadline the loop primes the tick (s), or None for never: at
    least 1 us, and shorter than the period (a lead of a period or more would prime
    right after the previous tick, and the wait would let the caches go cold again)."""
    if prime_lead_s is None:
        return None
    top = 0.1 if period_s is None else min(0.1, period_s)
    if isinstance(prime_lead_s, bool) or not isinstance(prime_lead_s, (int, float)) \
            or not 1e-6 <= prime_lead_s < top:
        raise ParameterError(f"prime_lead_s: {prime_lead_s!r} is out of range, allowed None "
                             f"or >= 1e-06 and < {top:g} s"
                             + ("" if period_s is None else " (the period)"))
    return float(prime_lead_s)


def _only_cpu() -> int | None:
    """The CPU of a thread allowed on one CPU only (``taskset -c N``), else None."""
    try:
        cpus = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        return None
    return next(iter(cpus)) if len(cpus) == 1 else None


class LoopFault(Exception):
    """Raised by a tick (or the watchdog) to stop the loop in the safe state.

    Parameters
    ----------
    cause : str
        Short machine-readable cause, e.g. ``"late"``, ``"device_error"``.
    message : str
        One human-readable line.
    """

    def __init__(self, cause: str, message: str) -> None:
        super().__init__(f"{cause}: {message}")
        self.cause = cause
        self.message = message


@dataclass(slots=True)
class LoopStats:
    """Timing statistics of one run (microseconds unless named otherwise).

    ``period_error_us_*`` are of ``|actual period - nominal period|`` between
    consecutive wake-ups; ``lateness_us_*`` of ``wake-up - deadline`` (before
    re-synchronisation, so a missed slot shows its full lateness);
    ``step_us_*`` of whatever the tick reported through ``record_step_ns``
    (the controller step in a control loop); ``work_us_*`` of the whole tick;
    ``prime_us_*`` of the ``prime`` call before the deadline and ``primed`` the number of
    ticks that ran primed (a prime is skipped when the loop wakes for it with less than
    half its lead left).
    Percentiles cover the last ``window`` ticks; maxima and counts the run.
    ``cpu_latency_us`` is the CPU wake-up latency request held during the run (None:
    none was asked for, or the OS refused it; ``notes`` says which).
    """

    period_s: float
    ticks: int = 0
    missed_slots: int = 0
    resyncs: int = 0
    window: int = 0
    period_error_us_p50: float = math.nan
    period_error_us_p99: float = math.nan
    period_error_us_max: float = math.nan
    lateness_us_p50: float = math.nan
    lateness_us_p99: float = math.nan
    lateness_us_max: float = math.nan
    step_us_p50: float = math.nan
    step_us_p99: float = math.nan
    step_us_max: float = math.nan
    work_us_p50: float = math.nan
    work_us_p99: float = math.nan
    work_us_max: float = math.nan
    prime_us_p99: float = math.nan
    prime_us_max: float = math.nan
    primed: int = 0
    elapsed_s: float = 0.0
    stop_reason: str = ""
    fault: str | None = None
    realtime: bool = False
    cpu_latency_us: int | None = None
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


class FixedRateLoop:
    """Run a tick callback at a fixed rate on absolute deadlines.

    Parameters
    ----------
    period_s : float
        Nominal period (s).
    clock : Clock, optional
        ``MonotonicClock()`` by default; tests pass a ``SimClock``.
    max_lateness_s : float, optional
        Watchdog: a wake-up later than this (s) after its deadline faults the
        run (cause ``"late"``) instead of running the tick. ``None`` = off.
    realtime : bool
        Try SCHED_FIFO at ``rt_priority`` for the loop thread.
    cpu : int, optional
        Try to pin the loop thread to this CPU.
    cpu_latency_us : int, optional
        Hold the wake-up latency of the loop's CPU at this many microseconds while the
        loop runs (:data:`CPU_RESUME_LATENCY_PATH` of ``cpu``, or of the one CPU the
        thread may run on; not made when it may run on several: a note says so;
        ``LoopStats.cpu_latency_us`` says whether it held). 0 keeps the CPU polling
        instead of halting when idle, as ``cyclictest`` does by default: the loop then
        wakes on a CPU that did not halt (on a virtual machine, one the host did not
        take back). ``None`` (default) leaves it alone.
    prime_lead_s : float, optional
        Call ``run``'s ``prime`` this long before each deadline (s, at least 1 us,
        less than the period): the loop waits for ``deadline - prime_lead_s``, calls
        it, then waits for the deadline; not when it woke for it with less than half
        the lead left (the prime would delay the tick). A control loop primes its
        controller there (``ForceController.prime``: the step's code and data back in
        the caches the wait let go cold). ``None`` (default): never.
    handle_signals : bool
        Turn SIGINT/SIGTERM/SIGHUP into a clean stop (main thread only).
    window : int
        Number of ticks kept for percentiles (preallocated).
    """

    def __init__(self, period_s: float, clock: Clock | None = None, *,
                 max_lateness_s: float | None = None, realtime: bool = False,
                 rt_priority: int = 50, cpu: int | None = None,
                 cpu_latency_us: int | None = None, prime_lead_s: float | None = None,
                 handle_signals: bool = True, window: int = 1 << 17) -> None:
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        if max_lateness_s is not None and not max_lateness_s > 0.0:
            raise ValueError(f"max_lateness_s must be > 0 or None, got {max_lateness_s!r}")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window!r}")
        self.period_s = float(period_s)
        self.period_ns = int(round(period_s * NS_PER_S))
        self.clock = clock if clock is not None else MonotonicClock()
        self.max_lateness_ns = None if max_lateness_s is None \
            else int(round(max_lateness_s * NS_PER_S))
        self.realtime = realtime
        self.rt_priority = rt_priority
        self.cpu = cpu
        self.cpu_latency_us = check_cpu_latency(cpu_latency_us)
        self.prime_lead_s = check_prime_lead(prime_lead_s, self.period_s)
        self.prime_lead_ns = None if prime_lead_s is None else int(round(prime_lead_s * NS_PER_S))
        self._latency_restore: Callable[[], None] | None = None
        self._latency_lock = threading.Lock()
        self.handle_signals = handle_signals
        self._window = int(window)
        self._lateness_ns = np.zeros(self._window, dtype=np.int64)
        self._period_err_ns = np.zeros(self._window, dtype=np.int64)
        self._step_ns = np.zeros(self._window, dtype=np.int64)
        self._work_ns = np.zeros(self._window, dtype=np.int64)
        self._prime_ns = np.zeros(self._window, dtype=np.int64)
        self._slot = 0
        self._stop_reason: str | None = None
        self.stats = LoopStats(period_s=self.period_s)

    # -- called from the tick or other threads ---------------------------------
    def stop(self, reason: str = "stopped") -> None:
        """Ask the loop to end after the current tick (thread- and signal-safe)."""
        if self._stop_reason is None:
            self._stop_reason = reason

    def release_cpu_latency(self) -> None:
        """Give back the CPU latency request now (once; thread-safe): for a caller that
        ends the process from another thread while the loop is blocked (the stall
        watchdog), since a per-CPU request outlives the process."""
        with self._latency_lock:
            restore, self._latency_restore = self._latency_restore, None
        if restore is not None:
            restore()

    def record_step_ns(self, ns: int) -> None:
        """Record the duration of the timed part of the current tick (ns)."""
        self._step_ns[self._slot] = ns

    # -- the loop ---------------------------------------------------------------
    # Longer than 60 lines on purpose: this is the timed loop. Its deadline arithmetic,
    # sleep-then-spin wait, statistics and signal/exception paths share local variables
    # bound once before the first slot; split into methods, each slot would pay
    # attribute look-ups and calls inside the period it measures.
    def run(self, tick: Callable[[int, float], None], *, duration_s: float | None = None,
            n_ticks: int | None = None, safe: Callable[[], None] | None = None,
            prime: Callable[[], None] | None = None) -> LoopStats:
        """Call ``tick(k, t_s)`` once per slot until the run ends; return the statistics.

        Parameters
        ----------
        tick : callable
            ``tick(k, t_s)``: ``k`` the slot index since start (missed slots
            included), ``t_s`` the slot's deadline relative to the start (s).
            Raise ``LoopFault`` to stop in the safe state.
        duration_s : float, optional
            Stop at the first slot at or after this time (s).
        n_ticks : int, optional
            Stop after this many executed ticks.
        safe : callable, optional
            Called on every exit path, before returning or re-raising.
        prime : callable, optional
            Called ``prime_lead_s`` before each deadline (when the loop has a lead and
            wakes for it with at least half of it left); must not touch the device.
        """
        if duration_s is None and n_ticks is None:
            raise ValueError("give duration_s or n_ticks (or both)")
        end_slot = None if duration_s is None else int(math.ceil(
            duration_s * NS_PER_S / self.period_ns - 1e-9))
        max_ticks = -1 if n_ticks is None else int(n_ticks)
        stats = self.stats = LoopStats(period_s=self.period_s)
        self._stop_reason = None
        clock = self.clock
        period = self.period_ns
        lim = self.max_lateness_ns
        win = self._window
        lat_buf, per_buf, work_buf, step_buf = (self._lateness_ns, self._period_err_ns,
                                                self._work_ns, self._step_ns)
        step_buf[:] = 0
        prime_buf = self._prime_ns
        lead = self.prime_lead_ns if prime is not None else None
        half_lead = 0 if lead is None else lead // 2
        pending = -1  # duration of this slot's prime, counted once its tick ran
        ticks = missed = resyncs = primed = 0
        lat_max = per_max = work_max = step_max = prime_max = 0
        n_per = 0
        prev_wake = -1
        k = 0
        reraise: BaseException | None = None
        restore = self._enter(stats)  # undone if it raises, and by the finally below
        t0 = clock.now_ns() + period  # after _enter: its collection is no missed slot
        try:
            while True:
                if self._stop_reason is not None:
                    break
                if ticks == max_ticks or (end_slot is not None and k >= end_slot):
                    self._stop_reason = "completed"
                    break
                deadline = t0 + k * period
                if lead is not None:
                    clock.sleep_until_ns(deadline - lead)
                    p0 = clock.now_ns()
                    if deadline - p0 >= half_lead:
                        prime()
                        pending = clock.now_ns() - p0
                clock.sleep_until_ns(deadline)
                wake = clock.now_ns()
                late = wake - deadline
                if lim is not None and late > lim:
                    raise LoopFault("late", f"tick {k} woke {late / 1e3:.0f} us after its "
                                    f"deadline (limit {lim / 1e3:.0f} us)")
                if late >= period:  # slots passed while we were away: skip, no burst
                    skip = late // period
                    missed += skip
                    resyncs += 1
                    k += skip
                    if end_slot is not None and k >= end_slot:
                        self._stop_reason = "completed"
                        break
                slot = ticks % win
                self._slot = slot
                step_buf[slot] = 0
                tick(k, k * period / NS_PER_S)
                done = clock.now_ns()
                if pending >= 0:
                    prime_buf[primed % win] = pending
                    primed += 1
                    if pending > prime_max:
                        prime_max = pending
                    pending = -1
                lat_buf[slot] = late
                if late > lat_max:
                    lat_max = late
                work = done - wake
                work_buf[slot] = work
                if work > work_max:
                    work_max = work
                s = int(step_buf[slot])
                if s > step_max:
                    step_max = s
                if prev_wake >= 0:
                    err = abs(wake - prev_wake - period)
                    per_buf[n_per % win] = err
                    n_per += 1
                    if err > per_max:
                        per_max = err
                prev_wake = wake
                ticks += 1
                k += 1
        except LoopFault as exc:
            self._stop_reason = f"fault:{exc.cause}"
            stats.fault = str(exc)
        except BaseException as exc:  # noqa: BLE001 - re-raised after the safe state
            self._stop_reason = f"exception:{type(exc).__name__}"
            stats.fault = f"exception: {type(exc).__name__}: {exc}"
            reraise = exc
        finally:
            try:
                if safe is not None:
                    safe()
            finally:
                restore()
                stats.ticks = ticks
                stats.missed_slots = int(missed)
                stats.resyncs = resyncs
                stats.stop_reason = self._stop_reason or "stopped"
                stats.elapsed_s = (clock.now_ns() - t0 + period) / NS_PER_S
                self._fill_stats(stats, ticks, n_per, lat_max, per_max, work_max, step_max)
                self._fill_prime(stats, primed, prime_max)
        if reraise is not None:
            raise reraise
        return stats

    # -- helpers ----------------------------------------------------------------
    def _fill_stats(self, stats: LoopStats, ticks: int, n_per: int, lat_max: int,
                    per_max: int, work_max: int, step_max: int) -> None:
        n = min(ticks, self._window)
        stats.window = n
        if n:
            p = np.percentile(self._lateness_ns[:n], [50, 99]) / 1e3
            stats.lateness_us_p50, stats.lateness_us_p99 = float(p[0]), float(p[1])
            stats.lateness_us_max = lat_max / 1e3
            p = np.percentile(self._work_ns[:n], [50, 99]) / 1e3
            stats.work_us_p50, stats.work_us_p99 = float(p[0]), float(p[1])
            stats.work_us_max = work_max / 1e3
            p = np.percentile(self._step_ns[:n], [50, 99]) / 1e3
            stats.step_us_p50, stats.step_us_p99 = float(p[0]), float(p[1])
            stats.step_us_max = step_max / 1e3
        m = min(n_per, self._window)
        if m:
            p = np.percentile(self._period_err_ns[:m], [50, 99]) / 1e3
            stats.period_error_us_p50, stats.period_error_us_p99 = float(p[0]), float(p[1])
            stats.period_error_us_max = per_max / 1e3

    def _fill_prime(self, stats: LoopStats, primed: int, prime_max: int) -> None:
        stats.primed = primed
        m = min(primed, self._window)
        if m:
            stats.prime_us_p99 = float(np.percentile(self._prime_ns[:m], 99)) / 1e3
            stats.prime_us_max = prime_max / 1e3

    def _enter(self, stats: LoopStats) -> Callable[[], None]:
        """Set up GC, scheduling, the CPU latency request and signals; return the
        function that undoes them (undone at once if the set-up itself fails)."""
        undo: list[Callable[[], None]] = []

        def restore() -> None:
            for f in reversed(undo):
                try:
                    f()
                except (OSError, ValueError):  # pragma: no cover - best effort
                    pass
        try:
            self._set_up(stats, undo)
        except BaseException:
            restore()
            raise
        return restore

    def _set_up(self, stats: LoopStats, undo: list) -> None:
        if self.handle_signals and threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                old = signal.getsignal(signum)
                signal.signal(signum, self._on_signal)
                undo.append(lambda s=signum, o=old: signal.signal(s, o))
        pinned = False
        if self.cpu is not None:
            try:
                old_aff = os.sched_getaffinity(0)
                os.sched_setaffinity(0, {self.cpu})
                undo.append(lambda: os.sched_setaffinity(0, old_aff))
                pinned = True
                stats.notes.append(f"pinned to CPU {self.cpu}")
            except (OSError, AttributeError, ValueError) as exc:
                stats.notes.append(f"CPU pinning unavailable ({exc}); not pinned")
        if self.realtime:
            try:
                old_pol = os.sched_getscheduler(0)
                old_par = os.sched_getparam(0)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
                undo.append(lambda: os.sched_setscheduler(0, old_pol, old_par))
                stats.realtime = True
                stats.notes.append(f"SCHED_FIFO priority {self.rt_priority}")
            except (OSError, AttributeError) as exc:
                stats.notes.append(f"SCHED_FIFO unavailable ({exc}); normal scheduling")
        if self.cpu_latency_us is not None:
            self._hold_cpu_latency(stats, undo, self.cpu if pinned else _only_cpu())
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()  # survivors move to the permanent generation: nothing left to scan
        gc.disable()

        def gc_back() -> None:
            gc.unfreeze()
            if was_enabled:
                gc.enable()
        undo.append(gc_back)

    def _hold_cpu_latency(self, stats: LoopStats, undo: list, cpu: int | None) -> None:
        """Hold the wake-up latency of the loop's own CPU (the others keep halting:
        holding it system-wide made both vCPUs poll, the host took time back from this
        VM and the loop missed more slots, docs/runtime.md). Written back at the end
        only if the file still says what was written: a second run on the same CPU
        that started meanwhile keeps its request, and ends with the value it found."""
        if cpu is None:
            stats.notes.append("CPU latency request not made: the loop runs on more than "
                               "one CPU (the request is per CPU)")
            return
        us = self.cpu_latency_us
        path = CPU_RESUME_LATENCY_PATH.format(cpu=cpu)
        mine = "n/a" if us == 0 else str(us)  # sysfs: "n/a" is 0 us, "0" no limit
        try:
            with open(path) as f:
                old = f.read().strip()
            with open(path, "w") as f:
                f.write(mine)
        except OSError as exc:
            stats.notes.append(f"CPU latency request unavailable ({exc.strerror}: {path}); "
                               "idle, the CPU may halt")
            return
        if old == mine:
            stats.notes.append(f"CPU {cpu}'s wake-up latency was already {us} us when the "
                               "run started (another run, or one killed before it wrote "
                               "back the value it found); left so at the end")

        def give_back() -> None:
            try:
                with open(path) as f:
                    now = f.read().strip()
                if now == mine and old != mine:
                    with open(path, "w") as f:
                        f.write(old)
            except OSError as exc:
                msg = (f"could not write back CPU {cpu}'s wake-up latency ({exc.strerror}): "
                       f"it stays at {us} us; 'echo {old} > {path}' restores it")
                stats.notes.append(msg)
                print(f"palpsim: {msg}", file=sys.stderr, flush=True)
        with self._latency_lock:
            self._latency_restore = give_back
        undo.append(self.release_cpu_latency)
        stats.cpu_latency_us = us
        stats.notes.append(f"wake-up latency of CPU {cpu} held at {us} us ({path})"
                           + (": idle, it polls instead of halting" if us == 0 else ""))

    def _on_signal(self, signum: int, frame) -> None:  # noqa: ARG002
        self.stop(signal.Signals(signum).name)

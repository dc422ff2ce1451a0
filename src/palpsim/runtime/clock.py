"""Clocks for the fixed-rate loop: a real monotonic clock and a deterministic one.

Time is kept in integer nanoseconds so that absolute deadlines
``t0 + k * period`` never drift by float round-off over a long run.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

NS_PER_S = 1_000_000_000


@runtime_checkable
class Clock(Protocol):
    """What the loop needs from a clock: read it, and wait for an absolute time."""

    def now_ns(self) -> int: ...

    def sleep_until_ns(self, deadline_ns: int) -> None: ...


class MonotonicClock:
    """``time.perf_counter_ns`` with absolute-deadline sleeps.

    The sleep is ``time.sleep`` for all but the last ``spin_s`` before the
    deadline (the kernel's timer slack and wake-up latency are of the order of
    50-100 us on a stock kernel), then a busy-wait on the counter, so the loop
    wakes within a few microseconds of the deadline. Like
    ``clock_nanosleep(TIMER_ABSTIME)``, a deadline in the past returns at once.

    Parameters
    ----------
    spin_s : float
        Length of the final busy-wait (s). 300 us by default.
    """

    __slots__ = ("_spin_ns",)

    def __init__(self, spin_s: float = 300e-6) -> None:
        if not spin_s >= 0.0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s!r}")
        self._spin_ns = int(spin_s * NS_PER_S)

    def now_ns(self) -> int:
        return time.perf_counter_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        remaining = deadline_ns - time.perf_counter_ns() - self._spin_ns
        if remaining > 0:
            time.sleep(remaining / NS_PER_S)
        while time.perf_counter_ns() < deadline_ns:
            pass


class SimClock:
    """Deterministic clock for tests: it never sleeps, time moves only when told.

    ``sleep_until_ns`` jumps to the deadline (never backwards); ``advance_s``
    lets a test's tick callback pretend that work took time, which is how late
    ticks and missed slots are produced without any wall-clock dependence.
    """

    __slots__ = ("_t_ns",)

    def __init__(self, start_s: float = 0.0) -> None:
        self._t_ns = int(round(start_s * NS_PER_S))

    def now_ns(self) -> int:
        return self._t_ns

    def now_s(self) -> float:
        return self._t_ns / NS_PER_S

    def sleep_until_ns(self, deadline_ns: int) -> None:
        if deadline_ns > self._t_ns:
            self._t_ns = deadline_ns

    def advance_s(self, dt_s: float) -> None:
        """Move time forward by ``dt_s`` seconds (simulated work)."""
        if not dt_s >= 0.0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s!r}")
        self._t_ns += int(round(dt_s * NS_PER_S))

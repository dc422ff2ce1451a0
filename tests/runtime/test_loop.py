"""Fixed-rate loop logic on a SimClock: no sleeping, no wall-clock thresholds."""

import gc
import math
import os
import signal
import tracemalloc

import numpy as np
import pytest

from palpsim.runtime.clock import NS_PER_S, MonotonicClock, SimClock
from palpsim.runtime.loop import FixedRateLoop, LoopFault

PERIOD = 1e-3


def make_loop(**kw):
    clock = SimClock()
    return clock, FixedRateLoop(PERIOD, clock, handle_signals=False, **kw)


def test_on_time_loop_runs_every_slot_on_absolute_deadlines():
    clock, loop = make_loop()
    seen = []
    stats = loop.run(lambda k, t: seen.append((k, t, clock.now_ns())), n_ticks=50)
    assert [k for k, _, _ in seen] == list(range(50))
    t0 = seen[0][2]
    assert all(now - t0 == k * loop.period_ns for k, _, now in seen)
    assert stats.ticks == 50 and stats.missed_slots == 0 and stats.resyncs == 0
    assert stats.lateness_us_max == 0.0 and stats.period_error_us_max == 0.0
    assert stats.stop_reason == "completed"


def test_duration_gives_the_number_of_slots():
    _, loop = make_loop()
    stats = loop.run(lambda k, t: None, duration_s=0.25)
    assert stats.ticks == 250


def test_overrun_skips_missed_slots_without_a_catch_up_burst():
    clock, loop = make_loop()
    ks = []

    def tick(k, t):
        ks.append(k)
        if k == 10:
            clock.advance_s(3.5 * PERIOD)  # the tick for slot 10 takes 3.5 periods

    stats = loop.run(tick, n_ticks=20)
    # tick 10 ends at 13.5 periods: slots 11 and 12 are gone (skipped, not run late);
    # the loop runs slot 13, half a period late, then continues on the grid
    assert ks[:12] == list(range(11)) + [13]
    assert all(b - a == 1 for a, b in zip(ks[11:], ks[12:]))
    assert stats.missed_slots == 2 and stats.resyncs == 1
    assert stats.ticks == 20
    # lateness is measured against the slot the loop meant to run (11): 2.5 periods
    assert stats.lateness_us_max == pytest.approx(2500.0)
    assert stats.period_error_us_max == pytest.approx(2500.0)  # 3.5 P between wakes


def test_late_within_one_period_is_not_a_missed_slot():
    clock, loop = make_loop()
    stats = loop.run(lambda k, t: clock.advance_s(0.4 * PERIOD) if k == 3 else None,
                     n_ticks=10)
    assert stats.missed_slots == 0
    assert stats.ticks == 10


def test_stats_percentiles_and_step_time():
    clock, loop = make_loop()

    def tick(k, t):
        clock.advance_s(100e-6)
        loop.record_step_ns(int(k * 1000))

    stats = loop.run(tick, n_ticks=100)
    assert stats.work_us_p50 == pytest.approx(100.0)
    assert stats.step_us_max == pytest.approx(99.0)
    assert stats.step_us_p50 == pytest.approx(49.5)
    assert stats.lateness_us_p99 == 0.0


def test_lateness_watchdog_faults_and_calls_safe():
    clock, loop = make_loop(max_lateness_s=2 * PERIOD)
    safe = []
    ks = []

    def tick(k, t):
        ks.append(k)
        if k == 5:
            clock.advance_s(4 * PERIOD)

    stats = loop.run(tick, n_ticks=100, safe=lambda: safe.append(1))
    assert stats.stop_reason == "fault:late" and "late" in stats.fault
    assert ks == list(range(6)) and safe == [1]


def test_fault_from_tick_stops_in_safe_state():
    _, loop = make_loop()
    safe = []

    def tick(k, t):
        if k == 3:
            raise LoopFault("device_error", "no answer")

    stats = loop.run(tick, n_ticks=10, safe=lambda: safe.append(1))
    assert stats.stop_reason == "fault:device_error" and safe == [1]
    assert stats.ticks == 3


def test_exception_is_reraised_after_safe_state_and_gc_restored():
    _, loop = make_loop()
    safe = []
    assert gc.isenabled()
    inside = []

    def tick(k, t):
        inside.append(gc.isenabled())
        if k == 2:
            raise ZeroDivisionError("boom")

    with pytest.raises(ZeroDivisionError):
        loop.run(tick, n_ticks=10, safe=lambda: safe.append(1))
    assert safe == [1] and inside == [False] * 3
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert loop.stats.stop_reason == "exception:ZeroDivisionError"


def test_stop_from_tick():
    _, loop = make_loop()
    stats = loop.run(lambda k, t: loop.stop("user") if k == 4 else None, n_ticks=100)
    assert stats.ticks == 5 and stats.stop_reason == "user"


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_stop_signal_stops_cleanly_and_restores_what_the_loop_changed(signum,
                                                                         _scratch_cpu_latency_files):
    """SIGTERM, SIGHUP (a closed terminal) and SIGINT end the run in the safe state; the
    handler and the CPU's wake-up latency are back as they were."""
    cpu = _own_cpu()
    path = _scratch_cpu_latency_files / f"cpu{cpu}"
    clock = SimClock()
    loop = FixedRateLoop(PERIOD, clock, handle_signals=True, cpu=cpu, cpu_latency_us=0)
    before = signal.getsignal(signum)
    safe, seen = [], []

    def tick(k, t):
        seen.append(path.read_text())
        if k == 2:
            os.kill(os.getpid(), signum)
    stats = loop.run(tick, n_ticks=1000, safe=lambda: safe.append(1))
    assert stats.stop_reason == signal.Signals(signum).name and safe == [1]
    assert stats.ticks <= 4 and seen[0] == "n/a"
    assert signal.getsignal(signum) is before
    assert path.read_text() == "0"


def test_tick_allocations_do_not_grow_with_run_length():
    _, loop = make_loop(window=4096)
    used = {}

    def tick(k, t):
        if k in (100, 3999):
            used[k] = tracemalloc.get_traced_memory()[0]

    tracemalloc.start()
    try:
        loop.run(tick, n_ticks=4000)
    finally:
        tracemalloc.stop()
    assert used[3999] - used[100] < 2_000  # timing goes into preallocated rings


def test_realtime_request_never_fails_the_run():
    _, loop = make_loop(realtime=True, cpu=0)
    stats = loop.run(lambda k, t: None, n_ticks=3)
    assert stats.ticks == 3 and len(stats.notes) == 2


def test_monotonic_clock_sleep_until_is_absolute():
    c = MonotonicClock(spin_s=0.0)
    t = c.now_ns()
    c.sleep_until_ns(t - NS_PER_S)  # a past deadline returns at once
    c.sleep_until_ns(t + 200_000)
    assert c.now_ns() >= t + 200_000


LEAD = 40e-6


def test_the_prime_runs_its_lead_before_each_deadline_and_is_timed():
    """With ``prime_lead_s`` the loop calls ``prime`` at ``deadline - lead``, once before each
    tick; the call's duration is its statistic, and a prime that ends before the deadline
    leaves the tick on time."""
    clock, loop = make_loop(prime_lead_s=LEAD)
    events = []

    def prime():
        events.append(("prime", clock.now_ns()))
        clock.advance_s(7e-6)

    stats = loop.run(lambda k, t: events.append(("tick", clock.now_ns())), n_ticks=30,
                     prime=prime)
    assert [e for e, _ in events] == ["prime", "tick"] * 30
    ticks = [t for e, t in events if e == "tick"]
    primes = [t for e, t in events if e == "prime"]
    assert all(b - a == loop.period_ns for a, b in zip(ticks, ticks[1:]))
    assert all(t - p == round(LEAD * NS_PER_S) for p, t in zip(primes, ticks))
    assert stats.primed == 30 and stats.prime_us_p99 == pytest.approx(7.0)
    assert stats.prime_us_max == pytest.approx(7.0)
    assert stats.lateness_us_max == 0.0


def test_a_prime_longer_than_its_lead_makes_the_tick_late_and_says_so():
    clock, loop = make_loop(prime_lead_s=LEAD)
    stats = loop.run(lambda k, t: None, n_ticks=10, prime=lambda: clock.advance_s(65e-6))
    assert stats.prime_us_max == pytest.approx(65.0)
    assert stats.lateness_us_p50 == pytest.approx(25.0)


def test_no_prime_when_the_loop_wakes_for_it_with_less_than_half_its_lead_left():
    """A tick that overran into the next slot's lead still primes it while half the lead
    is left; one that left less, or overran past the next deadline, does not: the prime
    would only delay the tick."""
    clock, loop = make_loop(prime_lead_s=LEAD)
    ran = []

    def tick(k, t):
        ran.append(k)
        if k == 2:
            clock.advance_s(PERIOD - 30e-6)  # ends 30 us before slot 3: half the lead left
        if k == 5:
            clock.advance_s(PERIOD - 10e-6)  # ends 10 us before slot 6
        if k == 8:
            clock.advance_s(PERIOD + 20e-6)  # ends past slot 9's deadline (not missed)

    calls = []
    stats = loop.run(tick, n_ticks=12, prime=lambda: calls.append(len(ran)))
    # prime i runs before tick i
    assert calls == [k for k in range(12) if k not in (6, 9)]
    assert stats.primed == 10 and stats.missed_slots == 0


def test_the_prime_statistics_cover_the_window_and_only_ticks_that_ran():
    """p99 over the last ``window`` primes, max over the run; a prime whose tick did not
    run (the lateness watchdog ended the run) is not counted."""
    clock, loop = make_loop(prime_lead_s=LEAD, window=4, max_lateness_s=100e-6)
    ticks = []
    durations = [1e-6 * (k + 1) for k in range(12)] + [200e-6]  # the last: 160 us late
    stats = loop.run(lambda k, t: ticks.append(k), n_ticks=20,
                     prime=lambda: clock.advance_s(durations[len(ticks)]))
    assert stats.stop_reason == "fault:late" and stats.ticks == 12
    assert stats.primed == 12
    assert stats.prime_us_max == pytest.approx(12.0)
    assert stats.prime_us_p99 == pytest.approx(np.percentile([9.0, 10.0, 11.0, 12.0], 99))


def test_without_a_lead_or_a_prime_nothing_is_primed():
    calls = []
    _, loop = make_loop()
    stats = loop.run(lambda k, t: None, n_ticks=5, prime=lambda: calls.append(1))
    assert calls == [] and stats.primed == 0 and math.isnan(stats.prime_us_p99)
    _, loop = make_loop(prime_lead_s=LEAD)
    stats = loop.run(lambda k, t: None, n_ticks=5)
    assert stats.primed == 0 and math.isnan(stats.prime_us_p99)


@pytest.mark.parametrize("lead", [0.0, 0.5e-6, -1e-6, PERIOD, 0.2, True, "40e-6", math.nan])
def test_a_prime_lead_out_of_range_is_refused(lead):
    """At least 1 us (shorter would round to no lead at all) and less than the period."""
    from palpsim.params import ParameterError

    with pytest.raises(ParameterError, match="prime_lead_s"):
        FixedRateLoop(PERIOD, prime_lead_s=lead)
    assert FixedRateLoop(PERIOD, prime_lead_s=1e-6).prime_lead_ns == 1000


def test_invalid_arguments():
    with pytest.raises(ValueError):
        FixedRateLoop(0.0)
    with pytest.raises(ValueError):
        FixedRateLoop(1e-3).run(lambda k, t: None)


def _own_cpu():
    return sorted(os.sched_getaffinity(0))[0]


def test_a_pinned_loop_holds_its_cpus_latency_on_every_exit_path(_scratch_cpu_latency_files):
    """Pinned, the loop writes "n/a" (0 us: the idle CPU polls) to its own CPU's resume
    latency file for the run and writes back what it found, also when a tick raises."""
    cpu = _own_cpu()
    path = _scratch_cpu_latency_files / f"cpu{cpu}"
    path.write_text("17\n")
    seen = []
    _, loop = make_loop(cpu=cpu, cpu_latency_us=0)
    stats = loop.run(lambda k, t: seen.append(path.read_text()), n_ticks=3)
    assert seen == ["n/a"] * 3 and path.read_text() == "17"
    assert stats.cpu_latency_us == 0
    assert any(f"CPU {cpu} held at 0 us" in n for n in stats.notes)

    def boom(k, t):
        seen.append(path.read_text())
        raise RuntimeError("tick failed")
    _, loop = make_loop(cpu=cpu, cpu_latency_us=25)
    with pytest.raises(RuntimeError):
        loop.run(boom, n_ticks=3)
    assert seen[-1] == "25" and path.read_text() == "17"


def test_a_set_up_that_fails_after_the_request_gives_it_back(_scratch_cpu_latency_files,
                                                            monkeypatch):
    """The collection after the request raises (a KeyboardInterrupt there, say): the
    request, the pinning and the rest are undone before the error leaves ``run``."""
    from palpsim.runtime import loop as loop_mod

    cpu = _own_cpu()
    path = _scratch_cpu_latency_files / f"cpu{cpu}"
    affinity = os.sched_getaffinity(0)

    def fail():
        assert path.read_text() == "n/a"  # the request was made
        raise KeyboardInterrupt
    monkeypatch.setattr(loop_mod.gc, "collect", fail)
    _, loop = make_loop(cpu=cpu, cpu_latency_us=0)
    with pytest.raises(KeyboardInterrupt):
        loop.run(lambda k, t: None, n_ticks=3)
    assert path.read_text() == "0" and os.sched_getaffinity(0) == affinity


def test_a_second_run_on_the_same_cpu_keeps_its_request_and_ends_with_the_first_value(
        _scratch_cpu_latency_files):
    """Run B starts while run A holds the CPU: B notes that it found the request held and
    writes nothing back at its end; A, ending last, writes back the value it found."""
    cpu = _own_cpu()
    path = _scratch_cpu_latency_files / f"cpu{cpu}"
    inner = []

    def tick_a(k, t):
        if k == 1:
            _, b = make_loop(cpu=cpu, cpu_latency_us=0)
            inner.append(b.run(lambda k, t: None, n_ticks=2))
            inner.append(path.read_text())
    _, a = make_loop(cpu=cpu, cpu_latency_us=0)
    a.run(tick_a, n_ticks=3)
    assert inner[1] == "n/a"  # B left A's request in place
    assert any("was already 0 us when the run started" in n for n in inner[0].notes)
    assert path.read_text() == "0"


def test_a_request_that_cannot_be_given_back_is_said(_scratch_cpu_latency_files, capsys):
    cpu = _own_cpu()
    path = _scratch_cpu_latency_files / f"cpu{cpu}"

    def tick(k, t):
        if k == 1:  # the file can no longer be read or written
            path.unlink()
            path.mkdir()
    _, loop = make_loop(cpu=cpu, cpu_latency_us=0)
    stats = loop.run(tick, n_ticks=3)
    msg = [n for n in stats.notes if "could not write back" in n]
    assert msg and "echo 0 >" in msg[0]
    assert "could not write back" in capsys.readouterr().err


def test_an_unpinned_loop_asks_only_for_a_single_cpu_it_may_run_on(
        _scratch_cpu_latency_files, monkeypatch):
    """Not pinned: the request is that CPU's when the thread may run on one CPU only
    (``taskset -c N``); on several, it is not made (a system-wide request made every vCPU
    poll, and the host took time back), and the note says so."""
    from palpsim.runtime import loop as loop_mod

    cpu = _own_cpu()
    path = _scratch_cpu_latency_files / f"cpu{cpu}"
    monkeypatch.setattr(loop_mod, "_only_cpu", lambda: cpu)
    seen = []
    _, loop = make_loop(cpu_latency_us=0)
    stats = loop.run(lambda k, t: seen.append(path.read_text()), n_ticks=2)
    assert seen == ["n/a"] * 2 and stats.cpu_latency_us == 0 and path.read_text() == "0"
    monkeypatch.setattr(loop_mod, "_only_cpu", lambda: None)
    _, loop = make_loop(cpu_latency_us=0)
    stats = loop.run(lambda k, t: seen.append(path.read_text()), n_ticks=2)
    assert seen[-2:] == ["0", "0"] and stats.cpu_latency_us is None
    assert any("not made: the loop runs on more than one CPU" in n for n in stats.notes)


def test_a_refused_cpu_latency_request_never_fails_the_run(tmp_path, monkeypatch):
    from palpsim.runtime import loop as loop_mod

    monkeypatch.setattr(loop_mod, "CPU_RESUME_LATENCY_PATH", str(tmp_path / "no" / "cpu{cpu}"))
    _, loop = make_loop(cpu_latency_us=0, cpu=_own_cpu())
    stats = loop.run(lambda k, t: None, n_ticks=3)
    assert stats.ticks == 3 and stats.cpu_latency_us is None
    assert any("CPU latency request unavailable" in n for n in stats.notes)
    with pytest.raises(ValueError, match="cpu_latency_us"):
        FixedRateLoop(PERIOD, cpu_latency_us=-1)
    with pytest.raises(ValueError, match="cpu_latency_us"):
        FixedRateLoop(PERIOD, cpu_latency_us=True)


@pytest.mark.real_cpu_latency
def test_the_kernel_sees_the_cpu_latency_request_while_the_loop_runs():
    """On this machine's own sysfs file; where it is absent or not writable, the run goes
    on without the request and says so."""
    from palpsim.runtime import loop as loop_mod

    cpu = _own_cpu()
    path = loop_mod.CPU_RESUME_LATENCY_PATH.format(cpu=cpu)
    if not os.access(path, os.W_OK):
        _, loop = make_loop(cpu=cpu, cpu_latency_us=0)
        stats = loop.run(lambda k, t: None, n_ticks=2)
        assert stats.ticks == 2 and stats.cpu_latency_us is None
        assert any("CPU latency request unavailable" in n for n in stats.notes)
        return
    with open(path) as f:
        before = f.read().strip()
    seen = []
    _, loop = make_loop(cpu=cpu, cpu_latency_us=0)
    loop.run(lambda k, t: seen.append(open(path).read().strip()), n_ticks=2)
    assert seen == ["n/a"] * 2 or before == "n/a"
    with open(path) as f:
        assert f.read().strip() == before

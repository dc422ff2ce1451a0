"""bench/rt_wait.py's bookkeeping on canned runs (the runs themselves are timing: bench only)."""

import json
import math

import pytest


@pytest.fixture
def bench(load_bench):
    return load_bench("rt_wait")


def test_the_tables_and_json_from_canned_runs(bench, monkeypatch, capsys):
    """Unprimed runs report no priming (None in strict JSON, '-' in the table); medians,
    worst values, the <= 5 us count and the recorded-against-before count come from
    the runs, round by round."""
    calls = []

    def one_run(extra, record, folder):
        calls.append((tuple(extra), record))
        r = len(calls)
        primed = "--prime-us" not in extra
        return {"controller_step_us": 2.0 + r % 3 if primed else 6.0 + r % 2,
                "controller_step_us_p50": 1.0, "prime_us_p99": 9.0 + r if primed else None,
                "p99_period_error_us": 3.0, "p99_lateness_us": 1.0, "max_lateness_us": 50.0,
                "missed_slots": 1 if record and r % 4 == 0 else 0, "cpu_latency_us": 0,
                "fault": None}

    monkeypatch.setattr(bench, "one_run", one_run)
    summary = bench.main(["2", "--json"])
    assert len(calls) == 12 and calls[0] == (("--cpu-latency-us", "off", "--prime-us", "off"),
                                             False)
    json.dumps(summary, allow_nan=False)  # strict JSON: no NaN anywhere
    assert summary["unprimed"]["prime_us_p99"] == {"median": None, "worst": None,
                                                   "runs": [None, None]}
    d = summary["default"]
    assert d["prime_us_p99"]["runs"] == [14.0, 20.0] and d["prime_us_p99"]["worst"] == 20.0
    assert d["step_p99_at_most_target"] == 2
    assert summary["halting"]["step_p99_at_most_target"] == 0
    err = capsys.readouterr().err
    assert "| priming call p99 (us) | - | - | 17.00 [20.00] |" in err
    assert "unprimed: the recorded run missed no more slots than the run right before it " \
           "in 1/2 rounds" in err
    assert not any(isinstance(v, float) and math.isnan(v)
                   for s in summary.values() for m in s.values() if isinstance(m, dict)
                   for v in m["runs"])

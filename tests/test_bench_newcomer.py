"""bench/newcomer.py's bookkeeping on canned output (the runs themselves: bench only)."""


import pytest

MAKE_TEST = """\
tests/a.py ....
=== 991 passed, 1 skipped, 1 warning in 309.83s (0:05:09) ===
6 passed, 993 deselected in 150.20s (0:02:30)
=== 1 failed, 1 passed, 997 deselected in 74.00s ===
"""


@pytest.fixture
def bench(load_bench):
    return load_bench("newcomer")


def test_the_tiers_are_summed_and_timed_apart(bench):
    assert bench._pytest_counts(MAKE_TEST) == {"passed": 998, "skipped": 1, "failed": 1}
    assert bench._pytest_tiers_s(MAKE_TEST) == [309.83, 150.2, 74.0]


def test_the_readme_block_is_the_measured_figures_and_says_what_is_over(bench, tmp_path):
    res = {"commit": "0123456789abcdef", "cores": 2, "machine": "x86_64", "python": "3.11.7",
           "install_s": 11.4, "make_demo_total_s": 111.5, "demo_warm_s": 10.3,
           "check_s": 84.4, "test_s": 625.1, "test_tiers_s": [330.0, 150.0, 74.0],
           "test_counts": {"passed": 1003, "failed": 0, "skipped": 1},
           "targets_met": {"make_demo_total": True, "demo_warm": True, "check": True,
                           "test": False}}
    readme = tmp_path / "README.md"
    readme.write_text("a\n<!-- newcomer -->\nSTALE\n<!-- /newcomer -->\nb\n")
    bench.write_readme(res, readme)
    text = readme.read_text()
    assert "STALE" not in text and text.startswith("a\n") and text.endswith("b\n")
    assert "| first `make demo`, install included | 112 | 120 |" in text
    assert "| `make test` | 625 | 480 |" in text
    assert "1003 passed, 0 failed, 1 skipped" in text and "330 s, 150 s, 74 s" in text
    assert "Over its limit: test." in text

"""make test's tiers stay whole: the real-time runs collect only the files the Makefile
lists (REALTIME_TESTS), so a real-time test in any other file would run in no tier at all
(the parallel tier leaves out every real-time test)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REALTIME_MARK = re.compile(r"pytest\.mark\.realtime\b(?!_)")


def makefile_realtime_tests(text: str) -> set[str]:
    """The files of ``REALTIME_TESTS := ...`` (with backslash continuations) in ``text``."""
    m = re.search(r"^REALTIME_TESTS\s*:=\s*((?:.*\\\n)*.*)$", text, re.M)
    assert m, "the Makefile has no REALTIME_TESTS"
    return set(m.group(1).replace("\\\n", " ").split())


def files_with_realtime_tests(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in (root / "tests").rglob("test_*.py")
            if REALTIME_MARK.search(p.read_text())}


def test_every_file_with_a_realtime_test_is_in_the_realtime_tiers():
    listed = makefile_realtime_tests((ROOT / "Makefile").read_text())
    found = files_with_realtime_tests(ROOT)
    assert found, "no real-time test found: the marker's spelling changed?"
    assert found <= listed, f"add to REALTIME_TESTS in the Makefile: {sorted(found - listed)}"
    assert all((ROOT / f).is_file() for f in listed), listed


def test_the_check_sees_a_file_left_out(tmp_path):
    (tmp_path / "tests" / "a").mkdir(parents=True)
    mark = "@pytest." + "mark.realtime"  # not spelled out: this file holds no such test
    (tmp_path / "tests" / "a" / "test_x.py").write_text(mark + "\ndef test(): 1\n")
    (tmp_path / "tests" / "a" / "test_y.py").write_text(mark + "_paired\n")
    assert files_with_realtime_tests(tmp_path) == {"tests/a/test_x.py"}
    listed = makefile_realtime_tests("X := 1\nREALTIME_TESTS := tests/b.py \\\n  tests/c.py\n"
                                     "test:\n")
    assert listed == {"tests/b.py", "tests/c.py"}

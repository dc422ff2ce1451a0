"""The report's sentences are generated from the numbers (jinja2 templates)."""

import dataclasses
from pathlib import Path

from palpsim.experiments.base import MetricRow, Result
from palpsim.report.reproduce import differences, render, report_context

META = {"palpsim_version": "test", "mode": "full", "elapsed_s": 1.0}


def _result(value, paper=0.05, verdict="differs", note="n<b>"):
    row = MetricRow("force_step", "1 N", "x", "time_to_63_s", value, "s", paper, verdict, note)
    ok = MetricRow("force_step", "5 N", "x", "time_to_63_s", 0.05, "s", 0.05, "agrees")
    return Result("force_step", None, {}, [row, ok])


def _md(res):
    ctx = report_context([res], {"force_step": [(Path("f.png"), "cap")]}, META)
    return render("reproduce.md.j2", ctx), render("reproduce.html.j2", ctx)


def test_the_differs_sentence_changes_with_the_numbers():
    a, b = _result(0.0812), _result(0.1234, paper=0.06)
    sa, sb = differences(a), differences(b)
    assert "time_to_63_s = 0.0812 s (paper 0.05)" in sa
    assert "time_to_63_s = 0.1234 s (paper 0.06)" in sb
    assert sa.startswith("1 row(s) differ") and sa != sb
    md, html = _md(b)
    assert f"**Differs:** {sb}" in md and sb in html
    # the table and the sentence print the same value
    assert "| 1 N | x | time_to_63_s | 0.1234 | s | 0.06 | differs |" in md


def test_no_sentence_when_every_row_agrees_and_counts_follow_the_rows():
    res = _result(0.05, verdict="agrees")
    assert differences(res) == ""
    md, html = _md(res)
    assert "Differs:" not in md and "Differs:" not in html
    assert "| force_step | fitted | 2 | 0 | 0 |" in md
    two = dataclasses.replace(res, rows=[*res.rows, dataclasses.replace(
        res.rows[0], setting="9 N", value=0.2, verdict="differs")])
    md2, _ = _md(two)
    assert "| force_step | fitted | 2 | 1 | 0 |" in md2 and "9 N x time_to_63_s = 0.2 s" in md2


def test_html_is_escaped_markdown_is_not():
    md, html = _md(_result(0.0812))
    assert "n&lt;b&gt;" in html and "<td>n<b>" not in html
    assert "| n<b> |" in md

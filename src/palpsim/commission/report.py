"""The commissioning report: a template filled with the steps' computed values."""

from __future__ import annotations

from typing import Any

from .._templates import render

__all__ = ["render_report"]


def render_report(c: Any) -> str:
    from .steps import STEPS

    return render("palpsim.commission", "report.md.j2", backend=c.backend, port=c.port,
                  steps=STEPS, state=c.state, rig=c.rig,
                  identified=c.identified is not None)

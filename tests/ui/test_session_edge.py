"""No valid case faults the loop (issue 17): the largest lumps the validation accepts at
the edge of the workspace, clicked at and pressed toward the stroke limit, and a restart
with the finger's start point free; the same lumps a millimetre further out are refused."""

import time

import pytest

from palpsim.exam.cases import EDGE_GAP_M
from palpsim.params import ParameterError
from palpsim.tissue import Lump, Tissue
from palpsim.tissue.geometry import Sphere
from palpsim.ui.app import build_app

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def _run_for(s, seconds):
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        assert s.fault is None and not s.supervisor.faulted, s.fault
        time.sleep(0.05)


def test_an_edge_lump_cannot_fault_the_loop(tmp_path):
    web = build_app(cases_dir=tmp_path / "c", record_dir=tmp_path / "r")
    s = web.session
    side = "x"  # the lump at the +x edge (the axes are alike)
    lim = s.supervisor.limits.soft_limit_m - EDGE_GAP_M
    r = 0.006
    c = (lim - r, 0.0) if side == "x" else (0.0, lim - r)
    lump = Lump(Sphere(c, r), 0.5 * s.guard.limit_n_per_m, name="edge")
    s.set_tissue(Tissue(lumps=(lump,)))
    with pytest.raises(ParameterError, match="soft limit"):
        s.set_tissue(Tissue(lumps=(Lump(Sphere((c[0] + 1e-3 * (side == "x"),
                                                c[1] + 1e-3 * (side == "y")), r), 1000.0),)))
    s.start()
    try:
        _run_for(s, 1.0)
        far = s.finger_limit_m
        # clicks with the pressing force of a firm finger: into the lump's centre and
        # beyond it (where its nearest surface, and so its push, faces the limit), beyond
        # the lump at the limit, along the edge past it, back
        a, b = lim - r, lim - r / 2
        targets = [(a, 0.0), (b, 0.0), (far, 0.0), (0.0, 0.0), (far, -0.012), (far, 0.012),
                   (a, 0.004)]
        if side == "y":
            targets = [(q, p) for p, q in targets]
        for p in targets:
            s.set_finger(p, 3.0)
            _run_for(s, 1.5)
        # a restart returns the finger to its start point, clear of every lump
        s.stop()
        s.start()
        _run_for(s, 1.0)
    finally:
        s.stop()

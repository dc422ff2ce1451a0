"""The closed-loop kernel: a batch equals the same single runs, and the compiled
kernel equals the same code run as plain Python (NUMBA_DISABLE_JIT=1)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from palpsim.params import preset
from palpsim.simulate.run import simulate, simulate_batch

RTOL = 1e-9


def _assert_close(a: np.ndarray, b: np.ndarray, name: str) -> None:
    # relative to the channel's scale: fastmath may reassociate the last bits
    scale = max(float(np.max(np.abs(a))), 1e-300)
    err = float(np.max(np.abs(a - b))) / scale if a.size else 0.0
    assert err <= RTOL, f"{name}: relative deviation {err:.3g}"


def _variants():
    cfg = preset()
    return [cfg.replace(mechanics=cfg.mechanics.replace(moving_mass_kg=m))
            for m in (0.08, 0.2, 0.45)]


@pytest.mark.parametrize("seed", [3, 11])
def test_batch_equals_single_runs(seed):
    cfgs = _variants()
    t_s = 0.3
    batch = simulate_batch(cfgs, t_s, seed=seed, settle_s=0)
    for j, c in enumerate(cfgs):
        single = simulate(c, t_s, seed=seed + j, settle_s=0)
        for name, ch in single.channels.items():
            assert batch.channels[name].shape[:2] == ch.shape
            _assert_close(ch, batch.channels[name][:, :, j], f"{name}[{j}]")


def test_batch_of_many_lanes_equals_single_runs():
    # more lanes than one block, and a partial last block
    cfg = preset()
    cfgs = [cfg.replace(mechanics=cfg.mechanics.replace(moving_mass_kg=0.1 + 0.03 * j))
            for j in range(7)]
    batch = simulate_batch(cfgs, 0.1, seed=5, settle_s=0)
    for j in (0, 3, 6):
        single = simulate(cfgs[j], 0.1, seed=5 + j, settle_s=0)
        for name, ch in single.channels.items():
            _assert_close(ch, batch.channels[name][:, :, j], f"{name}[{j}]")


def test_three_axis_batch_equals_single_runs():
    # 3 axes: 4 variants per block; 5 variants leave a partial block
    cfg = preset().replace(n_axes=3)
    cfgs = [cfg.replace(mechanics=cfg.mechanics.replace(moving_mass_kg=0.1 + 0.04 * j))
            for j in range(5)]
    batch = simulate_batch(cfgs, 0.1, seed=9, settle_s=0)
    for j in (0, 4):
        single = simulate(cfgs[j], 0.1, seed=9 + j, settle_s=0)
        for name, ch in single.channels.items():
            assert ch.shape[1] == 3
            _assert_close(ch, batch.channels[name][:, :, j], f"{name}[{j}]")


def test_chunked_advance_equals_one_call():
    """Advancing in chunks (noise drawn per chunk) equals one kernel call."""
    from palpsim.simulate.run import ClosedLoopRun

    cfg = preset()
    a = ClosedLoopRun([cfg], 0.2, seed=4)
    a.advance(0, a.n_ticks, a.draw_noise(a.n_ticks))
    b = ClosedLoopRun([cfg], 0.2, seed=4)
    for k0 in range(0, b.n_ticks, 7):
        k1 = min(b.n_ticks, k0 + 7)
        b.advance(k0, k1, b.draw_noise(k1 - k0))
    np.testing.assert_array_equal(a.rec, b.rec)


_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    from palpsim.params import preset
    from palpsim.simulate.run import simulate
    r = simulate(preset(), 0.05, seed=7, settle_s=0)
    np.savez(sys.argv[1], **r.channels)
""")


def test_compiled_equals_pure_python(tmp_path):
    out = tmp_path / "py.npz"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    subprocess.run([sys.executable, "-c", _SCRIPT, str(out)], check=True, env=env,
                   timeout=120)
    py = np.load(out)
    compiled = simulate(preset(), 0.05, seed=7, settle_s=0)
    for name, ch in compiled.channels.items():
        _assert_close(py[name], ch, name)

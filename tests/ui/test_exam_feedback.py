"""The feedback page's force profile (issue 17, item 3): short, and its peak is the
largest force the scores give."""

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


def test_the_force_profile_keeps_the_peak_and_is_short():
    from palpsim.ui.exam import FORCE_PROFILE_POINTS, force_profile

    rng = np.random.default_rng(3)
    t = np.arange(5003) * 0.005
    f = rng.normal(size=(5003, 2))
    p = force_profile(t, f)
    mag = np.linalg.norm(f, axis=1)
    assert len(p["force_n"]) <= FORCE_PROFILE_POINTS and len(p["force_n"]) == len(p["time_s"])
    assert max(p["force_n"]) == mag.max()
    step = -(-len(t) // FORCE_PROFILE_POINTS)  # the slow way: a loop over the runs
    assert p["force_n"] == [float(mag[i:i + step].max()) for i in range(0, len(t), step)]
    assert force_profile(t[:0], f[:0]) == {"time_s": [], "force_n": []}

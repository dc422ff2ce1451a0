"""The wiring: concrete parts are named in one place and none is silently replaced."""

import subprocess
import sys
from pathlib import Path

import pytest

from palpsim.assemble import build_system, open_device, sim_system
from palpsim.params import ParameterError, preset
from palpsim.runtime.rtcheck import run_system

SRC = Path(__file__).resolve().parents[1] / "src" / "palpsim"


@pytest.mark.parametrize("missing", ["palpsim.device.safety", "palpsim.device.sim",
                                     "palpsim.control"])
def test_a_missing_part_fails_loudly_at_import(missing):
    """No stand-in: with a part unimportable, the wiring does not import at all."""
    code = (f"import sys; sys.modules[{missing!r}] = None\n"
            "try:\n    import palpsim.assemble\nexcept ImportError as e:\n"
            "    print('ImportError', e)\nelse:\n    print('imported')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.stdout.startswith("ImportError"), r.stdout + r.stderr


def test_no_stand_in_is_left_in_the_package():
    offenders = [p.name for p in SRC.rglob("*.py") if "Fallback" in p.read_text()]
    assert offenders == []


def test_the_runtime_refuses_to_run_unsupervised():
    s = sim_system(preset())
    with pytest.raises(ValueError, match="supervisor is required"):
        run_system(s.config, s.device, s.controller, None, 0.1)


def test_the_system_is_the_real_parts_and_names_them():
    cfg = preset()
    s = build_system(cfg, open_device("sim", cfg))
    assert s.names() == {"device": "SimDevice", "controller": "ForceController",
                         "supervisor": "SafetySupervisor"}
    assert s.supervisor.device is s.device  # the supervisor wraps the raw device
    with pytest.raises(ParameterError, match="unknown backend"):
        open_device("usb", cfg)
    with pytest.raises(ParameterError, match="needs a port"):
        open_device("serial", cfg)


def test_the_trainer_watchdog_is_relaxed_only_where_asked():
    cfg = preset()
    strict, relaxed = sim_system(cfg), sim_system(cfg, watchdog_s=2.0)
    assert relaxed.supervisor.limits.watchdog_timeout_s == pytest.approx(2.0)
    assert strict.supervisor.limits.watchdog_timeout_s < 0.2

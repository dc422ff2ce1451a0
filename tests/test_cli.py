import json
import subprocess
import sys
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from palpsim.bench import run_benchmarks
from palpsim.cli import main
from palpsim.params import preset

pytestmark = pytest.mark.slow  # runs the commands, some in subprocesses


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "palpsim.cli", *args], capture_output=True,
                          text=True, timeout=300)


def cli_here(capsys, *args):
    """The command in this process (a refusal must be a return code and one line on
    stderr; an uncaught exception would fail the test): five seconds faster per call
    than a fresh interpreter. ``run_cli`` keeps the checks of a real process."""
    capsys.readouterr()
    rc = main(list(args))
    out = capsys.readouterr()
    return SimpleNamespace(returncode=rc, stdout=out.out, stderr=out.err)


def test_simulate_writes_recording_and_figure(tmp_path):
    rc = main(["simulate", "--duration", "0.5", "--out", str(tmp_path)])
    assert rc == 0
    with h5py.File(tmp_path / "recording.h5") as f:
        assert f["generation_force_n"].shape[1] == 2
        assert f["generation_force_n"].attrs["unit"] == "N"
        assert "config_toml" in f.attrs
    assert (tmp_path / "figure.png").stat().st_size > 10_000


def test_bad_config_is_one_line_no_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    for text, key in [("[mechanics]\nmoving_mass_kg = -0.1\n", "mechanics.moving_mass_kg"),
                      ("[valve]\nbogus = 1\n", "valve.bogus"),
                      ("n_axes = 'two'\n", "n_axes"),
                      ("[controller]\nq_time_constant_s = nan\n", "controller.q_time_constant_s"),
                      ("[sensors]\nencoder_resolution_m = 1.0\n", "sensors.encoder_resolution_m"),
                      ("n_axes = 2.0\n", "n_axes"),
                      ("[sensors]\nseed = 2014.0\n", "sensors.seed")]:
        bad.write_text(text)
        r = cli_here(capsys, "simulate", "--config", str(bad), "--out", str(tmp_path / "o"))
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and key in lines[0], r.stderr
        assert "Traceback" not in r.stderr


def test_bad_bytes_and_seed_are_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe[mechanics]")
    for args in (["--config", str(bad)], ["--scenario", str(bad)], ["--seed", "-5"]):
        r = run_cli("simulate", *args, "--duration", "0.1", "--out", str(tmp_path / "o"))
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr


def test_bad_scenario_is_refused(tmp_path, capsys):
    sc = tmp_path / "s.toml"
    for text, key in [('operator = 5\n', "operator"),
                      ('[reference]\nkind = "step"\naxes = ["x"]\n', "reference.axes"),
                      ('[operator]\nkind = "hold"\nposition_m = [0.0, 0.0, 0.0, 0.0]\n',
                       "operator.position_m")]:
        sc.write_text(text)
        r = cli_here(capsys, "simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
        assert r.returncode == 2 and key in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    sc.write_text('duration_s = 1.0\n[operator]\nkind = "dance"\n')
    r = cli_here(capsys, "simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "operator.kind" in r.stderr and "Traceback" not in r.stderr
    sc.write_text('duration_s = 1.0\n[[tissue.lumps]]\nshape = "sphere"\ncenter_m = [0.2, 0.0]\n'
                  'radius_m = 0.01\nnormal_stiffness_n_per_m = 2000.0\n')
    r = cli_here(capsys, "simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr


def test_benchmark_agrees_and_reports_keys():
    res = run_benchmarks(preset(), n_variants=4, single_s=0.2, batch_s=0.05, reduced_s=0.3)
    for k in ("hifi_single_rtf", "hifi_batch_variant_s_per_s_per_core", "reduced_kernel_rtf",
              "python_control_rtf", "python_control_forced_response_rtf",
              "reduced_vs_python_control_ratio"):
        assert res[k] > 0
    assert res["reduced_agree"], res["reduced_max_abs_difference_n"]
    # the ratio is taken against python-control's faster call, forced_response
    assert res["reduced_vs_python_control_ratio"] == pytest.approx(
        res["reduced_kernel_rtf"] / res["python_control_forced_response_rtf"], rel=1e-12)
    assert res["reduced_vs_python_control_input_output_ratio"] == pytest.approx(
        res["reduced_kernel_rtf"] / res["python_control_rtf"], rel=1e-12)
    json.dumps(res)


def test_python_control_paths_and_kernel_compute_the_same_loop():
    """forced_response and input_output_response of the built loop, and palpsim's kernel,
    give the same fg for a step and a sine demand (the comparison is like for like)."""
    from palpsim.bench import reduced_loop_python_control, reduced_palpsim, run_python_control
    from palpsim.plant.reduced import ReducedAxis

    cfg = preset()
    axis = ReducedAxis.from_config(cfg)
    t = np.arange(400) * 1e-3
    fd = np.stack([np.where(t >= 0.05, 1.0, 0.0), 2.0 * np.sin(2 * np.pi * 3.0 * t)], axis=1)
    loop = reduced_loop_python_control(cfg, axis, 1e-3, 2)
    fr = run_python_control(loop, t, fd, "forced_response")
    io = run_python_control(loop, t, fd, "input_output_response")
    ps = reduced_palpsim(cfg, axis, 1e-3, fd)
    assert np.max(np.abs(fr)) > 0.5  # the loop responds: the comparison is not of zeros
    np.testing.assert_allclose(io, fr, atol=1e-9)
    np.testing.assert_allclose(ps, fr, atol=1e-9)


def test_absurd_operator_force_is_refused(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text('[operator]\nkind = "force_ramp"\npeak_force_n = -1e6\n')
    r = run_cli("simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "peak_force_n" in r.stderr and "Traceback" not in r.stderr


def test_every_import_inside_the_commands_resolves():
    """Commands import their work lazily (a fast --help); a stale lazy import would only
    fail when the command runs. Resolve every one of them here."""
    import ast
    import importlib
    from pathlib import Path

    import palpsim.cli

    root = Path(palpsim.cli.__file__).parent
    missing = []
    for f in sorted(root.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = "palpsim.cli" if node.level == 1 else "palpsim"
                mod = importlib.import_module(f"{base}.{node.module}" if node.module else base)
                missing += [f"{f.name}: {node.module}.{a.name}" for a in node.names
                            if not hasattr(mod, a.name)
                            and importlib.util.find_spec(f"{mod.__name__}.{a.name}") is None]
    assert missing == []


@pytest.mark.parametrize("args", [
    ["simulate", "--duration", "1e9"], ["simulate", "--duration", "1e-9"],
    ["simulate", "--seed", "12345678901234567890123"], ["run", "--duration", "1e300"],
    ["virtual-rig", "--duration", "1e10"], ["bench", "--variants", "-5"],
    ["rt-check", "--rate", "nan"], ["calibrate", "--draws", "-1"], ["identify", "--axis", "9"],
])
def test_extreme_arguments_are_refused_before_any_work(args, tmp_path):
    r = subprocess.run([sys.executable, "-m", "palpsim.cli", *args], capture_output=True,
                       text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "out of range" in r.stderr or "expected" in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_output_paths_are_checked_before_any_work(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep me")
    cases = [(["simulate", "--out", str(f), "--duration", "0.1"], "not a folder"),
             (["reproduce", "--out", str(f), "--quick"], "not a folder"),
             (["run", "--record", str(f), "--duration", "0.1"], "pass --force"),
             (["run", "--record", str(tmp_path), "--duration", "0.1"], "is a folder"),
             (["replay", str(tmp_path / "none.h5"), "--out", str(tmp_path)], "no such"),
             (["identify", "--make-test-recording", str(tmp_path)], "is a folder")]
    for args, needle in cases:
        r = cli_here(capsys, *args)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, \
            (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f.read_text() == "keep me"  # never overwritten


def test_run_with_a_device_that_does_not_open_leaves_no_file(tmp_path):
    rec = tmp_path / "r.h5"
    r = run_cli("run", "--backend", "serial", "--port", str(tmp_path / "no-such-tty"),
                "--duration", "0.1", "--record", str(rec))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert not rec.exists()


@pytest.mark.parametrize("text, key", [
    ('[operator]\nkind = "hold"\nposition_m = [nan, 0.0]\n', "operator.position_m[0]"),
    ('[operator]\nkind = "trace_circle"\ncenter_m = [0.0, 0.0]\nradius_m = 0.005\n'
     'period_s = 0.0\n', "operator.period_s"),
    ('[operator]\nkind = "sinusoid"\nfrequency_hz = inf\n', "operator.frequency_hz"),
    ('[operator]\nkind = [1]\n', "operator"),
    ('[[tissue.lumps]]\nshape = ["sphere"]\n', "tissue.lumps[0].shape"),
    ('[[tissue.lumps]]\nshape = "sphere"\ncenter_m = [0.0, 0.0]\nradius_m = "r"\n'
     'normal_stiffness_n_per_m = 1.0\n', "tissue.lumps[0].radius_m"),
])
def test_scenario_values_the_old_validators_missed(text, key, tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(text)
    r = run_cli("simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and key in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "nan N" not in r.stdout

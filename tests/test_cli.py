import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from palpsim.bench import run_benchmarks
from palpsim.cli import main
from palpsim.params import preset


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "palpsim.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_simulate_writes_recording_and_figure(tmp_path):
    rc = main(["simulate", "--duration", "0.5", "--out", str(tmp_path)])
    assert rc == 0
    with h5py.File(tmp_path / "recording.h5") as f:
        assert f["generation_force_n"].shape[1] == 2
        assert f["generation_force_n"].attrs["unit"] == "N"
        assert "config_toml" in f.attrs
    assert (tmp_path / "figure.png").stat().st_size > 10_000


def test_bad_config_is_one_line_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    for text, key in [("[mechanics]\nmoving_mass_kg = -0.1\n", "mechanics.moving_mass_kg"),
                      ("[valve]\nbogus = 1\n", "valve.bogus"),
                      ("n_axes = 'two'\n", "n_axes"),
                      ("[controller]\nq_time_constant_s = nan\n", "controller.q_time_constant_s"),
                      ("[sensors]\nencoder_resolution_m = 1.0\n", "sensors.encoder_resolution_m"),
                      ("n_axes = 2.0\n", "n_axes"),
                      ("[sensors]\nseed = 2014.0\n", "sensors.seed")]:
        bad.write_text(text)
        r = run_cli("simulate", "--config", str(bad), "--out", str(tmp_path / "o"))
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


def test_bad_scenario_is_refused(tmp_path):
    sc = tmp_path / "s.toml"
    for text, key in [('operator = 5\n', "operator"),
                      ('[reference]\nkind = "step"\naxes = ["x"]\n', "reference.axes"),
                      ('[operator]\nkind = "hold"\nposition_m = [0.0, 0.0, 0.0, 0.0]\n',
                       "operator.position_m")]:
        sc.write_text(text)
        r = run_cli("simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
        assert r.returncode == 2 and key in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    sc.write_text('duration_s = 1.0\n[operator]\nkind = "dance"\n')
    r = run_cli("simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "operator.kind" in r.stderr and "Traceback" not in r.stderr
    sc.write_text('duration_s = 1.0\n[[tissue.lumps]]\nshape = "sphere"\ncenter_m = [0.2, 0.0]\n'
                  'radius_m = 0.01\nnormal_stiffness_n_per_m = 2000.0\n')
    r = run_cli("simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"))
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

"""The report's numbers are the store's, and Sobol' indices find the parameter that matters."""

import json

import numpy as np
from conftest import spec_text

from palpsim.cli import main
from palpsim.sweep.store import open_results


def test_sweep_command_writes_store_report_and_maps(write_spec, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(write_spec(spec_text())), "--out", str(out), "--inline"]) == 0
    printed = capsys.readouterr().out
    assert "6 variants in 3 chunks on inline (this process): 3 computed" in printed
    ds = open_results(out)
    assert set(ds.dims) >= {"mechanics.moving_mass_kg", "mechanics.viscous_damping_n_s_per_m",
                            "setting", "axis"}
    doc = json.loads((out / "report.json").read_text())
    row = next(o for o in doc["outputs"] if o["output"] == "time_to_63_s[1 N, x]")
    v = ds["time_to_63_s"].sel(setting="1 N", axis="x").values
    assert row["min"] == float(v.min()) and row["max"] == float(v.max())
    assert (out / "map_0.png").stat().st_size > 1000
    text = (out / "report.md").read_text()
    assert "| time_to_63_s[1 N, x] | 6 |" in text
    assert ds.attrs["palpsim_version"] and "time_to_63_s" in ds.attrs["spec"]


def test_sobol_indices_rank_the_parameter_that_matters(write_spec, tmp_path):
    """The 3 Hz gain of the force sine over the nominal gain Kpn (the DOB's plant model:
    it sets the loop gain) and the accelerometer lag (which the force loop barely sees):
    the total index ST of Kpn must dominate. Kept small: N = 4 (24 variants)."""
    text = """
[sweep]
base = "takaiwa2014"
evaluation = "force_sine"
quick = true
metrics = ["gain"]
sampling = "sobol"
n = 4
seed = 3
chunk_size = 12

[[parameter]]
key = "controller.nominal_gain_n_per_v"
low = 20.0
high = 60.0

[[parameter]]
key = "sensors.accel_lag_s"
low = 0.0005
high = 0.001
"""
    out = tmp_path / "sob"
    assert main(["sweep", str(write_spec(text)), "--out", str(out), "--inline"]) == 0
    doc = json.loads((out / "report.json").read_text())
    rows = [r for r in doc["sensitivity"]["rows"] if r["output"] == "gain[3 Hz, x]"]
    st = {r["parameter"]: r["ST"] for r in rows}
    assert st["controller.nominal_gain_n_per_v"] > 5 * abs(st["sensors.accel_lag_s"])
    assert np.isfinite(list(st.values())).all()

"""A study's spec: samples in a fixed order, and every bad spec refused in one line."""

import numpy as np
import pytest
from conftest import spec_text

from palpsim.cli import main
from palpsim.params import ParameterError
from palpsim.sweep.spec import n_variants, parse_spec


def test_grid_samples_every_combination_in_order():
    spec = parse_spec(spec_text(steps=3))
    x = spec.samples()
    assert n_variants(spec) == 6 and x.shape == (6, 2)
    np.testing.assert_allclose(x[:, 0], [0.08, 0.08, 0.12, 0.12, 0.16, 0.16])
    np.testing.assert_allclose(x[:, 1], [5.0, 15.0] * 3)


def test_sobol_and_morris_designs_have_salib_sizes_and_stay_in_range():
    base = spec_text().replace('sampling = "grid"', 'sampling = "{s}"\nn = 8')
    base = base.replace("steps = 3", "").replace("values = [5.0, 15.0]",
                                                  "low = 5.0\nhigh = 15.0")
    for s, size in (("sobol", 8 * (2 * 2 + 2)), ("morris", 8 * 3), ("qmc", 8), ("random", 8)):
        spec = parse_spec(base.replace("{s}", s))
        x = spec.samples()
        assert x.shape == (size, 2) == (n_variants(spec), 2)
        assert np.all((x[:, 0] >= 0.08) & (x[:, 0] <= 0.16))
        assert np.all((x[:, 1] >= 5.0) & (x[:, 1] <= 15.0))
        np.testing.assert_array_equal(x, parse_spec(base.replace("{s}", s)).samples())


BAD = {
    "unknown key": (spec_text(extra="colour = 1"), "sweep.colour: unknown key"),
    "unknown parameter": (spec_text().replace("mechanics.moving_mass_kg", "mechanics.mass"),
                          "mechanics.mass"),
    "out of range": (spec_text().replace("low = 0.08", "low = -0.08"), "moving_mass_kg"),
    "grid without steps": (spec_text().replace("steps = 3", ""), "needs 'steps'"),
    "unknown sampling": (spec_text().replace('"grid"', '"latin"'), "sweep.sampling"),
    "unknown evaluation": (spec_text().replace('"force_step"', '"juggle"'), "juggle"),
    "random without n": (spec_text().replace('"grid"', '"random"').replace("steps = 3", "")
                         .replace("values = [5.0, 15.0]", "low = 5.0\nhigh = 15.0"),
                         "needs the number of samples"),
    "bad chunk size": (spec_text(chunk_size=0), "sweep.chunk_size"),
    "low above high": (spec_text().replace("high = 0.16", "high = 0.05"), "low must be < high"),
    "not toml": ("[sweep\nbase=", "not valid TOML"),
    "values with steps": (spec_text().replace("values = [5.0, 15.0]",
                                              "values = [5.0, 15.0]\nsteps = 2"), "'values'"),
    "list with ranges": (spec_text().replace('"grid"', '"list"'), "list sampling takes"),
    "lists of two lengths": (
        spec_text().replace('"grid"', '"list"').replace(
            "low = 0.08\nhigh = 0.16\nsteps = 3", "values = [0.08, 0.1, 0.12]"),
        "lists of one length"),
    "boolean": (spec_text().replace("quick = true", "quick = 1"), "sweep.quick"),
    "n with grid": (spec_text(extra="n = 4"), "grid sampling takes no n"),
    "sobol with one parameter": (
        spec_text().replace('"grid"', '"sobol"\nn = 4').replace("steps = 3", "")
        .split("[[parameter]]\nkey = \"mechanics.viscous")[0], ">= 2 parameters"),
    "limit metric": (spec_text().replace('"force_step"', '"stiffness_limit"')
                     .replace("quick = true", "quick = false"), "'time_to_63_s' is not one"),
    "a method, not a parameter": (spec_text().replace("mechanics.moving_mass_kg",
                                                      "mechanics.replace"), "no such"),
    "integer parameter": (spec_text().replace("mechanics.moving_mass_kg", "sensors.seed")
                          .replace("low = 0.08\nhigh = 0.16", "low = 1.0\nhigh = 5.0"),
                          "not a real-valued parameter"),
    "repeated value": (spec_text().replace("values = [5.0, 15.0]", "values = [5.0, 5.0]"),
                       "listed twice"),
    "one step": (spec_text().replace("steps = 3", "steps = 1"), "steps"),
    "broken base": (spec_text().replace('"takaiwa2014"', '"broken.toml"'), "broken.toml"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_specs_are_refused_in_one_line(case, write_spec, tmp_path, capsys):
    text, words = BAD[case]
    (tmp_path / "broken.toml").write_text("[mechanics\nmoving_mass_kg = ")
    with pytest.raises(ParameterError, match=None) as exc:
        parse_spec(text, tmp_path)
    assert words in str(exc.value)
    rc = main(["sweep", str(write_spec(text)), "--out", str(tmp_path / "out"), "--inline"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("palpsim sweep: error:")
    assert not (tmp_path / "out" / "results.zarr").exists()  # refused before any work


def test_a_metric_the_experiment_does_not_report_is_refused(write_spec, tmp_path, capsys):
    """Known when the first chunk comes back: refused then, before anything is stored (the
    corrected spec then runs into the same folder without --overwrite)."""
    text = spec_text().replace('"overshoot_pct"', '"wobble_pct"')
    rc = main(["sweep", str(write_spec(text)), "--out", str(tmp_path / "o"), "--inline"])
    err = capsys.readouterr().err.replace("\r", "\n")  # the progress bar's lines, then it
    errors = [line for line in err.splitlines() if "error" in line]
    assert rc == 2 and len(errors) == 1 and "'wobble_pct' is not a metric" in errors[0]
    assert not (tmp_path / "o" / "results.zarr").exists()


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:abc", "tcp://", "localhost:8786"])
def test_a_bad_scheduler_address_is_refused_in_one_line(address, write_spec, tmp_path,
                                                        capsys):
    rc = main(["sweep", str(write_spec(spec_text())), "--out", str(tmp_path / "o"),
               "--scheduler", address])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "tcp://HOST:PORT" in err


def test_a_binary_spec_is_refused_in_one_line(tmp_path, capsys):
    p = tmp_path / "spec.toml"
    p.write_bytes(b"\xff\xfe\x00[sweep]")
    assert main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_the_shipped_example_specs_are_valid():
    from pathlib import Path

    from palpsim.sweep.spec import load_spec

    files = sorted((Path(__file__).parents[2] / "examples" / "sweeps").glob("*.toml"))
    assert len(files) >= 3
    for f in files:
        spec = load_spec(f)
        assert spec.samples().shape == (n_variants(spec), len(spec.parameters))

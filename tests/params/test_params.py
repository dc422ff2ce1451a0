import dataclasses
import math

import pytest

from palpsim.params import (
    ControllerParams,
    DeviceConfig,
    MechanicsParams,
    ParameterError,
    dumps_config,
    from_dict,
    load_config,
    preset,
    save_config,
)


def test_preset_is_default_config():
    assert preset() == DeviceConfig()
    assert preset("takaiwa2014").cylinder.bore_m == pytest.approx(9.3e-3)


def test_params_are_frozen():
    cfg = preset()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_axes = 3  # type: ignore[misc]


@pytest.mark.parametrize("bad, key", [
    ({"mechanics": {"moving_mass_kg": -1.0}}, "mechanics.moving_mass_kg"),
    ({"mechanics": {"moving_mass_kg": math.nan}}, "mechanics.moving_mass_kg"),
    ({"valve": {"underlap": "big"}}, "valve.underlap"),
    ({"valve": {"no_such": 1}}, "valve.no_such"),
    ({"nonsense": {}}, "nonsense"),
    ({"controller": {"q_time_constant_s": 0.0}}, "controller.q_time_constant_s"),
    ({"dac": {"bits": 12.5}}, "dac.bits"),
    ({"n_axes": 7}, "n_axes"),
    ({"n_axes": 1}, "n_axes"),
    ({"n_axes": 2.0}, "n_axes"),  # a whole-number float is not an integer
    ({"sensors": {"seed": 2014.0}}, "sensors.seed"),
    ({"cylinder": 3}, "cylinder"),
    # a rule across sections keeps its section in the key
    ({"dac": {"max_voltage_v": 4.0}}, "valve.neutral_voltage_v"),
])
def test_bad_values_are_refused_with_key(bad, key):
    with pytest.raises(ParameterError) as exc:
        from_dict(DeviceConfig, bad)
    msg = str(exc.value)
    assert msg.startswith(key)
    assert "\n" not in msg


def test_cross_field_rule():
    with pytest.raises(ParameterError, match="integer multiple"):
        ControllerParams(control_period_s=5e-3, plant_step_s=3e-4)
    with pytest.raises(ParameterError, match="stribeck"):
        MechanicsParams(coulomb_friction_n=0.5, stribeck_friction_n=0.2)


def test_toml_round_trip(tmp_path):
    cfg = preset()
    cfg2 = cfg.replace(controller=cfg.controller.replace(q_time_constant_s=0.007),
                       mechanics=cfg.mechanics.replace(moving_mass_kg=0.2))
    p = tmp_path / "c.toml"
    save_config(cfg2, p)
    assert load_config(p) == cfg2
    assert load_config(p) != cfg
    assert "q_time_constant_s = 0.007" in dumps_config(cfg2)


def test_partial_file_takes_defaults_and_bad_toml(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[controller]\nq_time_constant_s = 0.005\n")
    cfg = load_config(p)
    assert cfg.controller.q_time_constant_s == 0.005
    assert cfg.cylinder == preset().cylinder
    p.write_text("[controller\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_config(p)
    with pytest.raises(ParameterError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    p.write_bytes(b"\xff\xfe[mechanics]")
    with pytest.raises(ParameterError, match="not a UTF-8 text file"):
        load_config(p)


def test_derived_areas():
    c = preset().cylinder
    assert c.head_area_m2 == pytest.approx(67.9e-6, rel=1e-3)
    assert c.annulus_area_m2 == pytest.approx(60.9e-6, rel=1e-3)


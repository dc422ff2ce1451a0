"""Property tests of the parameter validation (hypothesis).

Every field with a rule accepts a value inside its range and refuses one
outside it, or a non-finite one, with a ParameterError naming the field; a
valid configuration survives the TOML round trip unchanged.
"""

import dataclasses
import math
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpsim.params import ParameterError, preset
from palpsim.params._base import Params
from palpsim.params.io import dumps_config, from_dict


def _ruled_fields():
    cfg = preset()
    out = []
    for sec in dataclasses.fields(cfg):
        sub = getattr(cfg, sec.name)
        if not isinstance(sub, Params):
            continue
        for f in dataclasses.fields(sub):
            rule = f.metadata.get("rule")
            if rule and not rule.get("integer"):
                out.append((sec.name, f.name, rule))
    return out


RULED = _ruled_fields()


def _with(cfg, section, name, value):
    sub = getattr(cfg, section)
    return cfg.replace(**{section: dataclasses.replace(sub, **{name: value})})


@pytest.mark.parametrize("section, name, rule", RULED, ids=[f"{s}.{n}" for s, n, _ in RULED])
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_a_value_outside_the_rule_is_refused_naming_the_field(section, name, rule, data):
    lo = rule.get("gt", rule.get("ge"))
    hi = rule.get("lt", rule.get("le"))
    cfg = preset()
    bad = []
    if lo is not None:
        # at the bound itself: refused by gt, accepted by ge
        bad.append(data.draw(st.floats(lo - 1e6 - abs(lo), lo, exclude_max="ge" in rule,
                                       allow_nan=False)))
    if hi is not None:
        bad.append(data.draw(st.floats(hi, hi + 1e6 + abs(hi), exclude_min="le" in rule,
                                       allow_nan=False)))
    bad.append(data.draw(st.sampled_from([math.nan, math.inf, -math.inf])))
    for v in bad:
        with pytest.raises(ParameterError, match=name):
            _with(cfg, section, name, v)


@pytest.mark.parametrize("section, name, rule", RULED, ids=[f"{s}.{n}" for s, n, _ in RULED])
def test_the_value_of_the_preset_is_inside_its_rule(section, name, rule):
    v = getattr(getattr(preset(), section), name)
    cfg = _with(preset(), section, name, v)  # re-validates
    assert getattr(getattr(cfg, section), name) == v


@settings(max_examples=40, deadline=None)
@given(scale=st.floats(0.5, 2.0), which=st.sampled_from(
    [("mechanics", "moving_mass_kg"), ("mechanics", "viscous_damping_n_s_per_m"),
     ("controller", "q_time_constant_s"), ("pneumatic", "supply_pressure_pa"),
     ("cylinder", "bore_m"), ("valve", "spool_natural_frequency_hz")]))
def test_toml_round_trip_is_exact(scale, which):
    section, name = which
    cfg = preset()
    try:
        cfg = _with(cfg, section, name, getattr(getattr(cfg, section), name) * scale)
    except ParameterError:
        return  # a cross-field rule refused it: not this test's subject
    back = from_dict(type(cfg), tomllib.loads(dumps_config(cfg)))
    assert back == cfg


def test_a_huge_value_is_not_echoed_whole():
    from palpsim.params.sets import DeviceConfig

    with pytest.raises(ParameterError) as exc:
        from_dict(DeviceConfig, {"mechanics": {"moving_mass_kg": "x" * 5_000_000}})
    assert len(str(exc.value)) < 200 and "mechanics.moving_mass_kg" in str(exc.value)


def test_every_number_of_a_configuration_has_a_physical_range():
    """No field is open-ended: 1e308 in any of them is refused with its name, never an
    OverflowError somewhere in a command."""
    cfg = preset()
    for sec in dataclasses.fields(cfg):
        sub = getattr(cfg, sec.name)
        if not isinstance(sub, Params):
            continue
        for f in dataclasses.fields(sub):
            if "choices" in f.metadata:  # a string of a fixed set: a number is refused
                with pytest.raises(ParameterError, match=f.name):
                    _with(cfg, sec.name, f.name, 1e308)
                continue
            rule = f.metadata.get("rule") or {}
            assert ("le" in rule or "lt" in rule) and ("ge" in rule or "gt" in rule), \
                f"{sec.name}.{f.name} has no range"
            with pytest.raises(ParameterError, match=f.name):
                _with(cfg, sec.name, f.name, 1e308)

"""The targets file: what the paper reports, what is free, what is assumed.

A targets file (TOML, ``targets/<preset>.toml``) has ``[[fit]]`` and
``[[predict]]`` tables (one result of the paper each, with its source, value,
definition and tolerance), ``[[free]]`` tables (the parameters the fit may move,
each a design choice or an assumed value, with a range and its reason) and
``[[assumed]]`` tables (the assumed values the Monte Carlo draws). Unknown keys,
parameter paths that do not exist and empty ranges are refused.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..params import DeviceConfig, ParameterError
from ..params.io import read_toml
from ..params.schema import check_keys

CHECKS = ("at_most", "below", "within_rel", "equals", "decreasing_with_tq", "within_abs")
KINDS = ("design", "assumed")
DEFAULT_TARGETS = Path(__file__).parent / "takaiwa2014.toml"


@dataclass(frozen=True)
class Target:
    """One reported result of the paper."""

    id: str
    group: str  # "fit" or "predict"
    experiment: str
    metric: str
    source: str
    definition: str
    value: Any = None
    tolerance: float | None = None
    unit: str = ""
    setting: str | None = None
    axes: tuple[str, ...] = ("x",)
    check: str = "within_abs"
    paper_number: bool = True  # False: the paper makes the claim without a number


@dataclass(frozen=True)
class FreeParam:
    key: str
    low: float
    high: float
    kind: str
    reason: str


@dataclass(frozen=True)
class AssumedParam:
    key: str
    low: float
    high: float
    reason: str


@dataclass(frozen=True)
class DerivedParam:
    key: str
    rule: str
    reason: str


def _high_frequency_match(cfg: DeviceConfig) -> float:
    """Kpn = Tpn Kp/Tp of the plant linearised at the valve null (N/V)."""
    from ..plant.linearize import linearize

    return cfg.controller.nominal_time_constant_s * linearize(cfg).gain_rate_n_per_s_v


def _device_mass(cfg: DeviceConfig) -> float:
    """m_hat = the device's moving mass m (kg): the paper's fd = fr + m a + b v."""
    return cfg.mechanics.moving_mass_kg


def _device_damping(cfg: DeviceConfig) -> float:
    """b_hat = the device's viscous damping b (N s/m): the paper's fd = fr + m a + b v."""
    return cfg.mechanics.viscous_damping_n_s_per_m


RULES = {"high_frequency_match": _high_frequency_match, "device_mass": _device_mass,
         "device_damping": _device_damping}


@dataclass(frozen=True)
class Targets:
    preset: str
    seed: int
    fit: tuple[Target, ...]
    predict: tuple[Target, ...]
    free: tuple[FreeParam, ...]
    assumed: tuple[AssumedParam, ...]
    derived: tuple[DerivedParam, ...] = ()
    path: str = ""

    def stability_bracket_n_per_mm(self) -> tuple[float, float, str]:
        """(largest K the paper renders stably, smallest K it finds unstable, their
        sources), in N/mm, from the ``stiffness`` / ``stable`` targets."""
        rows = [(float(x.setting.split("=")[1].split()[0]), bool(x.value), x.source)
                for x in (*self.fit, *self.predict)
                if x.experiment == "stiffness" and x.metric == "stable" and x.setting]
        stable = [(k, s) for k, ok, s in rows if ok]
        unstable = [(k, s) for k, ok, s in rows if not ok]
        if not stable or not unstable:
            raise ParameterError("targets: no stable and unstable stiffness targets to "
                                 "bracket the limit")
        (lo, s_lo), (hi, s_hi) = max(stable), min(unstable)
        return lo, hi, f"{s_lo}; {s_hi}"

    def configure(self, base: DeviceConfig, values: dict[str, float]) -> DeviceConfig:
        """``base`` with the free ``values`` set, then the derived values by their rules."""
        return self.derive(apply_values(base, values))

    def derive(self, cfg: DeviceConfig) -> DeviceConfig:
        """``cfg`` with the derived values set by their rules."""
        if self.derived:
            cfg = apply_values(cfg, {d.key: RULES[d.rule](cfg) for d in self.derived})
        return cfg


def get_value(cfg: DeviceConfig, key: str) -> float:
    """The value at ``section.field`` of a configuration."""
    section, _, name = key.partition(".")
    part = getattr(cfg, section, None) if section in _fields(type(cfg)) else None
    if part is None or not dataclasses.is_dataclass(part) or name not in _fields(type(part)):
        raise ParameterError(f"{key}: no such configuration parameter")
    return getattr(part, name)


def apply_values(cfg: DeviceConfig, values: dict[str, float]) -> DeviceConfig:
    """``cfg`` with ``{"section.field": value}`` replaced (validated like any configuration)."""
    by_section: dict[str, dict[str, float]] = {}
    for key, v in values.items():
        get_value(cfg, key)
        section, _, name = key.partition(".")
        by_section.setdefault(section, {})[name] = float(v)
    changes = {s: getattr(cfg, s).replace(**d) for s, d in by_section.items()}
    return cfg.replace(**changes)


def _fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def _make(cls, table: dict, where: str, **extra):
    check_keys(table, _fields(cls) - set(extra), where)
    try:
        return cls(**table, **extra)
    except TypeError as e:
        raise ParameterError(f"{where}: {e}") from None


def _ranged(cls, doc: dict, table: str, base: DeviceConfig) -> list:
    """The ``[[table]]`` entries as ``cls``: an existing parameter key and low < high."""
    out = []
    for i, entry in enumerate(doc.get(table, [])):
        p = _make(cls, entry, f"targets.{table}[{i}]")
        get_value(base, p.key)
        if not p.low < p.high:
            raise ParameterError(f"targets.{table}[{i}]: low must be < high")
        out.append(p)
    return out


def parse_targets(doc: dict, path: str = "") -> Targets:
    """Validate a parsed targets document (see the module docstring)."""
    from ..params import preset as load_preset

    check_keys(doc, ("preset", "seed", "fit", "predict", "free", "assumed", "derived"),
               "targets")
    base = load_preset(doc.get("preset", "takaiwa2014"))
    groups = {}
    for g in ("fit", "predict"):
        out = []
        for i, t in enumerate(doc.get(g, [])):
            t = dict(t)
            if "axes" in t:
                t["axes"] = tuple(t["axes"])
            tgt = _make(Target, t, f"targets.{g}[{i}]", group=g)
            if tgt.check not in CHECKS:
                raise ParameterError(f"targets.{g}[{i}].check: {tgt.check!r} is not one of "
                                     f"{', '.join(CHECKS)}")
            if tgt.check in ("within_rel", "within_abs") and not (
                    tgt.tolerance is not None and tgt.tolerance > 0):
                raise ParameterError(f"targets.{g}[{i}].tolerance: must be > 0 for "
                                     f"check {tgt.check!r}")
            out.append(tgt)
        groups[g] = tuple(out)
    if not groups["fit"]:
        raise ParameterError("targets: no [[fit]] targets")
    free = _ranged(FreeParam, doc, "free", base)
    for i, p in enumerate(free):
        if p.kind not in KINDS:
            raise ParameterError(f"targets.free[{i}].kind: must be one of {KINDS}")
    assumed = _ranged(AssumedParam, doc, "assumed", base)
    derived = []
    for i, d in enumerate(doc.get("derived", [])):
        p = _make(DerivedParam, d, f"targets.derived[{i}]")
        get_value(base, p.key)
        if p.rule not in RULES:
            raise ParameterError(f"targets.derived[{i}].rule: {p.rule!r} is not one of "
                                 f"{', '.join(RULES)}")
        derived.append(p)
    if not free:
        raise ParameterError("targets: no [[free]] parameters")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"targets.seed: must be an integer >= 0, got {seed!r}")
    return Targets(doc.get("preset", "takaiwa2014"), seed, groups["fit"], groups["predict"],
                   tuple(free), tuple(assumed), tuple(derived), path)


@functools.lru_cache(maxsize=1)
def shipped_targets() -> Targets:
    """The shipped targets file (parsed once)."""
    return load_targets()


def paper_target(experiment: str, metric: str, setting: str | None = None) -> Target | None:
    """The shipped target for an experiment's metric (at a setting), or None: the paper
    reports nothing about it. The one place the experiments' row verdicts come from."""
    t = shipped_targets()
    for x in t.fit + t.predict:
        if x.experiment == experiment and x.metric == metric and (
                x.setting is None or x.setting == setting):
            return x
    return None


def load_targets(path: str | Path | None = None) -> Targets:
    """Read a targets file (default: the shipped ``takaiwa2014.toml``)."""
    p = DEFAULT_TARGETS if path is None else Path(path)
    return parse_targets(read_toml(p, "targets file"), str(p))

"""A study's spec (``palpsim sweep SPEC.toml``): what varies, how it is sampled, what runs.

::

    [sweep]
    base = "takaiwa2014"        # a preset, or a configuration TOML (relative to the spec)
    evaluation = "force_step"   # an experiment with a batch form, or "stiffness_limit"
    quick = true                # the experiment's quick scenario (default false)
    metrics = ["time_to_63_s"]  # what to keep (default: every metric it reports)
    sampling = "grid"           # grid | list | random | qmc | sobol | morris
    n = 256                     # random, qmc: samples; sobol: base N; morris: trajectories
    seed = 1                    # of the sampling (the noise seed is the configuration's)
    chunk_size = 50             # variants per chunk: one batch-kernel call each
    derive = false              # the calibration's derived values follow each variant

    [[parameter]]
    key = "mechanics.moving_mass_kg"
    low = 0.10                  # grid: with steps; random, qmc, sobol, morris: the range
    high = 0.20
    steps = 5                   # grid only (or values = [...])

    [[parameter]]               # list sampling: every parameter lists its values,
    key = "controller.q_filter_time_constant_s"   # all lists the same length
    values = [0.005, 0.007, 0.010]

Every table's keys are checked; each parameter must be a configuration key, and its
range ends and listed values are applied to the base configuration, so an out-of-range
value is refused with the configuration's own message before anything runs.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..params import DeviceConfig, ParameterError, load_config, preset
from ..params.schema import check_keys
from ..targets import apply_values, get_value

SAMPLINGS = ("grid", "list", "random", "qmc", "sobol", "morris")
"""``sobol`` and ``morris`` are SALib's designs (Saltelli / Morris trajectories): their
samples feed the sensitivity indices of the report. ``qmc`` is a scrambled Sobol'
sequence (SciPy) without indices; ``random`` is uniform."""
LIMIT_EVALUATION = "stiffness_limit"
SWEEP_KEYS = ("base", "evaluation", "quick", "metrics", "sampling", "n", "seed", "chunk_size",
              "derive", "stiffness_grid_n_per_m", "refine", "title")
PARAM_KEYS = ("key", "low", "high", "steps", "values")
MAX_VARIANTS = 10_000_000
LIMIT_METRICS = ("limit_n_per_m", "stable", "measured_stiffness_n_per_mm")


@dataclass(frozen=True)
class Parameter:
    key: str
    low: float | None = None
    high: float | None = None
    steps: int | None = None
    values: tuple[float, ...] | None = None


@dataclass(frozen=True)
class SweepSpec:
    base: DeviceConfig
    base_name: str
    evaluation: str
    parameters: tuple[Parameter, ...]
    sampling: str = "grid"
    quick: bool = False
    metrics: tuple[str, ...] | None = None
    n: int | None = None
    seed: int = 0
    chunk_size: int = 50
    derive: bool = False
    stiffness_grid_n_per_m: tuple[float, ...] | None = None
    refine: int | None = None
    title: str = ""
    text: str = field(default="", repr=False)
    spec_dir: str = "."

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.parameters)

    @property
    def base_toml(self) -> str:
        from ..params import dumps_config

        return dumps_config(self.base)

    @property
    def digest(self) -> str:
        """What a stored result was made from: the spec's text, the base configuration
        it names (a configuration file edited since is another study) and the palpsim
        version. A resumed study must match it."""
        from .. import __version__

        h = hashlib.sha256()
        for part in (self.text, self.base_toml, __version__):
            h.update(part.encode())
            h.update(b"\0")
        return h.hexdigest()[:16]

    def problem(self) -> dict:
        """SALib's problem dictionary of the varied parameters."""
        return {"num_vars": len(self.parameters), "names": list(self.keys),
                "bounds": [[p.low, p.high] for p in self.parameters]}

    def samples(self) -> np.ndarray:
        """The variants' values, (n_variants, n_parameters), in a fixed order."""
        return _samples(self)


def _num(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ParameterError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def _int(v: Any, where: str, lo: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ParameterError(f"{where}: expected an integer >= {lo}, got {v!r}")
    return v


def _parameter(d: Any, i: int, base: DeviceConfig, sampling: str) -> Parameter:
    where = f"parameter[{i}]"
    check_keys(d, PARAM_KEYS, where, required=("key",))
    key = d["key"]
    if not isinstance(key, str):
        raise ParameterError(f"{where}.key: expected a string, got {key!r}")
    current = get_value(base, key)  # an existing configuration key
    if isinstance(current, bool) or not isinstance(current, float):
        raise ParameterError(f"{where}.key: {key} is not a real-valued parameter (a study "
                             f"varies real values; it holds {current!r})")
    values = d.get("values")
    if values is not None:
        if not isinstance(values, list) or not values:
            raise ParameterError(f"{where}.values: expected a non-empty list of numbers")
        values = tuple(_num(v, f"{where}.values") for v in values)
        if len(set(values)) != len(values):
            raise ParameterError(f"{where}.values: a value is listed twice")
    low = _num(d["low"], f"{where}.low") if "low" in d else None
    high = _num(d["high"], f"{where}.high") if "high" in d else None
    steps = _int(d["steps"], f"{where}.steps", 2) if "steps" in d else None
    p = Parameter(key, low, high, steps, values)
    _check_form(p, where, sampling)
    for v in (p.values or ()) + tuple(x for x in (p.low, p.high) if x is not None):
        try:  # the configuration's own validation: out-of-range values fail here
            apply_values(base, {key: v})
        except (ParameterError, TypeError, ValueError) as exc:
            raise ParameterError(f"{where} ({key} = {v:g}): {exc}") from None
    return p


def _check_form(p: Parameter, where: str, sampling: str) -> None:
    ranged = p.low is not None or p.high is not None
    if sampling == "list" or (sampling == "grid" and p.values is not None):
        if p.values is None or ranged or p.steps is not None:
            raise ParameterError(f"{where}: {sampling} sampling takes 'values' here "
                                 "(without low, high, steps)")
        return
    if p.low is None or p.high is None or p.values is not None:
        raise ParameterError(f"{where}: {sampling} sampling needs 'low' and 'high'"
                             + (" (and 'steps'), or 'values'" if sampling == "grid" else ""))
    if not p.low < p.high:
        raise ParameterError(f"{where}: low must be < high")
    if sampling == "grid" and p.steps is None:
        raise ParameterError(f"{where}: grid sampling needs 'steps' with low and high")
    if sampling != "grid" and p.steps is not None:
        raise ParameterError(f"{where}.steps: only grid sampling takes steps")


def _base(value: Any, spec_dir: Path) -> tuple[DeviceConfig, str]:
    if not isinstance(value, str):
        raise ParameterError(f"sweep.base: expected a preset name or a TOML path, got {value!r}")
    if value.endswith(".toml"):
        path = (spec_dir / value).resolve()
        if not path.is_file():
            raise ParameterError(f"sweep.base: no configuration file {path}")
        return load_config(path), str(path)
    return preset(value), value


def parse_spec(text: str, spec_dir: str | Path = ".") -> SweepSpec:
    """A validated :class:`SweepSpec` from a spec's TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"spec: not valid TOML ({exc})") from None
    check_keys(doc, ("sweep", "parameter"), "", required=("sweep", "parameter"))
    s = doc["sweep"]
    check_keys(s, SWEEP_KEYS, "sweep", required=("base", "evaluation"))
    base, base_name = _base(s["base"], Path(spec_dir))
    sampling = s.get("sampling", "grid")
    if sampling not in SAMPLINGS:
        raise ParameterError(f"sweep.sampling: {sampling!r} is not one of {', '.join(SAMPLINGS)}")
    params = doc["parameter"]
    if not isinstance(params, list) or not params:
        raise ParameterError("parameter: expected at least one [[parameter]] table")
    parameters = tuple(_parameter(d, i, base, sampling) for i, d in enumerate(params))
    keys = [p.key for p in parameters]
    if len(set(keys)) != len(keys):
        raise ParameterError("parameter: a key is varied twice")
    evaluation = s["evaluation"]
    metrics = s.get("metrics")
    if metrics is not None and (not isinstance(metrics, list) or not metrics
                                or not all(isinstance(m, str) for m in metrics)):
        raise ParameterError("sweep.metrics: expected a non-empty list of metric names")
    spec = SweepSpec(
        base=base, base_name=base_name, evaluation=_evaluation_name(evaluation),
        parameters=parameters, sampling=sampling, quick=_bool(s.get("quick", False), "quick"),
        metrics=tuple(metrics) if metrics else None,
        n=_int(s["n"], "sweep.n") if "n" in s else None,
        seed=_int(s.get("seed", 0), "sweep.seed", 0),
        chunk_size=_int(s.get("chunk_size", 50), "sweep.chunk_size"),
        derive=_bool(s.get("derive", False), "derive"),
        stiffness_grid_n_per_m=_grid(s.get("stiffness_grid_n_per_m")),
        refine=_int(s["refine"], "sweep.refine", 0) if "refine" in s else None,
        title=_title(s.get("title", "")), text=text, spec_dir=str(Path(spec_dir).resolve()))
    _check_counts(spec)
    return spec


def load_spec(path: str | Path) -> SweepSpec:
    from ..params.io import read_toml

    p = Path(path)
    if not p.exists():
        raise ParameterError(f"spec: no such file {p}")
    read_toml(p, "sweep spec")  # a regular, small, UTF-8 TOML file, or one line
    return parse_spec(p.read_text(encoding="utf-8"), p.parent)


def _title(v: Any) -> str:
    if not isinstance(v, str):
        raise ParameterError(f"sweep.title: expected a string, got {v!r}")
    return v


def _bool(v: Any, name: str) -> bool:
    if not isinstance(v, bool):
        raise ParameterError(f"sweep.{name}: expected true or false, got {v!r}")
    return v


def _grid(v: Any) -> tuple[float, ...] | None:
    if v is None:
        return None
    if not isinstance(v, list) or not v:
        raise ParameterError("sweep.stiffness_grid_n_per_m: expected a list of stiffnesses")
    g = tuple(_num(k, "sweep.stiffness_grid_n_per_m") for k in v)
    if any(k <= 0 for k in g) or list(g) != sorted(set(g)):
        raise ParameterError("sweep.stiffness_grid_n_per_m: expected increasing values > 0")
    return g


def _evaluation_name(name: Any) -> str:
    from .evaluate import ExperimentEvaluation

    if name == LIMIT_EVALUATION:
        return name
    if not isinstance(name, str):
        raise ParameterError(f"sweep.evaluation: expected a name, got {name!r}")
    try:
        ExperimentEvaluation(name)
    except ParameterError as exc:
        raise ParameterError(f"sweep.evaluation: {exc}") from None
    return name


def _check_counts(spec: SweepSpec) -> None:
    needs_n = spec.sampling in ("random", "qmc", "sobol", "morris")
    if needs_n and spec.n is None:
        raise ParameterError(f"sweep.n: {spec.sampling} sampling needs the number of samples")
    if not needs_n and spec.n is not None:
        raise ParameterError(f"sweep.n: {spec.sampling} sampling takes no n")
    if spec.sampling == "list":
        lengths = {len(p.values) for p in spec.parameters}
        if len(lengths) != 1:
            raise ParameterError("parameter: list sampling needs lists of one length")
    if spec.sampling in ("sobol", "morris") and len(spec.parameters) < 2:
        raise ParameterError(f"sweep.sampling: {spec.sampling} indices need >= 2 parameters")
    if spec.evaluation != LIMIT_EVALUATION and (spec.stiffness_grid_n_per_m is not None
                                                 or spec.refine is not None):
        raise ParameterError("sweep.stiffness_grid_n_per_m, sweep.refine: only for the "
                             "stiffness_limit evaluation")
    if spec.evaluation == LIMIT_EVALUATION and spec.quick:
        raise ParameterError("sweep.quick: the stiffness_limit evaluation has no quick form")
    if spec.evaluation == LIMIT_EVALUATION and spec.metrics:
        bad = [m for m in spec.metrics if m not in LIMIT_METRICS]
        if bad:
            raise ParameterError(f"sweep.metrics: {bad[0]!r} is not one of "
                                 f"{', '.join(LIMIT_METRICS)}")
    n = n_variants(spec)
    if n > MAX_VARIANTS:
        raise ParameterError(f"spec: {n} variants, more than {MAX_VARIANTS}")


def n_variants(spec: SweepSpec) -> int:
    d = len(spec.parameters)
    if spec.sampling == "grid":
        return math.prod(len(p.values) if p.values else p.steps for p in spec.parameters)
    if spec.sampling == "list":
        return len(spec.parameters[0].values)
    if spec.sampling == "sobol":
        return spec.n * (2 * d + 2)
    if spec.sampling == "morris":
        return spec.n * (d + 1)
    return spec.n


def _samples(spec: SweepSpec) -> np.ndarray:
    d = len(spec.parameters)
    lo = np.array([p.low if p.low is not None else 0.0 for p in spec.parameters])
    hi = np.array([p.high if p.high is not None else 0.0 for p in spec.parameters])
    if spec.sampling == "grid":
        axes = [p.values if p.values else np.linspace(p.low, p.high, p.steps)
                for p in spec.parameters]
        return np.array(list(itertools.product(*axes)), float).reshape(-1, d)
    if spec.sampling == "list":
        return np.array([p.values for p in spec.parameters], float).T
    if spec.sampling == "random":
        return lo + np.random.default_rng(spec.seed).random((spec.n, d)) * (hi - lo)
    if spec.sampling == "qmc":
        from scipy.stats import qmc

        return lo + qmc.Sobol(d, scramble=True, seed=spec.seed).random(spec.n) * (hi - lo)
    if spec.sampling == "sobol":
        from SALib.sample import sobol

        return sobol.sample(spec.problem(), spec.n, calc_second_order=True, seed=spec.seed)
    from SALib.sample import morris

    return morris.sample(spec.problem(), spec.n, seed=spec.seed)

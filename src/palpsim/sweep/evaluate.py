"""What one chunk of a study computes: variants built from values, one batch-kernel call.

A study (``palpsim sweep``, the calibration's search and Monte Carlo, the Z-width map)
is a :class:`VariantSpace` (a base configuration, the varied keys, optionally the
calibration's derived values) and an evaluation:

* :class:`ExperimentEvaluation`: one of the paper's experiments
  (:mod:`palpsim.experiments.registry`) on every variant of the chunk, in one
  ``run_batch`` call; its metric rows per variant as :class:`Row`.
* :class:`LimitEvaluation`: the stiffness-limit search
  (:func:`palpsim.experiments.limit.simulated_stiffness_limits`) on the chunk.

Both are plain frozen dataclasses, so a chunk pickles small (the values of its variants
and the evaluation's settings; the space is sent once per worker). The noise seed of the
variant at global index ``g`` is ``seed + g`` whatever the chunking, as in one batch of
all variants (:func:`palpsim.simulate.run.simulate_batch`) -- for the experiments. The
limit search refines each chunk's brackets in sub-batches, so its noise depends on the
chunk size, which is part of a study's spec.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..params import DeviceConfig, ParameterError
from ..targets import Targets, apply_values


class Row(NamedTuple):
    """One metric row of one variant, without the report's notes (what a chunk sends)."""

    experiment: str
    setting: str
    axis: str
    metric: str
    value: Any
    verdict: str


@dataclass(frozen=True)
class VariantSpace:
    """Variants ``base`` with ``keys`` set to one row of values each; with ``targets``
    the derived values follow each variant as ``palpsim calibrate`` sets them."""

    base: DeviceConfig
    keys: tuple[str, ...]
    targets: Targets | None = None

    def configs(self, values: np.ndarray) -> list[DeviceConfig]:
        values = np.asarray(values, float).reshape(len(values), len(self.keys))
        out = []
        for row in values:
            c = apply_values(self.base, dict(zip(self.keys, row))) if self.keys else self.base
            out.append(self.targets.derive(c) if self.targets is not None else c)
        return out

    @property
    def seed(self) -> int:
        return int(self.base.sensors.seed)


@dataclass(frozen=True)
class ConfigSpace:
    """Variants given as whole configurations (the value of variant ``g`` is its index):
    for callers that build their variants otherwise (the calibration's population, the
    rendering methods of the Z-width map)."""

    cfgs: tuple[DeviceConfig, ...]
    keys: tuple[str, ...] = ("variant",)

    def configs(self, values: np.ndarray) -> list[DeviceConfig]:
        return [self.cfgs[int(i)] for i in np.asarray(values).ravel()]

    @property
    def seed(self) -> int:
        return int(self.cfgs[0].sensors.seed)

    def indices(self) -> np.ndarray:
        return np.arange(len(self.cfgs), dtype=float)[:, None]


def _with_seed(scenario, seed: int):
    return dataclasses.replace(scenario, seed=seed)


@dataclass(frozen=True)
class ExperimentEvaluation:
    """One paper experiment (``name`` in the registry), full or quick scenario."""

    name: str
    quick: bool = False

    def __post_init__(self) -> None:
        from ..experiments import registry

        e = registry.get(self.name)
        if e.run_batch is None:
            batch = [n for n, x in registry.EXPERIMENTS.items() if x.run_batch is not None]
            raise ParameterError(f"experiment {self.name!r} has no batch form; a study can "
                                 f"run {', '.join(batch)} or 'stiffness_limit'")

    def __call__(self, cfgs: Sequence[DeviceConfig], i0: int, seed: int) -> list:
        from ..experiments import registry

        e = registry.get(self.name)
        sc = (e.quick if self.quick else e.full)(None)
        base_seed = seed if sc.seed is None else sc.seed
        results = e.run_batch(_with_seed(sc, base_seed + i0), list(cfgs))
        return [[Row(r.experiment, r.setting, r.axis, r.metric, _plain(r.value), r.verdict)
                 for r in res.rows] for res in results]


@dataclass(frozen=True)
class LimitEvaluation:
    """The stiffness-limit search on each variant; per variant a dict with the limit
    (N/m), its bracket and the grid's verdicts and measured slopes."""

    grid_n_per_m: tuple[float, ...] | None = None
    n_refine: int | None = None

    def __call__(self, cfgs: Sequence[DeviceConfig], i0: int, seed: int) -> list:
        from ..experiments.limit import N_REFINE, simulated_stiffness_limits
        from ..experiments.stiffness import Scenario

        sc = Scenario()
        base_seed = seed if sc.seed is None else sc.seed
        lim = simulated_stiffness_limits(
            list(cfgs), _with_seed(sc, base_seed + i0), self.grid_n_per_m,
            N_REFINE if self.n_refine is None else self.n_refine)
        top = float(lim.grid_n_per_m[-1])
        # stable on the whole grid: the limit is above the grid (inf), and the largest
        # stiffness found stable is the grid's top (SimulatedLimits keeps 0 there)
        return [{"limit_n_per_m": float(lim.limit_n_per_m[j]),
                 "stable_n_per_m": top if np.isinf(lim.limit_n_per_m[j])
                 else float(lim.stable_n_per_m[j]),
                 "unstable_n_per_m": float(lim.unstable_n_per_m[j]),
                 "grid_n_per_m": lim.grid_n_per_m,
                 "grid_stable": lim.grid_stable[:, j].copy(),
                 "grid_slope_n_per_mm": lim.grid_slope_n_per_mm[:, j].copy()}
                for j in range(len(cfgs))]


def _plain(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, float, np.integer, np.floating)):
        return float(v)
    return v


def run_chunk(space: VariantSpace, evaluation, i0: int, values: np.ndarray) -> list:
    """The results of variants ``i0 .. i0 + len(values) - 1``: one list entry each."""
    cfgs = space.configs(values)
    return evaluation(cfgs, int(i0), space.seed)

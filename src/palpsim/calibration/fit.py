"""Fit the free parameters on the ``fit`` targets with the batch kernel.

Optimiser: SciPy's differential evolution (``scipy.optimize.differential_evolution``)
with ``vectorized=True``: every generation is one population of configurations,
evaluated by one batch-kernel call per experiment setting, so a generation costs
about as much as a few single runs. It is a global, derivative-free search (the
metrics come from time-domain simulations with noise and D/A quantisation, so
they are not smooth enough for a gradient method to start anywhere), it is
seeded and repeatable, and it is maintained in SciPy. Its result is then
characterised by the Jacobian of the tolerance-scaled residuals at the optimum
(central differences, again one batch): the covariance (J^T J)^-1 is the set of
parameter changes that move the targets by one tolerance, i.e. how well the
fit determines each parameter.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..params import DeviceConfig, ParameterError
from ..sweep import ConfigSpace, Engine, ExperimentEvaluation, run_all
from ..targets import Target, Targets, apply_values, get_value

FIT_EXPERIMENTS = ("force_step", "force_sine")


def _row_value(rows, target: Target, axis: str) -> float:
    for r in rows:
        if r.metric == target.metric and r.axis == axis and (
                target.setting is None or r.setting == target.setting):
            return float(r.value)
    raise ParameterError(f"target {target.id}: experiment {target.experiment} has no row "
                         f"{target.metric} at setting {target.setting!r}, axis {axis}")


def residual_labels(targets: Sequence[Target]) -> list[str]:
    return [f"{t.id}[{ax}]" for t in targets for ax in t.axes]


def evaluate(cfgs: Sequence[DeviceConfig], targets: Sequence[Target],
             engine: Engine | None = None) -> np.ndarray:
    """Metric values (n_cfg, n_residuals) of the fit targets, one batch per setting.

    The scenarios are the experiments' full scenarios, the same ones ``palpsim
    reproduce`` runs, so a fitted value is the value the report shows. The batches run
    on the study engine (:mod:`palpsim.sweep.engine`; inline, one chunk, by default).
    """
    exps = sorted({t.experiment for t in targets})
    for e in exps:
        if e not in FIT_EXPERIMENTS:
            raise ParameterError(f"fit target experiment {e!r}: only {FIT_EXPERIMENTS} can be "
                                 "fitted (they run without tissue in one batch)")
    space = ConfigSpace(tuple(cfgs))
    # one chunk per worker: each variant's numbers are those of one batch of all (its
    # noise seed follows its index), so a distributed fit finds the same values
    chunk = None if engine is None or engine.inline else \
        max(1, math.ceil(len(cfgs) / engine.n_workers()))
    rows = {e: run_all(space, ExperimentEvaluation(e), space.indices(), chunk, engine)
            for e in exps}
    out = np.empty((len(cfgs), sum(len(t.axes) for t in targets)))
    for j in range(len(cfgs)):
        col = 0
        for t in targets:
            for ax in t.axes:
                out[j, col] = _row_value(rows[t.experiment][j], t, ax)
                col += 1
    return out


def scaled_residuals(values: np.ndarray, targets: Sequence[Target]) -> np.ndarray:
    """(value - target) / tolerance per residual; NaN metrics count as 10 tolerances."""
    goal = np.array([float(t.value) for t in targets for _ in t.axes])
    tol = np.array([float(t.tolerance) for t in targets for _ in t.axes])
    r = (values - goal) / tol
    return np.where(np.isfinite(r), r, 10.0)


@dataclass
class FitResult:
    keys: list[str]
    values: dict[str, float]
    std: dict[str, float]
    identified: dict[str, bool]
    residual_labels: list[str]
    fitted_values: np.ndarray
    scaled_residuals: np.ndarray
    cost: float
    n_evaluations: int
    n_generations: int
    jacobian: np.ndarray = field(repr=False)
    visibility: list[dict] = field(default_factory=list)


def fit(base: DeviceConfig, targets: Targets, seed: int | None = None, popsize: int = 8,
        maxiter: int = 20, progress: Callable[[float], None] | None = None,
        engine: Engine | None = None) -> FitResult:
    """Differential evolution over ``targets.free`` on ``targets.fit`` (see the module doc)."""
    from scipy.optimize import differential_evolution

    free = targets.free
    keys = [p.key for p in free]
    lo = np.array([p.low for p in free])
    hi = np.array([p.high for p in free])
    fit_t = targets.fit
    n_eval = [0]

    def configs(xs: np.ndarray) -> list[DeviceConfig]:
        return [targets.configure(base, dict(zip(keys, x))) for x in xs]

    def cost(xt: np.ndarray) -> np.ndarray:
        xs = np.atleast_2d(xt.T) if xt.ndim == 2 else xt[None, :]
        vals = evaluate(configs(xs), fit_t, engine)
        n_eval[0] += len(xs)
        r = scaled_residuals(vals, fit_t)
        return np.sum(r * r, axis=1)

    gen = [0]

    def cb(*_a, **_k):
        gen[0] += 1
        if progress is not None:
            progress(min(1.0, gen[0] / maxiter))
        return False

    res = differential_evolution(cost, list(zip(lo, hi)), seed=targets.seed if seed is None
                                 else seed, popsize=popsize, maxiter=maxiter, tol=1e-3,
                                 polish=False, vectorized=True, updating="deferred",
                                 init="sobol", callback=cb)
    x = np.asarray(res.x)
    # Jacobian by central differences, one batch: 2 n_par configurations
    h = 0.01 * (hi - lo)
    pts = [x] + [x + s * h[i] * np.eye(len(x))[i] for i in range(len(x)) for s in (1, -1)]
    pts = [np.clip(p, lo, hi) for p in pts]
    vals = evaluate(configs(np.array(pts)), fit_t, engine)
    n_eval[0] += len(pts)
    r0 = scaled_residuals(vals[:1], fit_t)[0]
    jac = np.empty((len(r0), len(x)))
    for i in range(len(x)):
        rp = scaled_residuals(vals[1 + 2 * i:2 + 2 * i], fit_t)[0]
        rm = scaled_residuals(vals[2 + 2 * i:3 + 2 * i], fit_t)[0]
        jac[:, i] = (rp - rm) / (pts[1 + 2 * i][i] - pts[2 + 2 * i][i])
    std = parameter_std(jac)
    keys_std = {k: float(s) for k, s in zip(keys, std)}
    ident = {k: bool(np.isfinite(keys_std[k]) and keys_std[k] < 0.25 * (p.high - p.low))
             for k, p in zip(keys, free)}
    return FitResult(keys, {k: float(v) for k, v in zip(keys, x)}, keys_std, ident,
                     residual_labels(fit_t), vals[0], r0, float(np.sum(r0 * r0)), n_eval[0],
                     gen[0], jac)


def parameter_std(jac: np.ndarray) -> np.ndarray:
    """1-sigma of each parameter from the tolerance-scaled Jacobian: sqrt(diag((J^T J)^-1)),
    inf for a direction the targets do not see (singular J^T J)."""
    jtj = jac.T @ jac
    w, v = np.linalg.eigh(jtj)  # columns of v are the eigenvectors
    if w.max() <= 0:
        return np.full(jac.shape[1], math.inf)
    tiny = w <= 1e-10 * w.max()
    out = np.empty(jac.shape[1])
    for i in range(jac.shape[1]):
        if np.any(v[i, tiny] ** 2 > 1e-12):
            out[i] = math.inf  # the parameter has a part the targets cannot see
        else:
            out[i] = math.sqrt(float(np.sum(v[i, ~tiny] ** 2 / w[~tiny])))
    return out


def visibility(base: DeviceConfig, targets: Targets, entries: Sequence[tuple[str, float, float]]
               ) -> list[dict]:
    """How far the fit targets move when a parameter goes from ``low`` to ``high``.

    One batch of 2 configurations per entry. ``max_shift_tolerances`` is the largest
    change of any fit target in units of its tolerance: below 1, the fit targets
    cannot see the parameter (it is not identified by them).
    """
    cfgs = []
    for key, low, high in entries:
        cfgs += [apply_values(base, {key: low}), apply_values(base, {key: high})]
    vals = evaluate(cfgs, targets.fit)
    tol = np.array([float(t.tolerance) for t in targets.fit for _ in t.axes])
    out = []
    for i, (key, low, high) in enumerate(entries):
        shift = np.abs(vals[2 * i + 1] - vals[2 * i]) / tol
        shift = np.where(np.isfinite(shift), shift, np.inf)
        out.append({"key": key, "low": low, "high": high, "value": get_value(base, key),
                    "max_shift_tolerances": float(np.max(shift)),
                    "identified_by_fit": bool(np.max(shift) >= 1.0)})
    return out

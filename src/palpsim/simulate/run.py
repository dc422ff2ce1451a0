"""Run closed-loop simulations: one configuration, or a batch of variants.

This is the layer between a scenario (configuration, operator behaviour,
tissue, reference) and the compiled kernel: it folds the parameters, builds
the input and noise arrays, settles the device, and returns a
:class:`~palpsim.recording.Recording`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import numpy as np

from .. import __version__
from ..control.dob import controller_consts
from ..layout import (
    IN_FREF,
    IN_VOLT,
    N_CONTROL_STATE,
    N_INPUT,
    N_NOISE,
    N_REC,
    N_STATE,
    PC_A1,
    PC_F_OFF,
    REC_CHANNELS,
    X_FINGER_POS,
    X_P1,
    X_POS,
    X_SPOOL,
)
from ..params import DeviceConfig, ParameterError, dumps_config
from ..plant.hifi import axis_plant_consts, null_spool_positions, plant_consts
from ..plant.sensors import noise_block, sensor_consts
from ..recording import Recording
from .kernel import run_closed_loop, scratch

SETTLE_S = 0.5
"""Settling time (s) before every experiment run: the device starts at rest."""

ForceRef = Callable[[np.ndarray], np.ndarray] | np.ndarray | None


def _packed_tissue(tissue):
    if tissue is None:
        from ..tissue.kernel import empty_tables

        return empty_tables()
    return tissue.pack()


def initial_state(cfg: DeviceConfig, position_m: np.ndarray, force_n: float = 0.0) -> np.ndarray:
    """Plant state (n_axes, N_STATE) at rest, valve in flow balance at ``force_n``."""
    return _initial_states(plant_consts(cfg)[:, None], cfg.n_axes, position_m, force_n)[:, :, 0]


def _initial_states(pc: np.ndarray, n_axes: int, position_m: np.ndarray,
                    force_n: float = 0.0) -> np.ndarray:
    """Plant states (n_axes, N_STATE, n_var) at rest for the variants (columns) of
    ``pc``: head pressure making ``force_n``, valve in flow balance there."""
    xs = np.zeros((n_axes, N_STATE, pc.shape[1]))
    xs[:, X_POS] = np.asarray(position_m, dtype=float).reshape(-1, 1) * np.ones(pc.shape[1])
    xs[:, X_FINGER_POS] = xs[:, X_POS]  # the silicone (if any) starts relaxed
    for ax, pa in enumerate(axis_plant_consts(pc, n_axes)):  # z holds its own weight
        p1 = (force_n + pa[PC_F_OFF]) / pa[PC_A1]
        xs[ax, X_P1] = p1
        xs[ax, X_SPOOL] = null_spool_positions(pa, p1)
    return xs


def _reference_array(ref: ForceRef, t: np.ndarray, n_axes: int) -> np.ndarray:
    if ref is None:
        return np.zeros((len(t), n_axes))
    a = np.asarray(ref(t) if callable(ref) else ref, dtype=float)
    if a.ndim == 1:
        a = a[:, None] * np.ones(n_axes)
    if a.shape != (len(t), n_axes):
        raise ParameterError(
            f"force reference: expected shape {(len(t), n_axes)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError("force reference: contains NaN or inf")
    return a


def build_inputs(cfg: DeviceConfig, operator, t: np.ndarray, force_reference: ForceRef = None,
                 voltage_override: ForceRef = None) -> np.ndarray:
    """Kernel input array (len(t), n_axes * N_INPUT, 1)."""
    from ..operator import Hold

    n = cfg.n_axes
    op = operator if operator is not None else Hold()
    u = op.inputs(t, n, cfg.operator)
    fr = _reference_array(force_reference, t, n)
    vo = np.full((len(t), n), np.nan) if voltage_override is None else \
        np.asarray(voltage_override(t) if callable(voltage_override) else voltage_override,
                   dtype=float).reshape(len(t), -1) * np.ones(n)
    for ax in range(n):
        u[:, ax * N_INPUT + IN_FREF] = fr[:, ax]
        u[:, ax * N_INPUT + IN_VOLT] = vo[:, ax]
    return u[:, :, None]


def _folded(cfg: DeviceConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plant, sensor and controller constants of ``cfg`` (read-only), its plant step
    checked (:func:`palpsim.simulate.stability.check_plant_step`, which keeps its own
    verdict per plant): folded once per configuration and kept, so that a runner set up
    again for the same variants (a study's next chunk of one configuration, a
    benchmark's repeat) folds nothing."""
    from .stability import check_plant_step

    check_plant_step(cfg)  # RK4 stable for every mode it steps (simulate.stability)
    return _constants(cfg)


@functools.lru_cache(maxsize=8192)
def _constants(cfg: DeviceConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    out = (plant_consts(cfg), sensor_consts(cfg), controller_consts(cfg))
    for a in out:
        a.flags.writeable = False
    return out


class ClosedLoopRun:
    """One or many variants prepared for the kernel, advanced tick range by tick range.

    It folds the parameters, builds the operator/reference inputs and the
    initial states, owns each variant's noise generator and the recording, and
    hands the kernel nothing but arrays. :func:`simulate` and
    :func:`simulate_batch` are thin wrappers; ``palpsim bench`` times
    :meth:`advance` on its own (the closed loop) and the wrappers whole.

    All variants share the controller period, plant step, number of axes, the
    operator and (unless ``tissues`` gives one per variant with the same number
    of lumps) the tissue. Variant ``j`` uses the noise seed ``seed + j``.
    """

    def __init__(self, cfgs: Sequence[DeviceConfig], duration_s: float, operator=None,
                 tissue=None, force_reference: ForceRef = None,
                 voltage_override: ForceRef = None, seed: int | None = None,
                 rec_stride: int = 1, record: bool = True, tissues: Sequence | None = None):
        if not cfgs:
            raise ParameterError("simulate_batch: no variants")
        if not (np.isfinite(duration_s) and duration_s > 0):
            raise ParameterError(f"duration_s: must be > 0, got {duration_s!r}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or seed < 0):
            raise ParameterError(f"seed: must be an integer >= 0, got {seed!r}")
        if int(rec_stride) != rec_stride or rec_stride < 1:
            raise ParameterError(f"rec_stride: must be an integer >= 1, got {rec_stride!r}")
        base = cfgs[0]
        for c in cfgs:
            if (c.n_axes, c.controller.control_period_s, c.controller.plant_step_s) != \
                    (base.n_axes, base.controller.control_period_s, base.controller.plant_step_s):
                raise ParameterError("simulate_batch: variants must share n_axes,"
                                     " control_period_s and plant_step_s")
            if c.breast_model.contact != base.breast_model.contact:
                raise ParameterError("simulate_batch: variants must share breast_model.contact"
                                     f" (got {base.breast_model.contact!r} and "
                                     f"{c.breast_model.contact!r})")
        from ..operator import Hold

        folded = [_folded(c) for c in cfgs]  # refuses an unstable plant step first
        self.cfg = base
        self.operator = operator if operator is not None else Hold()
        self.tissue = tissue
        self.seed = base.sensors.seed if seed is None else int(seed)
        n, nv = base.n_axes, len(cfgs)
        self.n_axes, self.n_variants = n, nv
        self.ts = base.controller.control_period_s
        self.n_ticks = int(round(duration_s / self.ts))
        self.t = np.arange(self.n_ticks + 1) * self.ts
        self.inputs = build_inputs(base, self.operator, self.t, force_reference,
                                   voltage_override)
        if tissues is not None:
            packs = [t_.pack() for t_ in tissues]
            self.lumps = np.stack([p[0] for p in packs])
            self.regions = np.stack([p[1] for p in packs])
        else:
            self.lumps, self.regions = _packed_tissue(tissue)
        self.pc, self.sc, self.cc = (np.stack([f[i] for f in folded], axis=1) for i in range(3))
        self.xs = _initial_states(self.pc, n, self.operator.start_position_m(n))
        self.cs = np.zeros((n, N_CONTROL_STATE, nv))
        self.rngs = [np.random.default_rng(self.seed + j) for j in range(nv)]
        self.rec_stride = int(rec_stride)
        n_rec = (self.n_ticks + self.rec_stride - 1) // self.rec_stride if record else 0
        self.rec = np.zeros((n_rec, n * N_REC, nv))
        self._scratch = scratch(n, nv)

    def draw_noise(self, n_ticks: int) -> np.ndarray:
        """The next ``n_ticks`` ticks of every variant's sensor noise."""
        return noise_block(self.rngs, n_ticks, self.n_axes)

    def settle(self, settle_s: float) -> None:
        """Run ``settle_s`` with the operator's t = 0 intent and no reference, so that
        the run starts from a settled device (nothing is recorded)."""
        if settle_s <= 0:
            return
        n_settle = int(round(settle_s / self.ts))
        settle_in = np.repeat(build_inputs(self.cfg, self.operator, np.zeros(1)), n_settle + 1,
                              axis=0)
        self._kernel(settle_in, self.draw_noise(n_settle), n_settle,
                     np.zeros((0,) + self.rec.shape[1:]), 1)

    def advance(self, k0: int, k1: int, noise: np.ndarray) -> None:
        """Advance every variant over ticks ``k0 .. k1 - 1`` (``noise`` from
        :meth:`draw_noise`), recording every ``rec_stride``-th tick."""
        if k0 % self.rec_stride:
            raise ValueError("advance: k0 must be a multiple of rec_stride")
        self._kernel(self.inputs[k0:k1 + 1], noise, k1 - k0, self.rec[k0 // self.rec_stride:],
                     self.rec_stride)

    def run(self, progress: Callable[[float], None] | None = None,
            chunk_s: float = 1.0) -> None:
        """Advance through the whole duration, a chunk (and its noise) at a time."""
        # a whole number of recording strides per chunk
        chunk = max(int(round(chunk_s / self.ts)) // self.rec_stride, 1) * self.rec_stride
        for k0 in range(0, self.n_ticks, chunk):
            k1 = min(self.n_ticks, k0 + chunk)
            self.advance(k0, k1, self.draw_noise(k1 - k0))
            if progress is not None:
                progress(k1 / self.n_ticks)

    def _kernel(self, inputs, noise, n_ticks, rec, stride):
        substeps = self.cfg.controller.substeps
        if self.lumps.ndim == 3:
            # one tissue per variant: run variant by variant (same kernel, n_var = 1)
            for j in range(self.n_variants):
                s = slice(j, j + 1)
                xj, cj, recj = self.xs[:, :, s].copy(), self.cs[:, :, s].copy(), \
                    rec[:, :, s].copy()
                run_closed_loop(self.pc[:, s].copy(), self.sc[:, s].copy(),
                                self.cc[:, s].copy(), xj, cj, inputs, noise[s], self.lumps[j],
                                self.regions[j], n_ticks, substeps, recj, stride,
                                *scratch(self.n_axes, 1))
                self.xs[:, :, s], self.cs[:, :, s], rec[:, :, s] = xj, cj, recj
            return
        run_closed_loop(self.pc, self.sc, self.cc, self.xs, self.cs, inputs, noise, self.lumps,
                        self.regions, n_ticks, substeps, rec, stride, *self._scratch)

    def recording(self) -> Recording:
        """What was recorded: channels (n_rec, n_axes) for one variant, (n_rec,
        n_axes, n_variants) for a batch."""
        n_rec = self.rec.shape[0]
        ch, units = {}, {}
        for r, (name, unit) in enumerate(REC_CHANNELS):
            a = self.rec[:, r::N_REC, :]
            ch[name] = np.ascontiguousarray(a[:, :, 0] if self.n_variants == 1 else a)
            units[name] = unit
        t = self.t[:-1:self.rec_stride][:n_rec]
        if self.n_variants > 1:
            return Recording(t, ch, units, {"palpsim_version": __version__,
                                            "n_variants": self.n_variants})
        meta = {"palpsim_version": __version__, "config_toml": dumps_config(self.cfg),
                "seed": self.seed, "operator": repr(self.operator)[:500],
                "tissue": repr(self.tissue)[:2000]}
        return Recording(t, ch, units, meta)


def simulate(cfg: DeviceConfig, duration_s: float, operator=None, tissue=None,
             force_reference: ForceRef = None, voltage_override: ForceRef = None,
             seed: int | None = None, settle_s: float = SETTLE_S, rec_stride: int = 1,
             progress: Callable[[float], None] | None = None) -> Recording:
    """One closed-loop run of the high-fidelity model.

    Parameters
    ----------
    cfg : the configuration
    duration_s : simulated time (s) after settling
    operator : a :class:`palpsim.operator.Behaviour` (default: hold at the centre)
    tissue : a :class:`palpsim.tissue.Tissue` rendered by the stiffness controller
    force_reference : extra reference force fr (N), array (n_ticks, n_axes) or
        callable of time; added to the tissue force
    voltage_override : valve voltage (V) replacing the controller output (open loop)
    seed : noise seed (default: ``cfg.sensors.seed``)
    settle_s : the device first runs this long with the operator's t = 0 intent
        and no reference, so that experiments start from a settled state
    progress : called with the fraction done

    Returns
    -------
    Recording sampled at every ``rec_stride``-th controller tick.
    """
    run = ClosedLoopRun([cfg], duration_s, operator, tissue, force_reference, voltage_override,
                        seed, rec_stride)
    run.settle(settle_s)
    run.run(progress)
    return run.recording()


def simulate_batch(cfgs: Sequence[DeviceConfig], duration_s: float, operator=None,
                   tissue=None, force_reference: ForceRef = None, seed: int | None = None,
                   settle_s: float = 0.0, rec_stride: int = 1, record: bool = True,
                   tissues: Sequence | None = None) -> Recording | None:
    """Run many configuration variants together (variants innermost in the kernel).

    See :class:`ClosedLoopRun` for what the variants share. Variant ``j`` uses the
    noise seed ``seed + j``, so that a batch equals the same runs made one by one
    with those seeds. Returns None when ``record`` is False.
    """
    run = ClosedLoopRun(cfgs, duration_s, operator, tissue, force_reference, None, seed,
                        rec_stride, record, tissues)
    run.settle(settle_s)
    run.run()
    return run.recording() if record else None


__all__ = ["ClosedLoopRun", "simulate", "simulate_batch", "initial_state",
           "build_inputs", "N_NOISE"]

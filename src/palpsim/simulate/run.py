"""Run closed-loop simulations: one configuration, or a batch of variants.

This is the layer between a scenario (configuration, operator behaviour,
tissue, reference) and the compiled kernel: it folds the parameters, builds
the input and noise arrays, settles the device, and returns a
:class:`~palpsim.simulate.recording.Recording`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .. import __version__
from ..control.dob import N_CONTROL_STATE, controller_consts
from ..params import DeviceConfig, ParameterError, dumps_config
from ..plant.hifi import (
    N_STATE,
    PC_A1,
    PC_F_OFF,
    X_P1,
    X_POS,
    X_SPOOL,
    null_spool_positions,
    plant_consts,
)
from ..plant.sensors import N_NOISE, noise_block, sensor_consts
from .kernel import IN_FREF, IN_VOLT, N_INPUT, N_REC, REC_CHANNELS, run_closed_loop, scratch
from .recording import Recording

ForceRef = Callable[[np.ndarray], np.ndarray] | np.ndarray | None

def _packed_tissue(tissue):
    if tissue is None:
        from ..tissue.kernel import empty_tables

        return empty_tables()
    return tissue.pack()


def null_spool(cfg: DeviceConfig, p1_pa: float) -> float:
    """Spool position (-1..1) at which the head chamber is in flow balance at p1."""
    return float(null_spool_positions(plant_consts(cfg)[:, None], np.array([float(p1_pa)]))[0])


def initial_state(cfg: DeviceConfig, position_m: np.ndarray, force_n: float = 0.0) -> np.ndarray:
    """Plant state (n_axes, N_STATE) at rest, valve in flow balance at ``force_n``."""
    return _initial_states(plant_consts(cfg)[:, None], cfg.n_axes, position_m, force_n)[:, :, 0]


def _initial_states(pc: np.ndarray, n_axes: int, position_m: np.ndarray,
                    force_n: float = 0.0) -> np.ndarray:
    """Plant states (n_axes, N_STATE, n_var) at rest for the variants (columns) of
    ``pc``: head pressure making ``force_n``, valve in flow balance there."""
    p1 = (force_n + pc[PC_F_OFF]) / pc[PC_A1]
    xs = np.zeros((n_axes, N_STATE, pc.shape[1]))
    xs[:, X_POS] = np.asarray(position_m, dtype=float).reshape(-1, 1) * np.ones(pc.shape[1])
    xs[:, X_P1] = p1
    xs[:, X_SPOOL] = null_spool_positions(pc, p1)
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


def _settle_inputs(cfg: DeviceConfig, operator, n_settle: int) -> np.ndarray:
    """The operator's t = 0 intent held for ``n_settle`` ticks, no reference, closed loop."""
    return np.repeat(build_inputs(cfg, operator, np.zeros(1)), n_settle + 1, axis=0)


def simulate(cfg: DeviceConfig, duration_s: float, operator=None, tissue=None,
             force_reference: ForceRef = None, voltage_override: ForceRef = None,
             seed: int | None = None, settle_s: float = 0.5, rec_stride: int = 1,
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
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ParameterError(f"duration_s: must be > 0, got {duration_s!r}")
    from ..operator import Hold

    op = operator if operator is not None else Hold()
    ts = cfg.controller.control_period_s
    n_ticks = int(round(duration_s / ts))
    t = np.arange(n_ticks + 1) * ts
    inputs = build_inputs(cfg, op, t, force_reference, voltage_override)
    lumps, regions = _packed_tissue(tissue)
    rng = np.random.default_rng(cfg.sensors.seed if seed is None else seed)
    n = cfg.n_axes
    pc, sc, cc = (plant_consts(cfg)[:, None], sensor_consts(cfg)[:, None],
                  controller_consts(cfg)[:, None])
    x0 = op.start_position_m(n)
    xs = initial_state(cfg, x0)[:, :, None].copy()
    cs = np.zeros((n, N_CONTROL_STATE, 1))
    scr = scratch(n, 1)
    empty_rec = np.zeros((0, n * N_REC, 1))
    if settle_s > 0:
        n_settle = int(round(settle_s / ts))
        settle_in = _settle_inputs(cfg, op, n_settle)
        run_closed_loop(pc, sc, cc, xs, cs, settle_in, noise_block([rng], n_settle, n),
                        lumps, regions, n_settle, cfg.controller.substeps, empty_rec, 1, *scr)
    n_rec = (n_ticks + rec_stride - 1) // rec_stride
    rec = np.zeros((n_rec, n * N_REC, 1))
    chunk = max(1, int(round(1.0 / ts)))  # one simulated second per kernel call
    for k0 in range(0, n_ticks, chunk):
        k1 = min(n_ticks, k0 + chunk)
        if k0 % rec_stride:
            raise AssertionError("chunk must be a multiple of rec_stride")
        run_closed_loop(pc, sc, cc, xs, cs, inputs[k0:k1 + 1], noise_block([rng], k1 - k0, n),
                        lumps, regions, k1 - k0, cfg.controller.substeps,
                        rec[k0 // rec_stride:], rec_stride, *scr)
        if progress is not None:
            progress(k1 / n_ticks)
    return _to_recording(cfg, rec[:, :, 0], t[:-1:rec_stride][:n_rec], seed, op, tissue)


def _to_recording(cfg, rec2d, t, seed, op, tissue) -> Recording:
    n = cfg.n_axes
    ch, units = {}, {}
    for r, (name, unit) in enumerate(REC_CHANNELS):
        ch[name] = np.stack([rec2d[:, ax * N_REC + r] for ax in range(n)], axis=1)
        units[name] = unit
    meta = {"palpsim_version": __version__, "config_toml": dumps_config(cfg),
            "seed": int(cfg.sensors.seed if seed is None else seed),
            "operator": repr(op)[:500], "tissue": repr(tissue)[:2000]}
    return Recording(t, ch, units, meta)


def simulate_batch(cfgs: Sequence[DeviceConfig], duration_s: float, operator=None,
                   tissue=None, force_reference: ForceRef = None, seed: int | None = None,
                   settle_s: float = 0.0, rec_stride: int = 1, record: bool = True,
                   tissues: Sequence | None = None) -> Recording | None:
    """Run many configuration variants in one kernel call (variants innermost).

    All variants share the controller period, plant step, number of axes, the
    operator and (unless ``tissues`` gives one per variant with the same number
    of lumps) the tissue. Variant ``j`` uses the noise seed ``seed + j`` so that
    a batch equals the same runs made one by one with those seeds.
    """
    if not cfgs:
        raise ParameterError("simulate_batch: no variants")
    base = cfgs[0]
    for c in cfgs:
        if (c.n_axes, c.controller.control_period_s, c.controller.plant_step_s) != \
                (base.n_axes, base.controller.control_period_s, base.controller.plant_step_s):
            raise ParameterError("simulate_batch: variants must share n_axes, control_period_s"
                                 " and plant_step_s")
    from ..operator import Hold

    op = operator if operator is not None else Hold()
    n, nv = base.n_axes, len(cfgs)
    ts = base.controller.control_period_s
    n_ticks = int(round(duration_s / ts))
    t = np.arange(n_ticks + 1) * ts
    inputs = build_inputs(base, op, t, force_reference)
    if tissues is not None:
        packs = [t_.pack() for t_ in tissues]
        lumps = np.stack([p[0] for p in packs])
        regions = np.stack([p[1] for p in packs])
    else:
        lumps, regions = _packed_tissue(tissue)
    pc = np.stack([plant_consts(c) for c in cfgs], axis=1)
    sc = np.stack([sensor_consts(c) for c in cfgs], axis=1)
    cc = np.stack([controller_consts(c) for c in cfgs], axis=1)
    x0 = op.start_position_m(n)
    xs = _initial_states(pc, n, x0)
    cs = np.zeros((n, N_CONTROL_STATE, nv))
    seed0 = base.sensors.seed if seed is None else seed
    rngs = [np.random.default_rng(seed0 + j) for j in range(nv)]

    def noise(k):
        return noise_block(rngs, k, n)

    scr = scratch(n, nv)
    empty_rec = np.zeros((0, n * N_REC, nv))
    if settle_s > 0:
        n_settle = int(round(settle_s / ts))
        settle_in = _settle_inputs(base, op, n_settle)
        _run(pc, sc, cc, xs, cs, settle_in, noise(n_settle), lumps, regions, n_settle, base,
             empty_rec, 1, scr)
    n_rec = (n_ticks + rec_stride - 1) // rec_stride if record else 0
    rec = np.zeros((n_rec, n * N_REC, nv))
    _run(pc, sc, cc, xs, cs, inputs, noise(n_ticks), lumps, regions, n_ticks, base, rec,
         rec_stride, scr)
    if not record:
        return None
    ch, units = {}, {}
    for r, (name, unit) in enumerate(REC_CHANNELS):
        ch[name] = np.stack([rec[:, ax * N_REC + r, :] for ax in range(n)], axis=1)
        units[name] = unit
    return Recording(t[:-1:rec_stride][:n_rec], ch, units,
                     {"palpsim_version": __version__, "n_variants": nv})


def _run(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks, cfg, rec, stride, scr):
    if lumps.ndim == 3:
        # one tissue per variant: run variant by variant (same kernel, n_var = 1 slices)
        for j in range(xs.shape[2]):
            s = slice(j, j + 1)
            sub = scratch(xs.shape[0], 1)
            xj, cj = xs[:, :, s].copy(), cs[:, :, s].copy()
            recj = rec[:, :, s].copy()
            run_closed_loop(pc[:, s].copy(), sc[:, s].copy(), cc[:, s].copy(), xj, cj, inputs,
                            noise[s], lumps[j], regions[j], n_ticks,
                            cfg.controller.substeps, recj, stride, *sub)
            xs[:, :, s], cs[:, :, s], rec[:, :, s] = xj, cj, recj
        return
    run_closed_loop(pc, sc, cc, xs, cs, inputs, noise, lumps, regions, n_ticks,
                    cfg.controller.substeps, rec, stride, *scr)


__all__ = ["simulate", "simulate_batch", "initial_state", "null_spool", "build_inputs",
           "N_NOISE"]

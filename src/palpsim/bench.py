"""``palpsim bench``: speed of the simulation kernels (a benchmark, not a test).

Measured in one run:
- the 2-axis high-fidelity closed loop (plant_integrator at plant_step_s, controller at
  control_period_s): real-time factor of one run, and variant-seconds per
  wall second of a batch (the kernel is single-threaded: per core). Each is
  timed twice: the closed loop itself (``ClosedLoopRun.advance``: controller,
  sensors, plant and, for the single run, recording every tick, on inputs and
  sensor noise prepared beforehand) -- the ``hifi_*`` keys the targets apply
  to -- and end to end (``simulate`` / ``simulate_batch`` as a user calls them:
  also folding the parameters, drawing the noise and packaging the recording),
  the ``*_end_to_end_*`` keys;
- the reduced-model closed loop (Eq. 1-2 + DOB) at a 1 ms controller period,
  the idiomatic python-control way (exact ZOH plant, discrete DOB,
  ``interconnect``, built once) run by its fastest call for a linear system
  (``forced_response``) and by ``input_output_response``, next to palpsim's
  kernel (the same exact ZOH plant); the three are compared sample by sample
  before their times are reported, and the ratio is taken against the faster
  python-control call;
- the accuracy of the benchmarked loop: the worst generation-force difference of a
  force step at the configuration's plant step against the reference step of the
  accuracy study (``accuracy_max_force_error_n``);
- the cold start of the CLI (import + loading the cached compiled kernels).
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np

from .control.dob import controller_consts
from .layout import N_CONTROL_STATE
from .params import DeviceConfig
from .plant.reduced import ReducedAxis
from .simulate.reduced import reduced_loop_matrices, run_reduced_loop
from .simulate.run import ClosedLoopRun, simulate, simulate_batch

TARGETS = {"hifi_single_rtf": 3000.0, "hifi_batch_variant_s_per_s_per_core": 8000.0,
           "reduced_vs_python_control_ratio": 100.0}


def _best_of(fn: Callable[[], None], repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _time_closed_loop(make_run: Callable[[], ClosedLoopRun], repeat: int = 3,
                      chunk_s: float = 1.0) -> tuple[float, float]:
    """Best and median wall time of advancing a fresh run through its duration, in
    the same chunks as ``ClosedLoopRun.run``, with the noise drawn (and the
    recording's pages touched) before the clock starts."""
    walls = []
    for _ in range(repeat):
        run = make_run()
        run.rec.fill(0.0)
        chunk = max(1, int(round(chunk_s / run.ts)))
        spans = [(k0, min(run.n_ticks, k0 + chunk)) for k0 in range(0, run.n_ticks, chunk)]
        noise = [run.draw_noise(k1 - k0) for k0, k1 in spans]
        t0 = time.perf_counter()
        for (k0, k1), z in zip(spans, noise, strict=True):
            run.advance(k0, k1, z)
        walls.append(time.perf_counter() - t0)
    return min(walls), float(np.median(walls))


def reduced_loop_python_control(cfg: DeviceConfig, axis: ReducedAxis, period_s: float,
                                 n_axes: int):
    """The reduced closed loop built the idiomatic python-control way, once.

    The plant is discretised exactly (ZOH, ``c2d``); the DOB is the controller's
    linear model (:class:`palpsim.analysis.models.ControllerModel`, no
    compensation, no delay: the kernel's ``dob_observe`` / ``dob_command``) and
    the two are joined by ``interconnect``. Inputs [fd0.., xi0..], outputs [fg0..].
    """
    import control as ct

    from .analysis.models import ControllerModel

    plant_d = ct.c2d(ct.ss(*axis.state_space()), period_s, method="zoh")
    dob = ControllerModel.from_config(cfg).replace(
        period_s=period_s, mass_compensation_kg=0.0, damping_compensation_n_s_per_m=0.0,
        extra_delay_samples=0)
    a, b, c, d = dob.matrices()
    systems = []
    for ax in range(n_axes):
        systems.append(ct.ss(plant_d.A, plant_d.B, plant_d.C, plant_d.D, period_s,
                             inputs=[f"u{ax}", f"xi{ax}"], outputs=[f"fg{ax}", f"x{ax}"],
                             name=f"plant{ax}"))
        systems.append(ct.ss(a, b, c[:1], d[:1], period_s,
                             inputs=[f"fd{ax}", f"fg{ax}", f"x{ax}", f"a{ax}"],
                             outputs=[f"u{ax}"], name=f"dob{ax}"))
    inputs = [f"fd{ax}" for ax in range(n_axes)] + [f"xi{ax}" for ax in range(n_axes)]
    return ct.interconnect(systems, inputs=inputs,
                           outputs=[f"fg{ax}" for ax in range(n_axes)], check_unused=False)


def run_python_control(loop, t: np.ndarray, fd: np.ndarray, method: str) -> np.ndarray:
    """fg (n_t, n_axes) of the python-control loop, by ``forced_response`` (its
    fastest call for a linear system: one matrix recursion) or
    ``input_output_response`` (its general nonlinear-system path)."""
    import control as ct

    n_axes = fd.shape[1]
    u = np.vstack([fd.T, np.zeros((n_axes, len(t)))])
    if method == "forced_response":
        resp = ct.forced_response(loop, t, u)
    elif method == "input_output_response":
        resp = ct.input_output_response(loop, t, u)
    else:
        raise ValueError(f"method: {method!r}")
    return np.atleast_2d(resp.outputs).T


def reduced_palpsim(cfg: DeviceConfig, axis: ReducedAxis, period_s: float,
                    fd: np.ndarray) -> np.ndarray:
    """The same loop on palpsim's compiled reduced-model kernel. Returns fg (n_t, n_axes)."""
    n_axes = fd.shape[1]
    c = cfg.replace(controller=cfg.controller.replace(control_period_s=period_s))
    ad, bd = reduced_loop_matrices([axis] * n_axes, period_s)
    cc = controller_consts(c)[:, None]
    xs = np.zeros((3, n_axes))
    cs = np.zeros((n_axes, N_CONTROL_STATE, 1))
    rec = np.zeros((len(fd), 3, n_axes))
    run_reduced_loop(ad, bd, cc, xs, cs, fd, np.zeros_like(fd), len(fd), rec)
    return rec[:, 0, :]


def bench_hifi_single(cfg: DeviceConfig, single_s: float, say) -> dict:
    """The high-fidelity closed loop of one device, recording every tick (as simulate does)."""
    simulate(cfg, 0.05, settle_s=0.0)  # load the compiled kernel
    # The VM's host steals time in bursts: best of many short trials, median shown
    wall, wall_med = _time_closed_loop(lambda: ClosedLoopRun([cfg], single_s), repeat=15)
    wall_e2e = _best_of(lambda: simulate(cfg, single_s, settle_s=0.0), repeat=5)
    res = {"hifi_single_rtf": single_s / wall, "hifi_single_rtf_median": single_s / wall_med,
           "hifi_single_end_to_end_rtf": single_s / wall_e2e}
    say(f"high-fidelity single run: {res['hifi_single_rtf']:.0f}x real time "
        f"({single_s:g} s simulated in {wall * 1e3:.1f} ms; median of 15 "
        f"{res['hifi_single_rtf_median']:.0f}x); end to end (simulate): "
        f"{res['hifi_single_end_to_end_rtf']:.0f}x")
    return res


def bench_hifi_batch(cfg: DeviceConfig, n_variants: int, batch_s: float, say) -> dict:
    """A batch of variants (moving mass spread +-20 %), no recording, on one core."""
    masses = np.linspace(0.8, 1.2, n_variants) * cfg.mechanics.moving_mass_kg
    cfgs = [cfg.replace(mechanics=cfg.mechanics.replace(moving_mass_kg=float(m)))
            for m in masses]
    simulate_batch(cfgs[:2], 0.02, record=False)
    wall, wall_med = _time_closed_loop(lambda: ClosedLoopRun(cfgs, batch_s, record=False),
                                       repeat=7)
    wall_e2e = _best_of(lambda: simulate_batch(cfgs, batch_s, record=False), repeat=2)
    res = {"hifi_batch_variants": n_variants,
           "hifi_batch_variant_s_per_s_per_core": n_variants * batch_s / wall,
           "hifi_batch_variant_s_per_s_per_core_median": n_variants * batch_s / wall_med,
           "hifi_batch_end_to_end_variant_s_per_s_per_core": n_variants * batch_s / wall_e2e}
    say(f"high-fidelity batch of {n_variants}: "
        f"{res['hifi_batch_variant_s_per_s_per_core']:.0f} variant-s per wall s per core "
        f"(median of 7 {res['hifi_batch_variant_s_per_s_per_core_median']:.0f}); "
        f"end to end (simulate_batch): "
        f"{res['hifi_batch_end_to_end_variant_s_per_s_per_core']:.0f}")
    return res


def bench_reduced(cfg: DeviceConfig, reduced_s: float, say) -> dict:
    """The reduced loop at 1 ms: python-control's two calls against palpsim's kernel,
    compared sample by sample before they are timed."""
    period = 1e-3
    axis = ReducedAxis.from_config(cfg)
    t = np.arange(int(round(reduced_s / period))) * period
    fd = np.zeros((len(t), cfg.n_axes))
    fd[:, 0] = np.where(t >= 0.1, 1.0, 0.0)
    if cfg.n_axes > 1:
        fd[:, 1] = 2.0 * np.sin(2 * np.pi * 1.0 * t)
    loop = reduced_loop_python_control(cfg, axis, period, cfg.n_axes)
    fg_fr = run_python_control(loop, t, fd, "forced_response")
    fg_io = run_python_control(loop, t, fd, "input_output_response")
    diff = float(np.max(np.abs(fg_fr - reduced_palpsim(cfg, axis, period, fd))))
    res = {"reduced_max_abs_difference_n": diff,
           "python_control_paths_max_abs_difference_n": float(np.max(np.abs(fg_fr - fg_io))),
           "reduced_agree": bool(diff < 1e-6 * max(1.0, float(np.max(np.abs(fg_fr)))))}
    say(f"reduced model: python-control and palpsim differ by at most {diff:.2e} N "
        f"(python-control's two paths by "
        f"{res['python_control_paths_max_abs_difference_n']:.2e} N)")
    # python-control's loop is built once, outside the timing (as the kernel's matrices)
    wall_io = _best_of(lambda: run_python_control(loop, t, fd, "input_output_response"),
                       repeat=2)
    wall_fr = _best_of(lambda: run_python_control(loop, t, fd, "forced_response"), repeat=5)
    long_fd = np.tile(fd, (50, 1))
    wall_ps = _best_of(lambda: reduced_palpsim(cfg, axis, period, long_fd), repeat=5)
    res["python_control_rtf"] = reduced_s / wall_io
    res["python_control_forced_response_rtf"] = reduced_s / wall_fr
    res["reduced_kernel_rtf"] = 50 * reduced_s / wall_ps
    res["reduced_vs_python_control_ratio"] = (res["reduced_kernel_rtf"]
                                              / res["python_control_forced_response_rtf"])
    res["reduced_vs_python_control_input_output_ratio"] = (res["reduced_kernel_rtf"]
                                                           / res["python_control_rtf"])
    say(f"reduced model at 1 ms: python-control forced_response "
        f"{res['python_control_forced_response_rtf']:.1f}x real time "
        f"(input_output_response {res['python_control_rtf']:.2f}x), palpsim kernel "
        f"{res['reduced_kernel_rtf']:.0f}x: ratio to the faster python-control call "
        f"{res['reduced_vs_python_control_ratio']:.0f}")
    return res


ACCURACY_RUN_S = 2.0


def bench_accuracy(cfg: DeviceConfig, say) -> dict:
    """The benchmarked closed loop at its plant step and integrator against the reference
    (RK4 at 0.01 ms, the accuracy study's): the worst difference of the true generation force.
    The single run itself holds a zero force, which any step renders exactly; here the
    same loop follows a force step (1 N at 0.2 s, 3 N at 1 s) for 2 s."""
    from .experiments.accuracy import REFERENCE_STEP_S, reference_config

    def ref(t):
        return np.where(t >= 0.2, 1.0, 0.0) + np.where(t >= 1.0, 2.0, 0.0)

    a = simulate(cfg, ACCURACY_RUN_S, force_reference=ref, settle_s=0.0)
    b = simulate(reference_config(cfg), ACCURACY_RUN_S, force_reference=ref, settle_s=0.0)
    err = float(np.max(np.abs(np.asarray(a["generation_force_n"])
                              - np.asarray(b["generation_force_n"]))))
    say(f"accuracy: the force step at {cfg.controller.plant_step_s * 1e3:g} ms "
        f"({cfg.controller.plant_integrator}) against RK4 at "
        f"{REFERENCE_STEP_S * 1e3:g} ms differs by at most {err:.2e} N in generation force")
    return {"accuracy_max_force_error_n": err, "accuracy_reference_step_s": REFERENCE_STEP_S}


def bench_cold_start(say) -> dict:
    """A new process: import palpsim and run 10 ms with the compiled kernels cached."""
    code = ("import palpsim.cli, palpsim.simulate.run as r, palpsim.params as p;"
            "r.simulate(p.preset(), 0.01, settle_s=0.0)")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True)
    res = {"cli_cold_start_s": time.perf_counter() - t0}
    say(f"cold start (new process: import + cached kernels + 10 ms run): "
        f"{res['cli_cold_start_s']:.2f} s")
    return res


def run_benchmarks(cfg: DeviceConfig, n_variants: int = 1000, single_s: float = 20.0,
                   batch_s: float = 1.0, reduced_s: float = 2.0,
                   log: Callable[[str], None] | None = None) -> dict:
    """Every measurement of the module doc, with the targets and whether they are met."""
    say = log or (lambda s: None)
    res: dict = {"n_axes": cfg.n_axes, "control_period_s": cfg.controller.control_period_s,
                 "plant_step_s": cfg.controller.plant_step_s,
                 "plant_integrator": cfg.controller.plant_integrator}
    res.update(bench_hifi_single(cfg, single_s, say))
    res.update(bench_hifi_batch(cfg, n_variants, batch_s, say))
    res.update(bench_reduced(cfg, reduced_s, say))
    res.update(bench_accuracy(cfg, say))
    res.update(bench_cold_start(say))
    res["targets"] = TARGETS
    res["targets_met"] = {k: bool(res[k] >= v) for k, v in TARGETS.items()}
    for k, ok in res["targets_met"].items():
        say(f"  target {k} >= {TARGETS[k]:g}: {'met' if ok else 'NOT met'} ({res[k]:.0f})")
    return res

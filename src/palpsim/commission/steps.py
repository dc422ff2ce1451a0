"""The commissioning steps (see :mod:`palpsim.commission`)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..assemble import STALL_TIMEOUT_S, free_platform, open_device
from ..control import ForceController
from ..control.excitation import Excitation
from ..device.contract import DeviceTimeout
from ..device.safety import FaultCause, SafetyLimits, SafetySupervisor
from ..layout import HEAD_PRESSURE, ROD_PRESSURE
from ..messages import Command
from ..params import DeviceConfig, ParameterError, dumps_config, loads_config
from ..params.rig import HomingSection, RigConfig, dumps_rig
from ..plant.hifi import piston_force_n
from ..recording import load_recording
from ..runtime.rtcheck import run_system

__all__ = ["STEPS", "Commissioning", "CommissionError", "run_steps"]

STEPS = ("sensors", "homing", "identify", "analyze", "check")

HOMING_SPEED_M_PER_S = 0.02
"""Homing approaches each end at this speed (m/s): slow enough to touch the end stop
gently, fast enough to cross a 50 mm stroke in 2.5 s."""
HOMING_FORCE_N = 1.0
"""Largest force reference while homing (N); the supervisor's force limit is 3x that."""
HOMING_DAMPING_N_S_PER_M = 50.0
"""Speed loop of homing: reference force = this x (target speed - speed), clipped."""
PULSE_V = 0.01
"""Sensor check: valve pulse on top of the position hold (V): about 3 N of force, a few
millimetres of travel on the preset's free platform."""
HOLD_BANDWIDTH_HZ = 1.5
"""Sensor check: crossover of the position hold (Hz)."""
CHECK_FORCE_N = 1.0
"""Closed-loop check: the force step pressing the platform into the virtual wall (N)."""
CHECK_WALL_FRACTION = 0.25
"""Closed-loop check: the wall's stiffness as a fraction of the stiffness guard. The
check runs hands off, and the guard counts on the configured finger's mass and damping:
without them the linear limit is about half as high (1.07 against 2.33 N/mm for the
preset's identified model, computed with a finger of 1 g, 1 mN/m), so a quarter of the
guard is at most half of what applies here."""


class CommissionError(ParameterError):
    """A step that could not be completed (the message says why and what to do)."""


class _HostStall(Exception):
    """A run that the watchdog ended because no read came for a while (a host stall)."""


HOST_RETRIES = 2
"""How many times a step's run is repeated when a host stall ended it (see ``_run``)."""


class _PulsedHold:
    """The sensor check's valve command, with the controller contract (``step``,
    ``reset``, ``force_n`` so that the loop records measured_force_n).

    A PI loop on the encoder holds every axis where it was at the first tick (a free
    platform at the neutral voltage drifts: the valve null is not exactly neutral) at
    ``HOLD_BANDWIDTH_HZ``; gains from the configuration's linearised free platform,
    x / u = g / s with g = Kp / (Kv + b). After ``rest`` ticks, each axis in turn gets
    a +``PULSE_V`` then a -``PULSE_V`` pulse of ``pulse`` ticks on top.
    """

    def __init__(self, cfg: DeviceConfig, rest: int, pulse: int) -> None:
        from ..plant.linearize import linearize

        cyl = cfg.cylinder
        self.n_axes = cfg.n_axes
        self._areas = (cyl.head_area_m2, cyl.annulus_area_m2,
                       cfg.pneumatic.atmospheric_pressure_pa, cyl.rod_area_m2)
        lin = linearize(cfg)
        g = lin.gain_n_per_v / (lin.velocity_gain_n_s_per_m
                                + cfg.mechanics.viscous_damping_n_s_per_m)
        w = 2 * math.pi * HOLD_BANDWIDTH_HZ
        self._kp, self._ki = w / g, w * w / (4 * g)  # PI zero at a quarter of the crossover
        self._ts = cfg.controller.control_period_s
        self._neutral = cfg.valve.neutral_voltage_v
        self._rest, self._pulse = rest, pulse
        self._cmd = Command(np.full(self.n_axes, self._neutral))
        self.force_n = np.zeros(self.n_axes)
        self.reset()

    def reset(self) -> None:
        self._k = 0
        self._x0: np.ndarray | None = None
        self._i = np.zeros(self.n_axes)

    def step(self, meas, force_reference_n=None) -> Command:
        d = meas.data
        a1, a2, patm, ar = self._areas
        self.force_n[:] = piston_force_n(d[HEAD_PRESSURE], d[ROD_PRESSURE], a1, a2, patm, ar)
        x = meas.position_m
        if self._x0 is None:
            self._x0 = x.copy()
        e = x - self._x0
        self._i -= self._ki * e * self._ts
        u = self._cmd.valve_voltage_v
        u[:] = self._neutral + self._i - self._kp * e
        j = self._k - self._rest
        if j >= 0 and j // (2 * self._pulse) < self.n_axes:
            u[j // (2 * self._pulse)] += PULSE_V if (j // self._pulse) % 2 == 0 else -PULSE_V
        self._k += 1
        return self._cmd


class _Homing:
    """The force controller with a speed loop on top: every axis moves at +speed for the
    first ``half_ticks`` ticks and at -speed for the next ``half_ticks``, the force
    reference clipped to +-``force_n``, so that the platform rests against each end stop
    in turn; then a position loop brings it back to the midpoint of the two ends (the
    largest and smallest positions seen), so the next step starts at mid-stroke."""

    def __init__(self, cfg: DeviceConfig, half_ticks: int, speed_m_per_s: float,
                 force_n: float) -> None:
        self._fc = ForceController(cfg)
        self.n_axes = cfg.n_axes
        self._half = half_ticks
        self._speed, self._force = speed_m_per_s, force_n
        self._ref = np.zeros(self.n_axes)
        self.reset()

    force_n = property(lambda self: self._fc.force_n)
    force_demand_n = property(lambda self: self._fc.force_demand_n)
    reference_force_n = property(lambda self: self._fc.reference_force_n)

    def reset(self) -> None:
        self._fc.reset()
        self._k = 0
        self._hi = np.full(self.n_axes, -np.inf)
        self._lo = np.full(self.n_axes, np.inf)

    def step(self, meas, force_reference_n=None) -> Command:
        v = self._fc.velocity_estimate_m_per_s
        x = meas.position_m
        np.maximum(self._hi, x, out=self._hi)
        np.minimum(self._lo, x, out=self._lo)
        if self._k < 2 * self._half:
            target = self._speed if self._k < self._half else -self._speed
            self._ref[:] = HOMING_DAMPING_N_S_PER_M * (target - v)
        else:  # back to the middle: a spring of force_n per 10 mm, damped
            mid = 0.5 * (self._hi + self._lo)
            self._ref[:] = 100.0 * self._force * (mid - x) - HOMING_DAMPING_N_S_PER_M * 0.4 * v
        np.clip(self._ref, -self._force, self._force, out=self._ref)
        self._k += 1
        return self._fc.step(meas, self._ref)


@dataclass
class Commissioning:
    """A commissioning session: the backend, the starting configuration, the rig file,
    and the folder where results accumulate (``commission.json``)."""

    backend: str
    config: DeviceConfig
    rig: RigConfig
    out_dir: Path
    port: str | None = None
    reply_timeout_s: float | None = None
    sweep_s: float | None = None  # None: the Excitation's default
    amplitude_v: float | None = None
    progress: Callable[[str], None] = print
    state: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)
        f = self.out_dir / "commission.json"
        if f.is_file():
            try:
                self.state = json.loads(f.read_text())
            except (OSError, ValueError) as exc:
                raise CommissionError(f"{f}: not a commissioning record ({exc})") from None
        homing = self.state.get("homing")
        if homing:  # a re-run keeps the origin found before
            self.rig = self.rig.model_copy(update={"homing": HomingSection(
                position_offset_m=homing["position_offset_m"],
                stroke_found_m=homing["stroke_found_m"])})
        if self.state.get("identify") and (self.out_dir / "config.toml").is_file():
            self.identified = loads_config((self.out_dir / "config.toml").read_text(),
                                           "config.toml")
        else:
            self.identified = None

    # -- running one loop ----------------------------------------------------------
    def _limits(self, cfg: DeviceConfig, homed: bool, **kw) -> SafetyLimits:
        if homed:
            return SafetyLimits.from_config(cfg, **kw)
        stroke = cfg.cylinder.stroke_m  # the origin is not known yet: any position in a stroke
        return SafetyLimits.from_config(cfg, soft_limit_m=stroke, max_position_m=stroke + 5e-3,
                                        **kw)

    def _run(self, name: str, controller, duration_s: float, *, homed: bool,
             cfg: DeviceConfig | None = None, **limit_kw) -> Any:
        """Run ``controller`` for ``duration_s`` worth of ticks (the steps count ticks: a
        slot the host misses has no row, so the run goes on until every tick ran, up to
        1.5 times the duration).

        A run that a host stall ended (the supervisor's watchdog: no read for 10
        periods, the loop's stall watchdog, or a reply the rig did not send within the
        reply timeout) is run again, up to :data:`HOST_RETRIES`
        times, with a line that says so (the stalled run's recording is kept as
        ``NAME.stalledN.h5``); any other fault (force, position, a sensor) ends the step
        at once."""
        for attempt in range(HOST_RETRIES + 1):
            try:
                return self._run_once(name, controller, duration_s, homed=homed, cfg=cfg,
                                      **limit_kw)
            except _HostStall as exc:
                kept = self.out_dir / f"{name}.h5"
                if kept.exists():  # the stalled run's recording, for diagnosis
                    kept.replace(self.out_dir / f"{name}.stalled{attempt + 1}.h5")
                if attempt == HOST_RETRIES:
                    raise CommissionError(
                        f"{name}: the run ended early {HOST_RETRIES + 1} times, each from a "
                        f"host stall (last: {exc}); the valves were set to neutral. Is the "
                        "machine busy, or the link to the rig lossy?") from None
                self.progress(f"  {name}: ended early by a host stall ({exc}); the valves "
                              f"went to neutral; running it again "
                              f"({attempt + 2} of {HOST_RETRIES + 1})")
        raise AssertionError("unreachable")

    def _run_once(self, name: str, controller, duration_s: float, *, homed: bool,
                  cfg: DeviceConfig | None = None, **limit_kw) -> Any:
        cfg = cfg if cfg is not None else self.config
        n_ticks = int(round(duration_s / cfg.controller.control_period_s))
        rig = self.rig if homed else self.rig.model_copy(update={"homing": HomingSection()})
        if self.backend == "sim":  # the simulated rig, hands off
            dev = open_device("sim", free_platform(cfg))
        else:
            dev = open_device(self.backend, cfg, self.port, rig=rig,
                              reply_timeout_s=self.reply_timeout_s)
        sup = SafetySupervisor(dev, self._limits(cfg, homed, **limit_kw))
        path = self.out_dir / f"{name}.h5"
        # no lateness watchdog: these runs are slow and at low force, the supervisor's
        # watchdog (no successful read for 10 periods) and the stall watchdog stay on, and
        # a late tick on a busy host (a 26-39 ms stall was seen here) would end a 35 s
        # identification for nothing; identify refuses a recording with missed slots
        kw: dict[str, Any] = {"max_lateness_s": None}
        if self.backend == "sim":  # a dry run: the simulated device on a simulated clock
            from ..analysis.identify import PacedSimClock
            kw["clock"] = PacedSimClock()
        self.progress(f"  {name}: {duration_s:.1f} s on {type(dev).__name__} -> {path.name}")
        try:
            s = run_system(cfg, dev, controller, sup, 1.5 * duration_s + 1.0, path,
                           n_ticks=n_ticks, realtime=True, handle_signals=True,
                           stall_timeout_s=STALL_TIMEOUT_S, **kw)
        except DeviceTimeout as exc:  # at open or warm-up, before the loop ran
            raise _HostStall(f"device_timeout: {exc}") from None
        if s["fault"] is not None or s["stop_reason"] != "completed":
            cause = getattr(getattr(sup, "fault", None), "cause", None)
            text = f"{s['stop_reason']}: {s['fault']}"
            if (cause == FaultCause.WATCHDOG
                    or s["stop_reason"] in ("fault:stalled", "fault:device_timeout")):
                raise _HostStall(text)
            raise CommissionError(f"{name}: the run ended early ({text}); the valves were "
                                  "set to neutral")
        return load_recording(path)

    # -- the steps -------------------------------------------------------------------
    def sensors(self) -> dict:
        """Rest 1 s held in place, then +pulse / -pulse on each axis in turn (0.2 s each)."""
        cfg = self.config
        ts = cfg.controller.control_period_s
        rest, pulse = int(round(1.0 / ts)), int(round(0.2 / ts))
        rec = self._run("sensors", _PulsedHold(cfg, rest, pulse),
                        (rest + 2 * cfg.n_axes * pulse + 10) * ts,
                        homed=bool(self.state.get("homing")))
        return _sensor_report(rec, cfg, rest, pulse)

    def homing(self) -> dict:
        cfg = self.config
        ts = cfg.controller.control_period_s
        half_s = cfg.cylinder.stroke_m / HOMING_SPEED_M_PER_S + 1.0
        half = int(round(half_s / ts))
        ctl = _Homing(cfg, half, HOMING_SPEED_M_PER_S, HOMING_FORCE_N)
        centre_s = 2.0
        rec = self._run("homing", ctl, 2 * half * ts + centre_s, homed=False,
                        max_force_n=3 * HOMING_FORCE_N)
        x = np.asarray(rec["encoder_position_m"])
        # one row per tick the controller ran (a slot the host missed has no row), so the
        # ends of the two phases are rows half and 2 half, whatever the loop's time says
        tail = int(round(0.3 / ts))
        hi = np.median(x[half - tail:half], axis=0)
        lo = np.median(x[2 * half - tail:2 * half], axis=0)
        stroke = hi - lo
        mid = (hi + lo) / 2
        if np.any(stroke < 0.5 * cfg.cylinder.stroke_m):
            raise CommissionError(
                f"homing: the travel found, {_mm(stroke)} mm, is less than half the "
                f"configured stroke {cfg.cylinder.stroke_m * 1e3:g} mm: an axis did not move "
                "(supply pressure off? valve or encoder wiring?); the rig file is unchanged")
        self.rig = self.rig.model_copy(update={"homing": HomingSection(
            position_offset_m=[float(v) for v in mid], stroke_found_m=[float(v) for v in stroke])})
        return {"position_offset_m": [float(v) for v in mid],
                "stroke_found_m": [float(v) for v in stroke],
                "end_position_m": (x[-1] - mid).tolist(),
                "upper_end_m": hi.tolist(), "lower_end_m": lo.tolist(),
                "configured_stroke_m": cfg.cylinder.stroke_m}

    def identify(self) -> dict:
        from ..analysis.identify import annotate_recording, apply_identified, identify

        cfg = self.config
        out: dict[str, Any] = {"axes": []}
        idents = []
        for axis in range(cfg.n_axes):
            kw = {k: v for k, v in (("amplitude_v", self.amplitude_v),
                                    ("sweep_s", self.sweep_s)) if v is not None}
            exc = Excitation(cfg, axis, **kw)
            name = f"identify_axis{axis}"
            self._run(name, exc, exc.duration_for_sweeps_s(1.0), homed=True)
            annotate_recording(self.out_dir / f"{name}.h5", exc.recording_attrs())
            ident = identify(load_recording(self.out_dir / f"{name}.h5"), axis=axis,
                             free_platform=True)
            idents.append(ident)
            out["axes"].append(_jsonable(ident.to_dict()))
        applied = apply_identified(cfg, idents[0])
        out["applied_from_axis"] = 0
        out["axes_agree"] = _axes_agree(idents)
        self.identified = applied
        return out

    def analyze(self) -> dict:
        from ..analysis.summary import analyze_config, recommend

        cfg = self._identified_or_fail("analyze")
        res = analyze_config(cfg, sweeps=False, zwidth=False)
        rec = recommend(cfg)
        c = cfg.controller.replace(
            q_time_constant_s=rec["q_time_constant_s"],
            mass_compensation_kg=rec["mass_compensation_kg"],
            damping_compensation_n_s_per_m=rec["damping_compensation_n_s_per_m"],
            max_stiffness_n_per_m=rec["max_stiffness_n_per_mm"] * 1e3)
        self.identified = cfg.replace(controller=c)
        res.pop("bode", None)
        return {"analysis": _jsonable(res), "recommendation": _jsonable(rec)}

    def check(self) -> dict:
        from ..experiments.detector import recording_stable
        from ..tissue import HalfSpace, Lump, Tissue
        from ..ui.guard import stiffness_guard

        cfg = self._identified_or_fail("check")
        guard = stiffness_guard(cfg)
        k = CHECK_WALL_FRACTION * guard.limit_n_per_m
        ts = cfg.controller.control_period_s
        # a wall 1 mm on the minus side of the origin, across x; the force step pushes
        # the platform into it
        wall = Tissue(lumps=(Lump(HalfSpace((-1e-3, 0.0), (1.0, 0.0)), k, 0.0,
                                  name="check wall"),), description="commissioning check")
        ctl = ForceController(cfg, tissue=wall)
        step_at_s, dur_s = 0.5, 3.0
        ref = np.zeros(cfg.n_axes)
        base = ctl.step

        def step(meas, _ref=None):  # the force step as the external reference
            ref[0] = -CHECK_FORCE_N if step.k * ts >= step_at_s else 0.0
            step.k += 1
            return base(meas, ref)

        step.k = 0
        ctl.step = step  # an instance attribute: the loop calls it like the method
        rec = self._run("check", ctl, dur_s, homed=True, cfg=cfg)
        rec = _on_device_time(rec)
        try:
            verdict = recording_stable(rec, range(cfg.n_axes), skip_s=step_at_s)
        except ValueError as exc:  # slots the device skipped too: no uniform time base
            raise CommissionError(f"check: cannot judge stability ({exc}: the device's "
                                  "own time stamps have gaps); re-run on a quieter host") \
                from None
        x = np.asarray(rec["encoder_position_m"])[:, 0]
        t = np.asarray(rec.time_s)
        settled = t >= dur_s - 1.0
        pen = float(-1e-3 - np.median(x[settled]))
        fg = np.asarray(rec["measured_force_n"])[:, 0]
        return {"wall_stiffness_n_per_m": k, "guard_n_per_m": guard.limit_n_per_m,
                "guard_source": guard.source, "force_step_n": CHECK_FORCE_N,
                "stable": bool(verdict.stable),
                "sustained_rms_m": float(verdict.sustained_rms_m),
                "penetration_m": pen,
                "felt_stiffness_n_per_m": CHECK_FORCE_N / pen if pen > 0 else None,
                "settled_force_n": float(np.median(fg[settled]))}

    def _identified_or_fail(self, step: str) -> DeviceConfig:
        if self.identified is None:
            raise CommissionError(f"{step}: needs the identified configuration; run the "
                                  "identify step first (palpsim commission --step identify)")
        return self.identified

    # -- records -------------------------------------------------------------------
    def save(self) -> list[Path]:
        """commission.json, rig.toml, config.toml (when identified) and report.md."""
        from .report import render_report

        self.out_dir.mkdir(parents=True, exist_ok=True)
        files = [self.out_dir / "commission.json", self.out_dir / "rig.toml",
                 self.out_dir / "report.md"]
        self.state["palpsim_version"] = __version__
        self.state["backend"] = self.backend
        files[0].write_text(json.dumps(self.state, indent=1, default=str))
        files[1].write_text(dumps_rig(self.rig))
        if self.identified is not None:
            (self.out_dir / "config.toml").write_text(dumps_config(self.identified))
            files.append(self.out_dir / "config.toml")
        files[2].write_text(render_report(self))
        return files


def run_steps(c: Commissioning, steps: list[str]) -> list[Path]:
    """Run ``steps`` in order, saving after each (a failed step leaves the earlier ones)."""
    for name in steps:
        if name not in STEPS:
            raise ParameterError(f"--step: unknown step {name!r} (known: {', '.join(STEPS)})")
    files: list[Path] = []
    for name in steps:
        c.progress(f"step {name}")
        try:
            c.state[name] = getattr(c, name)()
        except CommissionError as exc:
            c.state[name] = {"error": str(exc)}
            c.save()
            raise
        files = c.save()
    return files


# -- helpers ------------------------------------------------------------------------
def _on_device_time(rec):
    """The recording on the device's time stamps: a loop tick that came late (a missed
    slot on the host) is no gap in the plant's time when the device advances once per
    command, as the virtual rig and firmware in lock step do; a device that kept running
    shows the gap in its own time stamps, and the detector then refuses the record."""
    from dataclasses import replace

    if "device_time_s" not in rec:
        return rec
    t = np.asarray(rec["device_time_s"], float)
    return replace(rec, time_s=t - t[0] + float(rec.time_s[0]))


def _mm(a) -> str:
    return ", ".join(f"{v * 1e3:.1f}" for v in np.atleast_1d(a))


def _jsonable(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    if isinstance(d, (np.floating, float)):
        v = float(d)
        return v if math.isfinite(v) else None
    if isinstance(d, (np.integer,)):
        return int(d)
    if isinstance(d, np.ndarray):
        return _jsonable(d.tolist())
    return d


def _axes_agree(idents) -> dict[str, bool]:
    """Whether the 95 % intervals of every other axis overlap axis 0's, per parameter."""
    out = {}
    for name in ("time_constant_s", "gain_n_per_v", "velocity_gain_n_s_per_m"):
        a = getattr(idents[0], name)
        out[name] = all(abs(getattr(i, name).value - a.value)
                        <= getattr(i, name).ci95 + a.ci95 for i in idents[1:])
    return out


def _sensor_report(rec, cfg: DeviceConfig, rest: int, pulse: int) -> dict:
    """Offsets and noise at rest; responses to the pulses; the accelerometer's axis."""
    ts = cfg.controller.control_period_s
    n = cfg.n_axes
    chans = ("head_pressure_pa", "rod_pressure_pa", "encoder_position_m",
             "accelerometer_m_per_s2", "force_sensor_n")
    rest_sl = slice(rest // 4, rest)  # the first quarter settles
    out: dict[str, Any] = {"rest": {}, "axes": []}
    for ch in chans:
        a = np.asarray(rec[ch], float)
        out["rest"][ch] = {"mean": np.nanmean(a[rest_sl], axis=0).tolist()
                           if np.isfinite(a[rest_sl]).any() else None,
                           "std": np.nanstd(a[rest_sl], axis=0).tolist()
                           if np.isfinite(a[rest_sl]).any() else None}
    fg = np.asarray(rec["measured_force_n"], float)
    x = np.asarray(rec["encoder_position_m"], float)
    acc = np.asarray(rec["accelerometer_m_per_s2"], float)
    xdd = np.gradient(np.gradient(x, ts, axis=0), ts, axis=0)
    for axis in range(n):
        s0 = rest + 2 * pulse * axis
        up, down = slice(s0, s0 + pulse), slice(s0 + pulse, s0 + 2 * pulse)
        d_fg = float(np.mean(fg[up, axis]) - np.mean(fg[down, axis]))
        d_x = float(x[s0 + pulse // 2, axis] - x[s0, axis])
        win = slice(s0, s0 + 2 * pulse + 10)
        corr = [float(np.corrcoef(acc[win, j], xdd[win, axis])[0, 1])
                if np.std(acc[win, j]) > 0 and np.std(xdd[win, axis]) > 0 else float("nan")
                for j in range(n)]
        best = int(np.nanargmax(np.abs(corr))) if np.isfinite(corr).any() else None
        out["axes"].append({
            "axis": axis, "force_rise_on_positive_pulse_n": d_fg, "force_sign_ok": d_fg > 0,
            "position_change_on_positive_pulse_m": d_x, "position_sign_ok": d_x > 0,
            "accelerometer_correlation": corr, "accelerometer_channel": best,
            "accelerometer_sign_ok": bool(best is not None and corr[best] > 0),
            "accelerometer_axis_ok": best == axis})
    p = np.asarray(rec["head_pressure_pa"], float)
    out["pressures_in_range"] = bool(np.all((p > 0.5 * cfg.pneumatic.atmospheric_pressure_pa)
                                            & (p < cfg.sensors.pressure_max_pa)))
    out["force_sensor_fitted"] = bool(np.isfinite(np.asarray(rec["force_sensor_n"])).any())
    return out

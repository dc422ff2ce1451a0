"""One trainer session: the runtime's closed loop in a background thread, read through its bus.

The haptic loop is :class:`palpsim.runtime.ControlLoop` (fixed rate, absolute
deadlines, safety supervisor, state bus) driving the simulated device and the
force controller. The browser never steps physics: it posts requests into
latest-value mailboxes (finger intent, tissue, recorder) and the loop applies
them at the start of its next tick, from its own thread, through the
``reference`` hook. Viewers read the seqlock state bus: the loop never waits
for them.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..analysis.rendering import with_method
from ..exam.cases import Workspace, validate_case
from ..params import RENDERING_METHODS, ParameterError
from ..runtime import ControlLoop, Recorder, StateBus
from ..runtime.control_loop import bus_layout, recorder_channels
from ..runtime.rtcheck import PRIME_LEAD_S
from .guard import StiffnessGuard, stiffness_guard

if TYPE_CHECKING:
    from ..assemble import System

__all__ = ["TrainerSession"]

_EDGE_MARGIN_M = 2e-3  # the finger intent stays this far inside the supervisor's soft limit
FINGER_MAX_SPEED_M_PER_S = 0.05
"""Fastest the simulated finger's intent follows the pointer (m/s). A mouse can jump
across the workspace in one event, a finger cannot: palpation strokes run at a few
cm/s. With the preset's light finger (5 N s/m) an instant jump of the intent to the
edge overshoots the soft limit by about 1 mm (measured: a jump to 20 mm peaked at
23.04 mm); at this speed the overshoot of the finger-platform mode (about
v / w_n = 0.05 / 37 = 1.4 mm at most) stays inside the 2 mm edge margin."""
_PRESS_RAMP_M = 5e-3  # pressing force fades in over this distance from the intent
# (a shorter ramp is a stiff spring near the intent and makes the finger chatter)
LIFT_M = 2e-3  # 3 axes: with no press the finger rests this far above the skin


class _SwitchableRecorder:
    """The recorder the loop always writes to; forwards rows to a real one when attached.

    ``ControlLoop`` binds its recorder's buffers when a run starts; this
    one-row stand-in lets recording start and stop without restarting the
    loop. Attaching and detaching happen in the loop thread (see
    ``TrainerSession._apply_mail``).
    """

    def __init__(self, channels: dict[str, tuple[tuple, str]]) -> None:
        self.channels = {"time_s": ((), "s"), **channels}
        self._buf = {k: np.full((1, *shape), np.nan) for k, (shape, _) in
                     self.channels.items()}
        self.active: Recorder | None = None
        self._pairs: list[tuple[np.ndarray, np.ndarray]] = []

    def attach(self, rec: Recorder | None) -> None:
        self.active = rec
        self._pairs = [] if rec is None else [(rec.buffer(k), b) for k, b in self._buf.items()]

    def buffer(self, name: str) -> np.ndarray:
        return self._buf[name]

    def begin_row(self) -> int:
        return 0

    def end_row(self) -> None:
        rec = self.active
        if rec is None:
            return
        r = rec.begin_row()
        for dst, src in self._pairs:
            dst[r] = src[0]
        rec.end_row()

    def flush(self) -> None:
        if self.active is not None:
            self.active.flush()


class TrainerSession:
    """The shared closed-loop session of the browser trainer.

    Parameters
    ----------
    system : palpsim.assemble.System
        The simulated device, controller and supervisor, wired by the caller
        (:func:`palpsim.assemble.sim_system`); ``system.config``'s
        ``controller.control_period_s`` sets the loop rate.
    tissue : palpsim.tissue.Tissue or None
        The case rendered at start.
    start_position_m : sequence of float, optional
        Initial platform and finger position (m); default ``[0, -0.018]``,
        outside the paper's central lump.
    max_lateness_s : float or None
        Lateness watchdog of the loop (s); off by default for the simulated
        device (a late slot is skipped, never caught up in a burst).
    history_s : float
        Seconds of decimated history kept on the bus for plots.
    stall_timeout_s : float or None
        Stall watchdog of the loop (s; see ``ControlLoop``): set for a rig, where a
        blocked device call must still end in the safe state.

    Attributes
    ----------
    finger_mass_kg, finger_stiffness_n_per_m, finger_damping_n_s_per_m : float
        The virtual finger: exactly ``config.operator.finger_*`` (no override).
    guard : StiffnessGuard
        The stiffness guard of ``config`` (:func:`palpsim.ui.guard.stiffness_guard`,
        computed once here); every case is checked against it.

    Notes
    -----
    Thread model: the loop thread is the bus's single writer; every other
    method is called from the server's threads and only writes mailboxes
    (single attribute assignments, atomic under the GIL).
    """

    def __init__(self, system: System, tissue=None, *,
                 start_position_m=(0.0, -0.018), max_lateness_s: float | None = None,
                 history_s: float = 10.0, stall_timeout_s: float | None = None) -> None:
        config = system.config
        self.config = config
        self.n_axes = config.n_axes
        self.period_s = config.controller.control_period_s
        self.guard: StiffnessGuard = stiffness_guard(config)
        self._guards = {config.rendering.method: self.guard}
        self.half_range_m = config.cylinder.stroke_m / 2.0
        self.max_lateness_s = max_lateness_s
        op = config.operator
        self.finger_mass_kg = float(op.finger_mass_kg)  # in the plant constants of the device
        self.finger_stiffness_n_per_m = float(op.finger_stiffness_n_per_m)
        self.finger_damping_n_s_per_m = float(op.finger_damping_n_s_per_m)
        # wired by the caller (palpsim.assemble): a SimDevice, whose simulated finger the
        # pointer moves (set_intent) and which restarts at the start point (reset); or a
        # rig, where the finger is the trainee's own and the pointer moves nothing
        self.device = system.device
        self.simulated_finger = all(callable(getattr(system.device, m, None))
                                    for m in ("set_intent", "reset"))
        self.stall_timeout_s = stall_timeout_s
        self.controller = system.controller
        self.supervisor = system.supervisor
        self.finger_limit_m = max(1e-3, self.supervisor.limits.soft_limit_m - _EDGE_MARGIN_M)
        self.start_position_m = np.zeros(self.n_axes)
        self.start_position_m[:2] = self._clamp(np.asarray(start_position_m, float)[:2])
        self.workspace = Workspace(self.supervisor.limits.soft_limit_m,
                                   (float(self.start_position_m[0]),
                                    float(self.start_position_m[1])))
        self._depth = 0.0  # 3 axes: intended press depth below the skin (m)
        if self.n_axes == 3:
            self.start_position_m[2] = LIFT_M
        decim = max(1, round(0.01 / self.period_s))
        self.bus = StateBus(bus_layout(self.n_axes), history=int(history_s / 0.01),
                            history_decimation=decim)
        self._recorder = self._switchable_recorder()
        self.tissue = None
        # mailboxes: written by viewers, applied by the loop thread
        self._finger = (float(self.start_position_m[0]), float(self.start_position_m[1]), 0.0)
        self._applied_finger: tuple | None = None
        self._tissue_req: Any = None
        self._tissue_applied: Any = None
        self._rendering_req: Any = None
        self._rendering_applied: Any = None
        self._rec_req: Recorder | None = None
        self._rec_path: Path | None = None
        self._intent = np.zeros(self.n_axes)
        self._press = np.zeros(self.n_axes)
        self._lock = threading.Lock()  # serialises viewer-side requests, never taken by the loop
        self._holder: str | None = None  # the exam that holds the case and the rendering
        self._thread: threading.Thread | None = None
        self._loop: ControlLoop | None = None
        self.stats = None
        self.fault: str | None = None
        self.runs = 0
        if tissue is not None:
            self.set_tissue(tissue)
            self._apply_tissue()

    # -- lifecycle ----------------------------------------------------------------
    def start(self) -> None:
        """Start (or restart after a fault) the loop thread."""
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                return
            self.fault = None
            self.stats = None
            # the jump and watchdog references restart with the loop, faulted or not: the
            # simulated device returns to the start point, a move no encoder makes in a tick
            self.supervisor.reset_fault()
            if self.simulated_finger:
                self.device.reset(self.start_position_m)
            self._finger = (float(self.start_position_m[0]), float(self.start_position_m[1]),
                            0.0)
            self._applied_finger = None
            self._intent[:2] = self.start_position_m[:2]
            if self.simulated_finger:
                self.device.set_intent(position_m=self.start_position_m,
                                       stiffness_n_per_m=self.finger_stiffness_n_per_m,
                                       damping_n_s_per_m=self.finger_damping_n_s_per_m)
            self.supervisor.open()
            self._loop = ControlLoop(self.device, self.controller, period_s=self.period_s,
                                     supervisor=self.supervisor, recorder=self._recorder,
                                     bus=self.bus, reference=self._apply_mail,
                                     max_lateness_s=self.max_lateness_s,
                                     handle_signals=False, stall_timeout_s=self.stall_timeout_s,
                                     prime_lead_s=PRIME_LEAD_S)
            self._loop.warm_up()
            self._thread = threading.Thread(target=self._run, name="palpsim-haptic-loop",
                                            daemon=True)
            self.runs += 1
            self._thread.start()

    def _run(self) -> None:
        try:
            self.stats = self._loop.run(duration_s=1e7)
            if self.stats.fault:
                self.fault = self.stats.fault
        except BaseException as exc:  # noqa: BLE001 - reported to the viewers
            self.fault = f"{type(exc).__name__}: {exc}"
        finally:
            self._recorder.attach(None)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the loop (device left in the safe state) and close any recording."""
        if self._loop is not None:
            self._loop.stop("stopped")
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.stop_recording()

    def collect_garbage(self) -> None:
        """Young-generation GC pass, called by the server.

        ``FixedRateLoop`` disables the collector process-wide while it runs
        (no collection pauses inside a tick). In a long-lived server the
        young generations are collected here instead, from a viewer thread.
        """
        if not gc.isenabled():
            gc.collect(1)

    @property
    def stiffness_limit_n_per_m(self) -> float:
        """The stiffness guard in force (N/m): ``guard.limit_n_per_m``."""
        return self.guard.limit_n_per_m

    # -- requests from viewers ------------------------------------------------------
    def _clamp(self, xy: np.ndarray) -> np.ndarray:
        lim = getattr(self, "finger_limit_m", self.half_range_m)
        return np.clip(xy, -lim, lim)

    def set_finger(self, position_m, press_force_n: float | None = None,
                   press_depth_m: float | None = None) -> tuple[float, float]:
        """Intended finger position (m, x-y, clamped inside the soft limit), pressing force
        (N, in the plane) and, with 3 axes, the intended press depth below the skin (m).

        Returns
        -------
        (x_m, y_m) : the clamped intent actually used.
        """
        x, y = (float(v) for v in position_m)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ParameterError("finger position must be finite")
        press = self._finger[2] if press_force_n is None else float(press_force_n)
        if not (math.isfinite(press) and press >= 0.0):
            raise ParameterError("press_force_n must be finite and >= 0")
        if press_depth_m is not None:
            d = float(press_depth_m)
            if not (math.isfinite(d) and 0.0 <= d <= 0.02):
                raise ParameterError("press_depth_m must be within 0 and 0.02 m")
            if self.n_axes != 3:
                raise ParameterError("press_depth_m needs the z axis (palpsim serve --axes 3)")
            self._depth = d
        cx, cy = self._clamp(np.array([x, y]))
        self._finger = (float(cx), float(cy), press)
        return float(cx), float(cy)

    @property
    def surface_z_m(self) -> float:
        """Height of the skin (m): the bed's surface, or z = 0 without a bed."""
        bed = getattr(self.tissue, "bed", None)
        return bed.surface_z_m if bed is not None else 0.0

    def hold(self, holder: str) -> None:
        """Fix the case and the rendering for ``holder`` (an exam's key): until
        :meth:`release`, :meth:`set_tissue` and :meth:`set_rendering` refuse every other
        caller, whatever it was allowed when it asked (a slow validation that ends
        during the exam lands nothing)."""
        with self._lock:
            if self._holder is not None and self._holder != holder:
                raise ParameterError("an exam is running; one exam at a time on this device")
            self._holder = holder

    def release(self, holder: str) -> None:
        with self._lock:
            if self._holder == holder:
                self._holder = None

    @property
    def held(self) -> bool:
        return self._holder is not None

    def _check_holder(self, holder: str | None, what: str) -> None:
        if self._holder is not None and holder != self._holder:
            raise ParameterError(f"{what}: an exam is running; the device's case and "
                                 "settings stay fixed until it ends")

    def check_tissue(self, tissue) -> None:
        """Whether this device would take ``tissue`` (raises ParameterError with why),
        without taking it: the stiffness guard :attr:`guard` (every Kn, Kt and soft-region
        Kn; the message gives the limit and why), the workspace, and that no lump can
        drive the loop into a fault (:func:`palpsim.exam.cases.validate_case`: a round
        lump's edge stays clear of the stroke's soft limit, no lump covers the start point
        a restart returns to)."""
        self.guard.check(tissue)
        tissue.validate_workspace(self.half_range_m, self.n_axes)
        validate_case(tissue, self.workspace)

    def set_tissue(self, tissue, *, holder: str | None = None) -> None:
        """Validate a case against this device (:meth:`check_tissue`; raises
        ParameterError) and queue it for the loop. A refused case changes nothing: the
        loop keeps rendering the previous one. While an exam holds the device
        (:meth:`hold`) only its ``holder`` changes the case.
        """
        with self._lock:  # not between a method switch's check and its new guard
            self._check_holder(holder, "case")
            if tissue is not None:
                self.check_tissue(tissue)
            self.tissue = tissue
            self._tissue_req = tissue
        if not self.running:
            self._apply_tissue()

    def set_rendering(self, method: str) -> StiffnessGuard:
        """Switch the rendering method (one of ``params.RENDERING_METHODS``, the
        configuration's other ``[rendering]`` values kept); returns the new guard.

        The guard of the new method (:meth:`guard_for`) is checked first (raises
        ParameterError, and changes nothing, if the case in use is above it: the message
        names the limit); the loop thread then writes the controller's constants between
        two ticks."""
        if not callable(getattr(self.controller, "set_rendering", None)):
            raise ParameterError(f"rendering: {type(self.controller).__name__} cannot switch "
                                 "its rendering method")
        guard = self.guard_for(method)
        with self._lock:
            self._check_holder(None, "rendering")
            cfg = with_method(self.config, method)
            if self.tissue is not None:
                try:
                    guard.check(self.tissue)
                except ParameterError as exc:
                    raise ParameterError(f"rendering {method!r} refused for the case in use: "
                                         f"{str(exc).removeprefix('case refused: ')}") from None
            self.config, self.guard = cfg, guard
            self._rendering_req = cfg.rendering
            if not self.running:
                self._apply_rendering()
            return guard

    def guard_for(self, method: str) -> StiffnessGuard:
        """The stiffness guard of this configuration with rendering ``method`` (computed
        once, then kept: :meth:`precompute_guards` computes them all before the loop
        runs, so that a switch does not run an analysis beside the haptic loop)."""
        if method not in self._guards:
            self._guards[method] = stiffness_guard(with_method(self.config, method))
        return self._guards[method]

    def precompute_guards(self) -> None:
        """The guard of every rendering method (a linear analysis each; for ``passivity``
        a bisection on the simulator, a few seconds)."""
        for m in RENDERING_METHODS:
            self.guard_for(m)

    def _apply_rendering(self) -> None:
        req = self._rendering_req
        if req is not None:
            self.controller.set_rendering(req)
        self._rendering_applied = req

    def start_recording(self, path: str | Path, attrs: dict | None = None) -> Path:
        """Record every loop tick to an HDF5 file (``palpsim.runtime.Recorder`` format),
        with the case in use (``case_toml``) and ``attrs`` as file attributes."""
        from ..tissue import Tissue, dumps_tissue

        case = dumps_tissue(self.tissue if self.tissue is not None else Tissue())
        with self._lock:
            if self._rec_req is not None:
                raise ParameterError(f"already recording to {self._rec_path}")
            p = Path(path)
            p.parent.mkdir(parents=True, exist_ok=True)
            rec = Recorder(p, {k: v for k, v in self._recorder.channels.items()
                               if k != "time_s"}, sample_period_s=self.period_s,
                           config=self.config,
                           attrs={"device": type(self.device).__name__,
                                  "controller": type(self.controller).__name__,
                                  "source": "palpsim serve", "case_toml": case,
                                  **(attrs or {})})
            self._rec_path = p
            self._rec_req = rec
            if not self.running:
                self._recorder.attach(rec)
            return p

    def stop_recording(self, timeout_s: float = 1.0,
                       final_attrs: dict | None = None) -> Path | None:
        """Detach the recorder (in the loop thread), then flush and close it here, adding
        ``final_attrs`` to the file."""
        with self._lock:
            rec, path = self._rec_req, self._rec_path
            if rec is None:
                return None
            self._rec_req = None
            t_end = time.monotonic() + timeout_s
            while self._recorder.active is rec and self.running and time.monotonic() < t_end:
                time.sleep(self.period_s)
            if self._recorder.active is rec:
                self._recorder.attach(None)
            rec.close(final_attrs)
            self._rec_path = None
            return path

    @property
    def recording_path(self) -> Path | None:
        return self._rec_path

    # -- the loop-thread hook -------------------------------------------------------
    def _switchable_recorder(self) -> _SwitchableRecorder:
        """The loop's channels, and what the trainee asks for (written by _apply_mail)."""
        trainee = {"finger_intent_m": ((2,), "m"), "press_force_n": ((), "N")}
        if self.n_axes == 3:
            trainee["press_depth_m"] = ((), "m")
        rec = _SwitchableRecorder({**recorder_channels(self.n_axes, self.controller),
                                   **trainee})
        self._rb_intent = rec.buffer("finger_intent_m")
        self._rb_press = rec.buffer("press_force_n")
        self._rb_depth = rec.buffer("press_depth_m") if self.n_axes == 3 else None
        return rec

    def _apply_tissue(self) -> None:
        req = self._tissue_req
        try:
            self.controller.set_tissue(req)
        except ParameterError as exc:  # validated before queuing; keep the old case
            self.fault = f"tissue rejected in the loop: {exc}"
        self._tissue_applied = req

    def _apply_mail(self, t_s: float, ref: np.ndarray) -> None:
        """``ControlLoop`` reference hook: apply viewer requests, fr_ext = 0."""
        if self._tissue_req is not self._tissue_applied:
            self._apply_tissue()
        if self._rendering_req is not self._rendering_applied:
            self._apply_rendering()
        rec = self._rec_req
        if rec is not self._recorder.active:
            self._recorder.attach(rec)
        f = self._finger
        self._rb_intent[0, 0], self._rb_intent[0, 1] = f[0], f[1]
        self._rb_press[0] = f[2]
        if self._rb_depth is not None:
            self._rb_depth[0] = self._depth
        if f is not self._applied_finger:
            # the intent moves toward the pointer at FINGER_MAX_SPEED_M_PER_S at most
            dx, dy = f[0] - self._intent[0], f[1] - self._intent[1]
            d = math.hypot(dx, dy)
            step = FINGER_MAX_SPEED_M_PER_S * self.period_s
            if d <= step:
                self._intent[0], self._intent[1] = f[0], f[1]
                self._applied_finger = f
            else:
                self._intent[0] += dx * step / d
                self._intent[1] += dy * step / d
        press = f[2]
        if press > 0.0:
            # the finger pushes toward its intent with up to press_force_n, fading in
            # over the last few millimetres so it rests without chatter at the intent
            pos = self.bus.field("position_m")
            dx, dy = f[0] - pos[0], f[1] - pos[1]
            d = math.hypot(dx, dy)
            s = press * min(1.0, d / _PRESS_RAMP_M) / d if d > 0.0 else 0.0
            self._press[0], self._press[1] = s * dx, s * dy
        else:
            self._press[:] = 0.0
        if self.n_axes == 3:  # press to the intended depth, or rest just above the skin
            d = self._depth
            self._intent[2] = self.surface_z_m - d if d > 0.0 else self.surface_z_m + LIFT_M
        if self.simulated_finger:
            self.device.set_intent(position_m=self._intent, force_n=self._press)
        ref[:] = 0.0

    # -- reading ------------------------------------------------------------------
    @property
    def intent_position_m(self) -> np.ndarray:
        """Where the trainee means the finger to be (x, y; m): the last request, clamped."""
        return np.array(self._finger[:2])

    def snapshot(self) -> dict[str, Any] | None:
        """A consistent copy of the latest loop state plus the session's own fields."""
        s = self.bus.read()
        if s is None:
            return None
        s["intent_position_m"] = np.array(self._finger[:2])
        s["press_force_n"] = self._finger[2]
        if self.n_axes == 3:
            bed = getattr(self.tissue, "bed", None)
            depth = self.surface_z_m - float(s["position_m"][2])
            s["press_depth_m"] = self._depth
            s["indentation_m"] = max(depth, 0.0)
            s["pressure_level"] = bed.level(depth) if bed is not None else "none"
        return s

    def history(self) -> dict[str, np.ndarray]:
        return self.bus.history()

"""Excitation: the open-loop identification signal for a rig, as a controller.

It runs where the :class:`palpsim.control.ForceController` runs (the real-time
loop's controller contract ``step(meas, force_reference_n) -> Command``,
``reset()``, ``force_n``), so the same loop, supervisor and recorder that drive
the rig record the identification test that ``palpsim identify`` fits.

Signal (per tick k, t = k * control_period_s; nothing here reads a clock)::

    u = null + u_hold + w(t) * chirp(t)            on the excited axis
    u = null + u_hold                              on every other axis
    chirp(t) = amplitude_v cos(phase(t - settle_s)),  w: 0 -> 1 over fade_s
    u_hold = -(kp e + I),  I += ki e Ts,  e = x - x_hold    (position-holding PI)

clipped to ``null +- limit_v`` and quantised by the D/A (the recorded command is
what the valve gets). The chirp is a logarithmic sweep, up then down and
repeated, between ``start_frequency_hz`` and ``stop_frequency_hz``.

Why a chirp and not a PRBS: its power stays in the band Eq. (1) is fitted in
(``identify`` filters at 1.25 x the stop frequency); a PRBS spreads its power up
to Nyquist, where the zero-order hold's aliased images and the spool dominate
and the fit filter throws it away. Its peak equals its amplitude (crest factor
sqrt 2), so a small amplitude keeps the chamber near the linearisation point,
and a logarithmic sweep spends equal time per decade.

Why cosine phase: a free platform integrates the command (x ~ g int u dt); a
cosine faded in over one period of the slowest frequency integrates to zero,
where a sine leaves the platform g A / w0 off centre, and Tp grows with the
chamber volume, 2 % per mm on the preset.

Phases: for ``settle_s`` there is no chirp and the PI runs at the fast
``capture_bandwidth_hz``: its integrator finds the valve null (on a rig the null
is not known; ``null_voltage_v`` is only the starting guess: the preset's null is
40 mV below its 5 V neutral) and brings a free platform to ``hold_position_m``.
Over the next ``fade_s`` the chirp fades in (raised cosine) while the PI slows to
``hold_bandwidth_hz``, well below the chirp's lowest frequency, so that it keeps
the platform near mid-stroke without cancelling the excitation. The PI gains come
from the configuration's own linearised plant (a free platform: x / u = g / s
below the force-dynamics corner, g = Kp / (Kv + b)); a rig whose gain differs by
a factor r gets r times the bandwidths.

The defaults, measured on the simulated device (preset, free platform): the
capture finds the null to 0.1 mV; during the chirp the platform stays within
-1.4 to +4.1 mm; ``identify(rec, free_platform=True)`` gives Kp/Tp to +-0.7 %
(5 ms) / +-0.3 % (1 ms) and Tp, Kp, Kv to +-15 % / +-7 %, the linearisation
inside the intervals. Larger or slower chirps leave the linear range: 10 mV from
0.5 Hz swung the platform to 14 mm and put Tp 7 % low, 3 sigma.
"""

from __future__ import annotations

import math

import numpy as np

from ..layout import HEAD_PRESSURE, POSITION, ROD_PRESSURE
from ..messages import Command, Measurement
from ..params import DeviceConfig
from ..params._base import check
from ..plant.hifi import piston_force_n
from ..plant.sensors import dac_output_v

__all__ = ["Excitation", "log_sweep_phase_rad"]


def log_sweep_phase_rad(t_s, start_frequency_hz: float, stop_frequency_hz: float,
                        sweep_s: float):
    """Phase (rad) of a logarithmic sweep from f0 to f1 in ``sweep_s``, then back down
    to f0 in ``sweep_s``, repeated; continuous in phase and frequency; phase 0 at t = 0.

    Notes
    -----
    Up-sweep: f(t) = f0 r^(t/T), r = f1/f0, phase 2 pi f0 T (r^(t/T) - 1) / ln r.
    The down-sweep mirrors it, so one up-and-down cycle advances the phase by twice
    the up-sweep's; the phase is kept modulo 2 pi per cycle (float precision).
    """
    t = np.asarray(t_s, dtype=float)
    f0, big_t = start_frequency_hz, sweep_s
    lr = math.log(stop_frequency_hz / f0)
    up = 2.0 * math.pi * f0 * big_t / lr * (math.exp(lr) - 1.0)  # phase of one up-sweep
    cyc = np.floor(t / (2.0 * big_t))
    tau = t - cyc * 2.0 * big_t
    rise = 2.0 * math.pi * f0 * big_t / lr * (np.exp(lr * np.minimum(tau, big_t) / big_t) - 1.0)
    fall = up - 2.0 * math.pi * f0 * big_t / lr * (
        np.exp(lr * np.clip(2.0 * big_t - tau, 0.0, big_t) / big_t) - 1.0)
    ph = np.where(tau <= big_t, rise, up + fall)
    return np.mod(cyc * (2.0 * up), 2.0 * math.pi) + ph


class Excitation:
    """Open-loop chirp on one axis with a slow position hold on every axis.

    Parameters
    ----------
    config : DeviceConfig
        The rig's configuration: control period, D/A, piston areas (for
        :attr:`force_n`), valve neutral voltage and the linearised plant the hold
        loop's gains are computed from.
    axis : int
        The excited axis.
    amplitude_v : float
        Chirp amplitude (V) around the null: 6 mV is 2.5 steps of a 12-bit 0-10 V
        D/A and Kp u ~ 2 N on the preset. Small on purpose: the fit is of the plant
        linearised at the null and mid-stroke.
    start_frequency_hz, stop_frequency_hz : float
        Sweep band (Hz). The start sits near the force-dynamics corner 1 / (2 pi Tp)
        (0.7 Hz for the preset's Tp = 0.23 s at the null): lower frequencies move a
        free platform further (x ~ g A / w) for little information. The stop is at
        most a tenth of the control rate: the held command's aliased images in the
        measured force grow with f / fs and are not in Eq. (2) (a 30 Hz stop at 5 ms
        put m 2 % low).
    sweep_s : float
        Duration of one up (or down) sweep (s).
    settle_s : float
        Capture phase before the chirp (s): no chirp, fast PI.
    fade_s : float
        Chirp fade-in and PI slow-down after ``settle_s`` (s); default one period
        of ``start_frequency_hz``.
    hold_bandwidth_hz : float
        Position-hold loop crossover during the chirp (Hz); at most a third of
        ``start_frequency_hz``.
    capture_bandwidth_hz : float
        Position-hold loop crossover during ``settle_s`` (Hz).
    null_voltage_v : float, optional
        Starting guess of the valve null (V); default the valve's neutral voltage.
    limit_v : float
        The command stays within ``null_voltage_v +- limit_v`` (V); the integrator
        (the null it finds) too.
    hold_position_m : float
        Position the hold loop keeps (m, 0 = mid-stroke).

    Notes
    -----
    Pure: time is the tick count times ``control_period_s``; :meth:`reset` starts
    over. :attr:`force_n` is the generation force from the pressure sensors,
    fg = p1 A1 - p2 A2 - p_atm A_rod (:func:`palpsim.plant.hifi.piston_force_n`,
    as the ForceController computes it), so the loop records ``measured_force_n``.
    """

    def __init__(self, config: DeviceConfig, axis: int = 0, *, amplitude_v: float = 0.006,
                 start_frequency_hz: float = 1.0, stop_frequency_hz: float = 20.0,
                 sweep_s: float = 30.0, settle_s: float = 4.0, fade_s: float | None = None,
                 hold_bandwidth_hz: float = 0.3, capture_bandwidth_hz: float = 1.5,
                 null_voltage_v: float | None = None, limit_v: float = 0.2,
                 hold_position_m: float = 0.0) -> None:
        n = config.n_axes
        ts = config.controller.control_period_s
        dac = config.dac
        check("axis", axis, ge=0, lt=n, integer=True)
        check("stop_frequency_hz", stop_frequency_hz, gt=0.0, le=0.1 / ts * (1.0 + 1e-9))
        check("start_frequency_hz", start_frequency_hz, gt=0.0, lt=stop_frequency_hz)
        check("sweep_s", sweep_s, gt=0.0, le=3600.0)
        check("settle_s", settle_s, ge=0.0, le=600.0)
        fade_s = 1.0 / start_frequency_hz if fade_s is None else fade_s
        check("fade_s", fade_s, ge=0.0, le=600.0)
        # "well below": at most a third (with a little slack for 0.3 / 3 in floating point)
        check("hold_bandwidth_hz", hold_bandwidth_hz, gt=0.0,
              le=start_frequency_hz / 3.0 * (1.0 + 1e-9))
        check("capture_bandwidth_hz", capture_bandwidth_hz, ge=hold_bandwidth_hz,
              le=0.05 / ts)
        null = config.valve.neutral_voltage_v if null_voltage_v is None else null_voltage_v
        check("null_voltage_v", null, gt=dac.min_voltage_v, lt=dac.max_voltage_v)
        check("limit_v", limit_v, gt=0.0,
              le=min(null - dac.min_voltage_v, dac.max_voltage_v - null))
        check("amplitude_v", amplitude_v, gt=0.0, le=limit_v)
        half = config.cylinder.stroke_m / 2.0
        check("hold_position_m", hold_position_m, gt=-0.5 * half, lt=0.5 * half)
        self.config = config
        self.n_axes = n
        self.axis = int(axis)
        self.period_s = ts
        self.amplitude_v = float(amplitude_v)
        self.start_frequency_hz = float(start_frequency_hz)
        self.stop_frequency_hz = float(stop_frequency_hz)
        self.sweep_s = float(sweep_s)
        self.settle_s = float(settle_s)
        self.fade_s = float(fade_s)
        self.hold_bandwidth_hz = float(hold_bandwidth_hz)
        self.capture_bandwidth_hz = float(capture_bandwidth_hz)
        self.null_voltage_v = float(null)
        self.limit_v = float(limit_v)
        self.hold_position_m = float(hold_position_m)
        # hold-loop gains for the free-platform plant x/u = g/s: crossover wc with
        # kp = wc / g and the PI zero at wc / 4 (about 75 deg of phase margin from the PI)
        g = self.velocity_gain_m_per_s_v(config)
        self._kp = tuple(2.0 * math.pi * f / g for f in (capture_bandwidth_hz, hold_bandwidth_hz))
        self._ki = tuple(k * 2.0 * math.pi * f / 4.0
                         for k, f in zip(self._kp, (capture_bandwidth_hz, hold_bandwidth_hz)))
        cy, pn = config.cylinder, config.pneumatic
        self._areas = (cy.head_area_m2, cy.annulus_area_m2, pn.atmospheric_pressure_pa,
                       cy.rod_area_m2)
        self._dac = (dac.min_voltage_v, dac.max_voltage_v, dac.lsb_v, 1.0 / dac.lsb_v)
        self._force = np.zeros(n)
        self._integral_v = np.zeros(n)
        self._cmd = Command(np.full(n, self.null_voltage_v))
        self._safe = Command.safe(n, config.valve.neutral_voltage_v)
        self._k = 0

    @staticmethod
    def velocity_gain_m_per_s_v(config: DeviceConfig) -> float:
        """g = Kp / (Kv + b) (m/s per V): a free platform's velocity per volt off the
        null, below the force-dynamics corner (Eq. 1-2 at steady state)."""
        from ..plant.linearize import linearize

        lin = linearize(config)
        return lin.gain_n_per_v / (lin.velocity_gain_n_s_per_m
                                   + config.mechanics.viscous_damping_n_s_per_m)

    # ---- controller contract
    def reset(self) -> None:
        """Start over: tick 0, the integrators (the null found) cleared."""
        self._k = 0
        self._integral_v[:] = 0.0
        self._force[:] = 0.0

    def step(self, meas: Measurement, force_reference_n: np.ndarray | None = None) -> Command:
        """One control period: the command for the measurement ``meas`` (the force
        reference is ignored: the test is open loop). Returns the excitation's own
        :class:`Command`, overwritten on the next step."""
        t = self._k * self.period_s
        self._k += 1
        d = meas.data
        a1, a2, patm, ar = self._areas
        self._force[:] = piston_force_n(d[HEAD_PRESSURE], d[ROD_PRESSURE], a1, a2, patm, ar)
        w = self.blend(t)
        kp = self._kp[0] + (self._kp[1] - self._kp[0]) * w
        ki = self._ki[0] + (self._ki[1] - self._ki[0]) * w
        chirp = 0.0
        if w > 0.0:
            tc = t - self.settle_s
            chirp = w * self.amplitude_v * math.cos(float(log_sweep_phase_rad(
                tc, self.start_frequency_hz, self.stop_frequency_hz, self.sweep_s)))
        lim = self.limit_v
        vmin, vmax, lsb, inv_lsb = self._dac
        out = self._cmd.valve_voltage_v
        for ax in range(self.n_axes):
            e = float(d[POSITION, ax]) - self.hold_position_m
            if not math.isfinite(e):  # no position: hold the null found so far
                e = 0.0
            i = min(max(self._integral_v[ax] + ki * e * self.period_s, -lim), lim)
            self._integral_v[ax] = i
            du = -(kp * e + i) + (chirp if ax == self.axis else 0.0)
            du = min(max(du, -lim), lim)
            out[ax] = dac_output_v(self.null_voltage_v + du, vmin, vmax, lsb, inv_lsb)
        return self._cmd

    def safe_command(self) -> Command:
        return self._safe

    @property
    def force_n(self) -> np.ndarray:
        """Generation force from the pressure sensors at the last step (N)."""
        return self._force

    # ---- what the test did
    def blend(self, t_s: float) -> float:
        """0 during the capture, a raised cosine to 1 over ``fade_s``, then 1."""
        if t_s < self.settle_s:
            return 0.0
        if self.fade_s <= 0.0 or t_s >= self.settle_s + self.fade_s:
            return 1.0
        return 0.5 - 0.5 * math.cos(math.pi * (t_s - self.settle_s) / self.fade_s)

    @property
    def null_estimate_v(self) -> np.ndarray:
        """The valve null the integrators have found (V per axis): null_voltage_v - I."""
        return self.null_voltage_v - self._integral_v

    @property
    def hold_gains(self) -> dict[str, float]:
        """The PI gains: capture and hold, proportional (V/m) and integral (V/(m s))."""
        return {"capture_gain_v_per_m": self._kp[0], "capture_integral_v_per_m_s": self._ki[0],
                "hold_gain_v_per_m": self._kp[1], "hold_integral_v_per_m_s": self._ki[1]}

    @property
    def excitation_start_s(self) -> float:
        """When the chirp starts (s): the capture transient before it is no test data."""
        return self.settle_s

    def duration_for_sweeps_s(self, n_sweeps: float = 1.0) -> float:
        """Run length (s) for the capture, the fade-in and ``n_sweeps`` sweeps after it."""
        return self.settle_s + self.fade_s + n_sweeps * self.sweep_s

    def recording_attrs(self) -> dict[str, float | int | str]:
        """What a recording of this test should carry as file attributes."""
        return {"identification_test": "Excitation: open-loop log chirp, free platform",
                "excitation_axis": self.axis, "excitation_start_s": self.settle_s,
                "excitation_amplitude_v": self.amplitude_v,
                "excitation_start_frequency_hz": self.start_frequency_hz,
                "excitation_stop_frequency_hz": self.stop_frequency_hz,
                "excitation_sweep_s": self.sweep_s,
                "excitation_hold_bandwidth_hz": self.hold_bandwidth_hz}

"""Linear sampled-data models of the force loop, the DOB and the stiffness loop.

Everything is built from the same parameter objects the simulator uses:
the plant from :func:`palpsim.plant.linearize.linearize` (Eq. 1) and the
mechanics/operator parameters (Eq. 2 with the finger), discretised exactly
(ZOH) at the controller period; the controller is the discrete law of
:func:`palpsim.control.dob.controller_tick` written as a state-space system.

Notes
-----
Plant, one axis, continuous (states [fg, x, v] + optional spool and
accelerometer-lag states; inputs [u, x_int]; outputs [fg, x, a_meas])::

    Tp dfg/dt = -fg + Kp s - Kv v                          (1)
    (m + m_h) dv/dt = fg - (b + b_h) v - k_h (x - x_int)   (2) + finger
    s'' = wn^2 (u - s) - 2 zeta wn s'                       (valve spool, optional)
    tau_a da_meas/dt = dv/dt - a_meas                       (accelerometer lag, optional)

Controller at tick k (as implemented, no algebraic loop)::

    d_raw = (fg[k] - a fg[k-1]) / bn - u[k-1];  d_hat = q d_hat + (1 - q) d_raw
    v_f  += alpha ((x[k] - x[k-1]) / Ts - v_f)
    fd    = fr + m_hat a_meas[k] + b_hat v_f;   u[k] = fd / Kpn - d_hat

with a = exp(-Ts/Tpn), bn = Kpn (1 - a), q = exp(-Ts/Tq),
alpha = 1 - exp(-2 pi f_v Ts). The stiffness law fr = -K x - B v_r (+ an
external reference; v_r the rendering's contact-velocity estimate, a first-order
filter of the encoder difference at ``rendering.velocity_filter_hz``) closes the outer
loop; because neither x nor v_r has a direct feed-through from fr, the closed-loop
matrix is affine in K and B: A(K, B) = A0 - b_fr (K c_x + B c_vr). An optional
extra delay of N samples sits between the controller output and the valve (the DOB keeps using its
own, undelayed, previous command, as the code does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..params import DeviceConfig, ParameterError

ACCEL_MODES = ("lagged", "ideal")


@dataclass(frozen=True)
class PlantModel:
    """Continuous linear plant of one axis (Eq. 1-2 + finger, spool, accelerometer).

    Parameters
    ----------
    time_constant_s, gain_n_per_v, velocity_gain_n_s_per_m : Tp (s), Kp (N/V), Kv (N s/m)
    mass_kg : platform + piston mass m (kg); the accelerometer sits on it
    finger_mass_kg, finger_stiffness_n_per_m, finger_damping_n_s_per_m : the operator
    damping_n_s_per_m : device viscous damping b (N s/m)
    spool_natural_frequency_hz : valve spool (Hz); 0 leaves the spool out (as in Eq. 1)
    spool_damping_ratio : spool damping ratio (1)
    accel_lag_s : accelerometer first-order lag (s); 0 = ideal accelerometer
    silicone_stiffness_n_per_m, silicone_damping_n_s_per_m : the silicone breast model
        in series (plant.silicone; 0 = the rigid contact): the finger's mass then rests
        on it, two more states (its position and velocity) at the end of the state
    """

    time_constant_s: float
    gain_n_per_v: float
    velocity_gain_n_s_per_m: float
    mass_kg: float
    damping_n_s_per_m: float
    finger_mass_kg: float
    finger_stiffness_n_per_m: float
    finger_damping_n_s_per_m: float
    spool_natural_frequency_hz: float = 0.0
    spool_damping_ratio: float = 0.7
    accel_lag_s: float = 0.0
    silicone_stiffness_n_per_m: float = 0.0
    silicone_damping_n_s_per_m: float = 0.0

    @classmethod
    def from_config(cls, cfg: DeviceConfig, force_n: float = 0.0, grip: bool = False,
                    spool: bool = True, accel: str = "lagged",
                    position_m: float = 0.0) -> PlantModel:
        """The plant the simulator integrates, linearised at generation force ``force_n`` (N)
        and piston position ``position_m`` (m, 0 = mid-stroke).

        ``grip`` selects the hand holding the platform (force-loop tests) instead of the
        light fingertip (palpation, the stiffness experiment). With 3 axes this is an x or
        y axis, which carries the z stage (``mechanics.z_stage_mass_kg``) as well.
        """
        from ..plant.linearize import linearize

        if accel not in ACCEL_MODES:
            raise ParameterError(f"accel: must be one of {ACCEL_MODES}, got {accel!r}")
        lin = linearize(cfg, force_n, position_m)
        op = cfg.operator
        z_stage = cfg.mechanics.z_stage_mass_kg if cfg.n_axes == 3 else 0.0
        k_s = b_s = 0.0
        if cfg.breast_model.contact == "silicone":
            from ..plant.silicone import silicone_contact

            sil = silicone_contact(cfg.breast_model)
            k_s, b_s = sil.tangential_stiffness_n_per_m, sil.tangential_damping_n_s_per_m
        return cls(lin.time_constant_s, lin.gain_n_per_v, lin.velocity_gain_n_s_per_m,
                   cfg.mechanics.moving_mass_kg + z_stage,
                   cfg.mechanics.viscous_damping_n_s_per_m,
                   op.finger_mass_kg,
                   op.grip_stiffness_n_per_m if grip else op.finger_stiffness_n_per_m,
                   op.grip_damping_n_s_per_m if grip else op.finger_damping_n_s_per_m,
                   cfg.valve.spool_natural_frequency_hz if spool else 0.0,
                   cfg.valve.spool_damping_ratio,
                   cfg.sensors.accel_lag_s if accel == "lagged" else 0.0, k_s, b_s)

    def scaled(self, gain_ratio: float) -> PlantModel:
        """The same plant with Kp multiplied by ``gain_ratio`` (robustness checks)."""
        return replace(self, gain_n_per_v=self.gain_n_per_v * gain_ratio)

    def matrices(self):
        """Continuous (A, B, C, D): inputs [u, x_int], outputs [fg, x, a_meas]."""
        tp, kp, kv = self.time_constant_s, self.gain_n_per_v, self.velocity_gain_n_s_per_m
        kh = self.finger_stiffness_n_per_m
        spool = self.spool_natural_frequency_hz > 0.0
        lag = self.accel_lag_s > 0.0
        series = self.silicone_stiffness_n_per_m > 0.0
        n = 3 + 2 * spool + lag + 2 * series
        a = np.zeros((n, n))
        b = np.zeros((n, 2))
        # fg, x, v
        a[0, 0], a[0, 2] = -1 / tp, -kv / tp
        a[1, 2] = 1.0
        if series:
            self._series_rows(a, b, n - 2)
        else:
            mt = self.mass_kg + self.finger_mass_kg
            bt = self.damping_n_s_per_m + self.finger_damping_n_s_per_m
            a[2, 0], a[2, 1], a[2, 2] = 1 / mt, -kh / mt, -bt / mt
            b[2, 1] = kh / mt
        if spool:
            wn, z = 2 * math.pi * self.spool_natural_frequency_hz, self.spool_damping_ratio
            a[0, 3] = kp / tp
            a[3, 4] = 1.0
            a[4, 3], a[4, 4] = -wn * wn, -2 * z * wn
            b[4, 0] = wn * wn
        else:
            b[0, 0] = kp / tp
        acc_row, acc_d = a[2].copy(), b[2].copy()   # dv/dt
        c = np.zeros((3, n))
        d = np.zeros((3, 2))
        c[0, 0] = 1.0
        c[1, 1] = 1.0
        if lag:
            i = n - 1 - 2 * series
            a[i] = acc_row / self.accel_lag_s
            a[i, i] -= 1 / self.accel_lag_s
            b[i] = acc_d / self.accel_lag_s
            c[2, i] = 1.0
        else:
            c[2], d[2] = acc_row, acc_d
        return a, b, c, d

    def _series_rows(self, a, b, i):
        """Platform and fingertip rows with the silicone in series (fingertip position and
        velocity at state rows i, i + 1; see plant.silicone)."""
        m, mh = self.mass_kg, self.finger_mass_kg
        ks, bs = self.silicone_stiffness_n_per_m, self.silicone_damping_n_s_per_m
        kh, bh = self.finger_stiffness_n_per_m, self.finger_damping_n_s_per_m
        a[2, 0], a[2, 1], a[2, 2] = 1 / m, -ks / m, -(self.damping_n_s_per_m + bs) / m
        a[2, i], a[2, i + 1] = ks / m, bs / m
        a[i, i + 1] = 1.0
        a[i + 1, 1], a[i + 1, 2] = ks / mh, bs / mh
        a[i + 1, i], a[i + 1, i + 1] = -(ks + kh) / mh, -(bs + bh) / mh
        b[i + 1, 1] = kh / mh

    def discrete(self, period_s: float):
        """Exact ZOH discretisation at ``period_s`` (python-control ``StateSpace``)."""
        import control as ct

        sys_c = ct.ss(*self.matrices(), inputs=["u", "x_int"], outputs=["fg", "x", "a"])
        sys_d = ct.c2d(sys_c, period_s, method="zoh")
        return ct.ss(sys_d.A, sys_d.B, sys_d.C, sys_d.D, period_s,
                     inputs=["u", "x_int"], outputs=["fg", "x", "a"], name="plant")


@dataclass(frozen=True)
class ControllerModel:
    """The discrete controller of :mod:`palpsim.control.dob` as a linear system.

    Parameters
    ----------
    period_s : controller period Ts (s)
    nominal_time_constant_s, nominal_gain_n_per_v : Tpn (s), Kpn (N/V) of Pn
    q_time_constant_s : Tq (s) of the Q filter
    mass_compensation_kg, damping_compensation_n_s_per_m : m_hat (kg), b_hat (N s/m)
    velocity_filter_hz : encoder-velocity filter corner f_v (Hz)
    rendering_filter_hz : corner of the contact-velocity estimate v_r the rendering
        damps with (Hz; ``rendering.velocity_filter_hz``)
    extra_delay_samples : N extra periods between the command and the valve
    """

    period_s: float
    nominal_time_constant_s: float
    nominal_gain_n_per_v: float
    q_time_constant_s: float
    mass_compensation_kg: float
    damping_compensation_n_s_per_m: float
    velocity_filter_hz: float
    rendering_filter_hz: float = 200.0
    extra_delay_samples: int = 0

    def __post_init__(self) -> None:
        for name in ("period_s", "nominal_time_constant_s", "nominal_gain_n_per_v",
                     "q_time_constant_s", "velocity_filter_hz", "rendering_filter_hz"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"{name}: must be > 0, got {v!r}")
        if int(self.extra_delay_samples) != self.extra_delay_samples or \
                self.extra_delay_samples < 0:
            raise ParameterError(
                f"extra_delay_samples: must be an integer >= 0, got {self.extra_delay_samples!r}")

    @classmethod
    def from_config(cls, cfg: DeviceConfig, extra_delay_samples: int = 0) -> ControllerModel:
        c = cfg.controller
        return cls(c.control_period_s, c.nominal_time_constant_s, c.nominal_gain_n_per_v,
                   c.q_time_constant_s, c.mass_compensation_kg,
                   c.damping_compensation_n_s_per_m, c.velocity_filter_hz,
                   cfg.rendering.velocity_filter_hz, int(extra_delay_samples))

    def replace(self, **kw) -> ControllerModel:
        return replace(self, **kw)

    def matrices(self):
        """Discrete (A, B, C, D): states [fg_prev, u_prev, d_hat, x_prev, v_f, v_r],
        inputs [fr, fg, x, a_meas], outputs [u, fd, v_f, v_r] (all at the same tick)."""
        ts = self.period_s
        a = math.exp(-ts / self.nominal_time_constant_s)
        kpn = self.nominal_gain_n_per_v
        bn = kpn * (1 - a)
        q = math.exp(-ts / self.q_time_constant_s)
        al = 1 - math.exp(-2 * math.pi * self.velocity_filter_hz * ts)
        ar = 1 - math.exp(-2 * math.pi * self.rendering_filter_hz * ts)
        mh, bh = self.mass_compensation_kg, self.damping_compensation_n_s_per_m
        # rows over [state(6) | input(4)]
        dhat = np.array([-(1 - q) * a / bn, -(1 - q), q, 0, 0, 0, 0, (1 - q) / bn, 0, 0])
        vf = np.array([0, 0, 0, -al / ts, 1 - al, 0, 0, 0, al / ts, 0])
        vr = np.array([0, 0, 0, -ar / ts, 0, 1 - ar, 0, 0, ar / ts, 0])
        fd = bh * vf + np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, mh])
        u = fd / kpn - dhat
        e = np.eye(10)
        # fg_prev, u_prev, d_hat, x_prev, v_f, v_r
        nxt = np.vstack([e[7], u, dhat, e[8], vf, vr])
        out = np.vstack([u, fd, vf, vr])
        return nxt[:, :6], nxt[:, 6:], out[:, :6], out[:, 6:]

    def system(self):
        import control as ct

        return ct.ss(*self.matrices(), self.period_s, inputs=["fr", "fg", "x", "a"],
                     outputs=["u", "fd", "vf", "vr"], name="controller")

    def delay(self):
        """z^-N from the controller output u to the valve input (identity when N = 0)."""
        import control as ct

        n = int(self.extra_delay_samples)
        if n == 0:
            return ct.ss([], [], [], [[1.0]], self.period_s, inputs=["u"], outputs=["ud"],
                         name="delay")
        a = np.eye(n, k=-1)
        b = np.zeros((n, 1))
        b[0, 0] = 1.0
        c = np.zeros((1, n))
        c[0, -1] = 1.0
        return ct.ss(a, b, c, [[0.0]], self.period_s, inputs=["u"], outputs=["ud"],
                     name="delay")


@dataclass(frozen=True)
class ClosedLoop:
    """The sampled-data loop with the stiffness law left open as an affine term.

    ``sys`` has input ``fr`` (force reference added to fd) and outputs
    [fg, x, vf, fd, u, vr]; A(K, B) = A0 - b_fr (K c_x + B c_vr), the lump's stiffness
    on the position and its damping on the contact-velocity estimate v_r.
    """

    sys: object
    plant: PlantModel
    controller: ControllerModel

    @property
    def period_s(self) -> float:
        return self.controller.period_s

    def a_matrix(self, stiffness_n_per_m: float = 0.0,
                 damping_n_s_per_m: float = 0.0) -> np.ndarray:
        s = self.sys
        b = np.asarray(s.B)[:, [0]]
        c = np.asarray(s.C)
        return np.asarray(s.A) - b @ (stiffness_n_per_m * c[[1]] + damping_n_s_per_m * c[[5]])

    def spectral_radius(self, stiffness_n_per_m: float = 0.0,
                        damping_n_s_per_m: float = 0.0) -> float:
        """Largest closed-loop pole magnitude |z| (stable when < 1)."""
        return float(np.max(np.abs(np.linalg.eigvals(
            self.a_matrix(stiffness_n_per_m, damping_n_s_per_m)))))

    def with_stiffness(self, stiffness_n_per_m: float, damping_n_s_per_m: float = 0.0):
        """The loop rendering fr = -K x - B v_r + r, as a python-control system r -> outputs."""
        import control as ct

        s = self.sys
        return ct.ss(self.a_matrix(stiffness_n_per_m, damping_n_s_per_m), s.B[:, [0]],
                     s.C, s.D[:, [0]], self.period_s, inputs=["r"],
                     outputs=["fg", "x", "vf", "fd", "u", "vr"])


def closed_loop(plant: PlantModel, controller: ControllerModel) -> ClosedLoop:
    """Interconnect the ZOH plant, the delay and the controller (python-control)."""
    import control as ct

    p = plant.discrete(controller.period_s)
    c = controller.system()
    d = controller.delay()
    p = ct.ss(p.A, p.B, p.C, p.D, controller.period_s, inputs=["ud", "x_int"],
              outputs=["fg", "x", "a"], name="plant")
    sys = ct.interconnect([p, c, d], inputs=["fr", "x_int"],
                          outputs=["fg", "x", "vf", "fd", "u", "vr"], check_unused=False)
    return ClosedLoop(sys, plant, controller)


def build_loop(cfg: DeviceConfig, *, grip: bool = False, force_n: float = 0.0,
               position_m: float = 0.0, extra_delay_samples: int = 0, accel: str = "lagged",
               spool: bool = True,
               gain_ratio: float = 1.0, **controller_overrides) -> ClosedLoop:
    """The closed loop for a configuration (with optional analysis-only overrides).

    ``controller_overrides`` replace fields of :class:`ControllerModel`, e.g.
    ``q_time_constant_s=0.02`` or ``period_s=0.002``.
    """
    plant = PlantModel.from_config(cfg, force_n, grip=grip, spool=spool, accel=accel,
                                   position_m=position_m)
    if gain_ratio != 1.0:
        plant = plant.scaled(gain_ratio)
    ctl = ControllerModel.from_config(cfg, extra_delay_samples).replace(**controller_overrides)
    return closed_loop(plant, ctl)


def force_loop(cfg: DeviceConfig, **kw) -> ClosedLoop:
    """The force loop: DOB + plant with the platform held (grip), no compensation."""
    kw.setdefault("mass_compensation_kg", 0.0)
    kw.setdefault("damping_compensation_n_s_per_m", 0.0)
    return build_loop(cfg, grip=True, **kw)


def loop_transfer(plant: PlantModel, controller: ControllerModel):
    """Loop gain L(z) broken at the valve input (negative-feedback convention).

    The loop is cut between the delay output and the plant input ``u``; L is
    minus the response of the command to the plant input, with every other
    path (DOB, compensation, any stiffness already in ``controller``) closed.
    """
    import control as ct

    p = plant.discrete(controller.period_s)
    p = ct.ss(p.A, p.B, p.C, p.D, controller.period_s, inputs=["up", "x_int"],
              outputs=["fg", "x", "a"], name="plant")
    sys = ct.interconnect([p, controller.system(), controller.delay()], inputs=["up"],
                          outputs=["ud"], check_unused=False)
    return -sys

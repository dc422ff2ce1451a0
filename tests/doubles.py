"""Test doubles for the runtime tests: a crude device and controller, never used by palpsim.

The runtime tests need *a* device and *a* controller that do not compile
numba kernels and whose behaviour is easy to reason about; palpsim itself
has no stand-ins (a missing part fails at import). These follow the same
contracts, allocate nothing per tick, and model Eq. (1)-(2) crudely:
first-order generation force, mass and damping, pressures derived from
fg = p1*A1 - p2*A2 (the rod term left out: a double, not the physics).
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np

from palpsim.layout import ACCELERATION, FORCE_SENSOR, HEAD_PRESSURE, POSITION, ROD_PRESSURE
from palpsim.messages import Command, Measurement


class FallbackDevice:
    """Crude simulated rig behind the Device contract; ``write`` advances one period."""

    def __init__(self, config) -> None:
        self.config = config
        self.n_axes = config.n_axes
        self.neutral_voltage_v = config.valve.neutral_voltage_v
        self._dt_s = config.controller.control_period_s
        self._tp_s = 0.03
        self._kp_n_per_v = 40.0
        self._a1_m2 = config.cylinder.head_area_m2
        self._a2_m2 = config.cylinder.annulus_area_m2
        self._p2_pa = config.pneumatic.rod_pressure_pa
        self._m_kg = config.mechanics.moving_mass_kg
        self._b = config.mechanics.viscous_damping_n_s_per_m + 30.0  # finger on the platform
        self._k = 300.0
        self._fg = np.zeros(self.n_axes)
        self._x = np.zeros(self.n_axes)
        self._v = np.zeros(self.n_axes)
        self._a = np.zeros(self.n_axes)
        self._tmp = np.zeros(self.n_axes)
        self._meas = Measurement(self.n_axes)
        self._t_s = 0.0
        self.opened = False

    def open(self) -> None:
        self.opened = True

    def read(self) -> Measurement:
        d = self._meas.data
        np.multiply(self._fg, 1.0, out=self._tmp)
        self._tmp += self._p2_pa * self._a2_m2
        np.divide(self._tmp, self._a1_m2, out=d[HEAD_PRESSURE])
        d[ROD_PRESSURE].fill(self._p2_pa)
        d[POSITION] = self._x
        d[ACCELERATION] = self._a
        np.multiply(self._x, -self._k, out=d[FORCE_SENSOR])
        self._meas.time_s = self._t_s
        return self._meas

    def write(self, command: Command) -> None:
        u = command.valve_voltage_v
        n = 10
        h = self._dt_s / n
        for _ in range(n):
            # Eq. (1) without the velocity term, Eq. (2) with a spring-damper finger
            self._fg += h / self._tp_s * (self._kp_n_per_v * (u - self.neutral_voltage_v)
                                          - self._fg)
            np.multiply(self._x, -self._k, out=self._a)
            self._a -= self._b * self._v
            self._a += self._fg
            self._a /= self._m_kg
            self._v += h * self._a
            self._x += h * self._v
        self._t_s += self._dt_s

    def close(self) -> None:
        self.opened = False

    def truth(self) -> dict:
        return {"force_n": self._fg.copy(), "position_m": self._x.copy()}


class FallbackController:
    """Proportional-integral control of the pressure-estimated generation force."""

    def __init__(self, config, tissue=None) -> None:  # noqa: ARG002
        n = config.n_axes
        self._a1_m2 = config.cylinder.head_area_m2
        self._a2_m2 = config.cylinder.annulus_area_m2
        self._neutral_v = config.valve.neutral_voltage_v
        self._lo_v, self._hi_v = config.dac.min_voltage_v, config.dac.max_voltage_v
        self._dt_s = config.controller.control_period_s
        self._kp_v_per_n, self._ki_v_per_n_s = 0.05, 2.0
        self.force_n = np.zeros(n)
        self.force_demand_n = np.zeros(n)
        self.reference_force_n = np.zeros(n)
        self._integral = np.zeros(n)
        self._err = np.zeros(n)
        self._cmd = Command(np.full(n, self._neutral_v))
        self._safe = Command(np.full(n, self._neutral_v))

    def reset(self) -> None:
        self._integral.fill(0.0)

    def safe_command(self) -> Command:
        return self._safe

    def step(self, meas: Measurement, force_reference_n: np.ndarray | None = None) -> Command:
        np.multiply(meas.data[HEAD_PRESSURE], self._a1_m2, out=self.force_n)
        self.force_n -= meas.data[ROD_PRESSURE] * self._a2_m2
        if force_reference_n is None:
            self.reference_force_n.fill(0.0)
        else:
            self.reference_force_n[:] = force_reference_n
        self.force_demand_n[:] = self.reference_force_n
        np.subtract(self.force_demand_n, self.force_n, out=self._err)
        self._integral += self._dt_s * self._err
        u = self._cmd.valve_voltage_v
        np.multiply(self._err, self._kp_v_per_n, out=u)
        u += self._ki_v_per_n_s * self._integral
        u += self._neutral_v
        np.clip(u, self._lo_v, self._hi_v, out=u)
        return self._cmd


@contextlib.contextmanager
def served(server, transport: str = "pty", ready_timeout_s: float = 300.0):
    """Serve a :class:`palpsim.device.virtual_rig.RigServer` on a pty or on a local TCP port
    from a thread; yields the port the serial backend opens (a pty path or socket://...).
    ``boot()`` compiles the simulated plant first: on a cold cache that takes minutes."""
    from palpsim.device.virtual_rig import serve_pty, serve_tcp

    stop, ready, got = threading.Event(), threading.Event(), []
    target = serve_tcp if transport == "tcp" else serve_pty
    t = threading.Thread(target=target, args=(server, stop),
                         kwargs={"on_ready": lambda p: (got.append(p), ready.set())},
                         daemon=True)
    t.start()
    try:
        assert ready.wait(ready_timeout_s), "the virtual rig did not start"
        yield f"socket://127.0.0.1:{got[0]}" if transport == "tcp" else got[0]
    finally:
        stop.set()
        t.join(5)

"""The simulated device: the high-fidelity plant behind the Device contract.

It exchanges exactly what the rig's DAQ exchanges (see ``contract``): sensor
readings in, valve voltages out. Its clock is its controller: every
``write`` holds the command (zero-order hold) and advances the plant by one
``control_period_s``. Ground truth for tests and figures comes from
:meth:`SimDevice.truth`, never through ``read``.
"""

from __future__ import annotations

import numpy as np

from .._jit import kernel
from ..control.dob import controller_consts
from ..layout import (
    IN_B,
    IN_F,
    IN_K,
    IN_VOLT,
    IN_X,
    N_CONTROL_STATE,
    N_INPUT,
    N_NOISE,
    N_REC,
    NZ_ACC,
    NZ_FORCE,
    NZ_P1,
    NZ_P2,
    PC_K_SIL,
    PC_P2,
    X_ACC,
    X_FINGER_POS,
    X_FINGER_VEL,
    X_P1,
    X_POS,
    X_SPOOL,
    X_SPOOL_RATE,
    X_VEL,
)
from ..params import DeviceConfig, ParameterError
from ..plant.hifi import (
    axis_derivative,
    axis_plant_consts,
    consts_at,
    generation_force_n,
    plant_consts,
    sensed_contact_force_n,
    silicone_force_n,
)
from ..plant.sensors import (
    accel_reading_m_per_s2,
    encoder_reading_m,
    force_reading_n,
    pressure_reading_pa,
    sensor_consts,
)
from ..simulate.kernel import closed_loop_kernel, scratch
from ..simulate.run import initial_state
from ..tissue.kernel import empty_tables
from .contract import Command, DeviceError, Measurement

NOISE_BLOCK_TICKS = 1024


@kernel
def read_sensors(pc_axes, sc, xs, noise, k, inputs, volt, ts, force_sensor, out):
    """Fill ``out`` (5, n_axes) with the sensor readings of state ``xs`` (n_axes, *, 1);
    ``pc_axes`` (n_axes, N_PLANT_CONSTS, 1) are the constants of each axis
    (plant.hifi.axis_plant_consts).

    With ``force_sensor`` the last row is the force sensor between finger and
    platform (the operator force minus what accelerates the finger's own mass,
    from the intent ``inputs`` of this tick and the held ``volt``); without it
    NaN, as on the paper's rig.
    """
    for ax in range(xs.shape[0]):
        pc = pc_axes[ax]
        z = ax * N_NOISE
        out[0, ax] = pressure_reading_pa(sc, 0, xs[ax, X_P1, 0], noise[k, z + NZ_P1, 0])
        out[1, ax] = pressure_reading_pa(sc, 0, pc[PC_P2, 0], noise[k, z + NZ_P2, 0])
        out[2, ax] = encoder_reading_m(sc, 0, xs[ax, X_POS, 0])
        out[3, ax] = accel_reading_m_per_s2(sc, 0, xs[ax, X_ACC, 0], noise[k, z + NZ_ACC, 0])
        if force_sensor:
            b = ax * N_INPUT
            xi = inputs[0, b + IN_X, 0]
            d = axis_derivative(pc, 0, xs[ax, X_POS, 0], xs[ax, X_VEL, 0], xs[ax, X_P1, 0],
                                xs[ax, X_SPOOL, 0], xs[ax, X_SPOOL_RATE, 0], xs[ax, X_ACC, 0],
                                volt[ax], xi, (inputs[1, b + IN_X, 0] - xi) / ts,
                                inputs[0, b + IN_F, 0], inputs[0, b + IN_K, 0],
                                inputs[0, b + IN_B, 0])
            f_c = sensed_contact_force_n(pc, 0, d[6], d[1])
            if pc[PC_K_SIL, 0] > 0.0:  # the sensor under the silicone reads its force
                f_c = silicone_force_n(consts_at(pc, 0), xs[ax, X_POS, 0], xs[ax, X_VEL, 0],
                                       xs[ax, X_FINGER_POS, 0], xs[ax, X_FINGER_VEL, 0])
            out[4, ax] = force_reading_n(sc, 0, f_c, noise[k, z + NZ_FORCE, 0])
        else:
            out[4, ax] = np.nan


class SimDevice:
    """Simulated 2- (or 3-) axis pneumatic stage with a simulated operator.

    Parameters
    ----------
    config : the device configuration
    operator : a :class:`palpsim.operator.Behaviour` (time-scripted finger), or
        None for a finger whose intent is set with :meth:`set_intent` (the UI)
    seed : sensor-noise seed (default ``config.sensors.seed``)
    force_sensor : fit the optional force sensor between finger and platform
        (``force_sensor_n``; noise ``sensors.force_sensor_noise_n``). The paper's
        rig has none: NaN by default.
    """

    def __init__(self, config: DeviceConfig, operator=None, seed: int | None = None,
                 force_sensor: bool = False) -> None:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)
                                 or seed < 0):
            raise ParameterError(f"seed: must be an integer >= 0, got {seed!r}")
        self.config = config
        self.force_sensor = bool(force_sensor)
        self.n_axes = config.n_axes
        self.neutral_voltage_v = config.valve.neutral_voltage_v
        self.operator = operator
        n = self.n_axes
        from ..simulate.stability import check_plant_step

        check_plant_step(config)  # RK4 stable for every mode it steps (simulate.stability)
        self._pc = plant_consts(config)[:, None]
        self._pc_axes = axis_plant_consts(self._pc, n)
        self._sc = sensor_consts(config)[:, None]
        self._cc = controller_consts(config)[:, None]
        self._rng = np.random.default_rng(config.sensors.seed if seed is None else seed)
        self._noise = np.zeros((NOISE_BLOCK_TICKS, n * N_NOISE, 1))
        self._noise_k = NOISE_BLOCK_TICKS
        self._zero_noise = np.zeros((1, 1, n * N_NOISE))
        self._inputs = np.zeros((2, n * N_INPUT, 1))
        self._lumps, self._regions = empty_tables()
        self._rec = np.zeros((0, n * N_REC, 1))
        self._scratch = scratch(n, 1)
        self._cs = np.zeros((n, N_CONTROL_STATE, 1))
        self._meas = Measurement(n)
        self._substeps = config.controller.substeps
        self._ts = config.controller.control_period_s
        self._intent_x = np.zeros(n)
        self._intent_f = np.zeros(n)
        self._volt = np.full(n, self.neutral_voltage_v)  # the command held since the last write
        k, b = (operator.impedance(config.operator, n) if operator is not None else
                (np.full(n, config.operator.finger_stiffness_n_per_m),
                 np.full(n, config.operator.finger_damping_n_s_per_m)))
        self._k, self._b = k, b
        self._opened = False
        self.reset()

    # ---- Device contract
    def open(self) -> None:
        self._opened = True

    def close(self) -> None:
        self._opened = False

    def read(self) -> Measurement:
        if self._noise_k >= NOISE_BLOCK_TICKS:
            self._noise[:] = self._rng.standard_normal(self._noise.shape)
            self._noise_k = 0
        if self.force_sensor:
            self._fill_inputs(self._volt)
        read_sensors(self._pc_axes, self._sc, self._xs, self._noise, self._noise_k, self._inputs,
                     self._volt, self._ts, self.force_sensor, self._meas.data)
        self._noise_k += 1
        self._meas.time_s = self.time_s
        return self._meas

    def write(self, command: Command) -> None:
        v = command.valve_voltage_v
        if v.shape != (self.n_axes,):
            raise ParameterError(f"command: expected {self.n_axes} voltages, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            # a D/A cannot put out NaN; the kernel would read NaN as "no override"
            raise DeviceError(f"command: valve voltages must be finite, got {v.tolist()!r}")
        self._volt[:] = v
        self._fill_inputs(v)
        self._kernel(self._pc, self._sc, self._cc, self._xs, self._cs, self._inputs,
                     self._zero_noise, self._lumps, self._regions, 1, self._substeps,
                     self._rec, 1, *self._scratch)
        self._tick += 1

    # ---- simulation-only surface
    @property
    def time_s(self) -> float:
        return self._tick * self._ts

    def reset(self, position_m=None) -> None:
        x0 = (np.asarray(position_m, float) if position_m is not None else
              self.operator.start_position_m(self.n_axes) if self.operator is not None else
              np.zeros(self.n_axes))
        self._xs = initial_state(self.config, x0)[:, :, None].copy()
        self._kernel = closed_loop_kernel(self._pc, self._xs)  # called every tick
        self._intent_x[:] = x0
        self._tick = 0

    def set_intent(self, position_m=None, force_n=None, stiffness_n_per_m=None,
                   damping_n_s_per_m=None) -> None:
        """Set the simulated finger's intended position/force (used when no scripted
        operator is given, e.g. by the browser trainer's virtual finger)."""
        n = self.n_axes
        if position_m is not None:
            self._intent_x[:] = np.asarray(position_m, float)[:n]
        if force_n is not None:
            self._intent_f[:] = np.asarray(force_n, float)[:n]
        if stiffness_n_per_m is not None:
            self._k = np.full(n, float(stiffness_n_per_m))
        if damping_n_s_per_m is not None:
            self._b = np.full(n, float(damping_n_s_per_m))

    def truth(self) -> dict[str, np.ndarray | float]:
        """Ground truth of the simulated plant (tests and figures only)."""
        xs = self._xs[:, :, 0]
        return {
            "time_s": self.time_s,
            "position_m": xs[:, X_POS].copy(),
            "velocity_m_per_s": xs[:, X_VEL].copy(),
            "head_pressure_pa": xs[:, X_P1].copy(),
            "spool_position": xs[:, X_SPOOL].copy(),
            # the fingertip (with the rigid contact: the platform's position and velocity)
            "finger_position_m": xs[:, X_FINGER_POS].copy(),
            "finger_velocity_m_per_s": xs[:, X_FINGER_VEL].copy(),
            "generation_force_n": np.array([generation_force_n(self._pc, 0, p)
                                            for p in xs[:, X_P1]]),
            "intent_position_m": self._intent_position_m(),
        }

    def _intent_position_m(self) -> np.ndarray:
        if self.operator is None:
            return self._intent_x.copy()
        u = self.operator.inputs(np.array([self.time_s]), self.n_axes, self.config.operator)
        return u[0, IN_X::N_INPUT].copy()

    def _fill_inputs(self, volt: np.ndarray) -> None:
        u = self._inputs
        n = self.n_axes
        if self.operator is not None:
            t = np.array([self.time_s, self.time_s + self._ts])
            u[:, :, 0] = self.operator.inputs(t, n, self.config.operator)
        else:
            for ax in range(n):
                b = ax * N_INPUT
                u[:, b + IN_X, 0] = self._intent_x[ax]
                u[:, b + IN_F, 0] = self._intent_f[ax]
                u[:, b + IN_K, 0] = self._k[ax]
                u[:, b + IN_B, 0] = self._b[ax]
        for ax in range(n):
            u[:, ax * N_INPUT + IN_VOLT, 0] = volt[ax]

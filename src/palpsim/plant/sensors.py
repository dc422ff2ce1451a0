"""Sensors and actuator I/O as the hardware has them.

12-bit D/A with saturation; pressure sensors (noise, clipped to the sensor
range) from which the controller computes the generation force; a wire
encoder with finite resolution; an accelerometer with noise, bias and a
first-order latency (the latency is the plant state ``X_ACC``); an optional
force sensor between finger and platform. Noise is fed in as seeded standard
normal numbers (``N_NOISE`` per axis per tick) so runs are reproducible and a
batch run equals the same single runs.
"""

from __future__ import annotations

import numpy as np

from .._jit import inline_kernel
from ..layout import (
    N_NOISE,
    N_SENSOR_CONSTS,
    SC_ACC_BIAS,
    SC_ACC_NOISE,
    SC_ENC_RES,
    SC_F_NOISE,
    SC_INV_ENC_RES,
    SC_P_MAX,
    SC_P_NOISE,
)
from ..params import DeviceConfig


def sensor_consts(cfg: DeviceConfig) -> np.ndarray:
    s = cfg.sensors
    out = np.zeros(N_SENSOR_CONSTS)
    out[SC_P_NOISE] = s.pressure_noise_pa
    out[SC_P_MAX] = s.pressure_max_pa
    out[SC_ENC_RES] = s.encoder_resolution_m
    out[SC_INV_ENC_RES] = 1.0 / s.encoder_resolution_m
    out[SC_ACC_NOISE] = s.accel_noise_m_per_s2
    out[SC_ACC_BIAS] = s.accel_bias_m_per_s2
    out[SC_F_NOISE] = s.force_sensor_noise_n
    return out


@inline_kernel
def pressure_reading_pa(sc, j, p, z):
    return min(max(p + sc[SC_P_NOISE, j] * z, 0.0), sc[SC_P_MAX, j])


@inline_kernel
def encoder_reading_m(sc, j, x):
    return np.floor(x * sc[SC_INV_ENC_RES, j] + 0.5) * sc[SC_ENC_RES, j]


@inline_kernel
def accel_reading_m_per_s2(sc, j, af, z):
    return af + sc[SC_ACC_BIAS, j] + sc[SC_ACC_NOISE, j] * z


@inline_kernel
def force_reading_n(sc, j, f, z):
    return f + sc[SC_F_NOISE, j] * z


@inline_kernel
def dac_output_v(volt, vmin, vmax, lsb, inv_lsb):
    """What the D/A puts out for a requested voltage: saturated, then quantised to
    steps of ``lsb`` (``inv_lsb`` = 1 / lsb)."""
    v = min(max(volt, vmin), vmax)
    return vmin + np.floor((v - vmin) * inv_lsb + 0.5) * lsb


def noise_block(rngs: list[np.random.Generator], n_ticks: int, n_axes: int) -> np.ndarray:
    """Standard normal sensor noise of the next ``n_ticks`` ticks, shape (len(rngs),
    n_ticks, n_axes * N_NOISE): row ``j`` drawn from ``rngs[j]``, so a variant's
    noise does not depend on the batch it runs in."""
    out = np.empty((len(rngs), n_ticks, n_axes * N_NOISE))
    for j, r in enumerate(rngs):
        r.standard_normal(out=out[j])
    return out

"""The rig file: how palpsim reaches a real rig (backend, port, channels, homing).

A rig file is TOML, separate from the device configuration (which holds the
physics and the controller): ``palpsim commission`` writes one, ``palpsim run``,
``serve`` and ``rt-check`` read it with ``--rig FILE``. Sections::

    [serial]   port, baudrate, reply_timeout_s, hello_timeout_s
    [nidaq]    channel map (one entry per axis), linear sensor scales, timing
    [homing]   encoder offset per axis (m): position = raw - offset, so that
               x = 0 is mid-stroke, as everything downstream assumes

Keys and types are checked strictly (:class:`StrictModel`), numbers are ranged;
unknown keys are refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator

from .schema import StrictModel, validate

BACKENDS = ("sim", "serial", "nidaq")
"""The devices a run can drive: the simulated one, a rig over the serial protocol, a rig
on an NI-DAQmx card (built by :func:`palpsim.assemble.open_device`)."""

__all__ = ["HomingSection", "NidaqSection", "RigConfig", "SerialSection", "dumps_rig", "load_rig",
           "loads_rig", "DEFAULT_REPLY_TIMEOUT_S"]

DEFAULT_REPLY_TIMEOUT_S = 0.05
"""Longest wait for a MEASUREMENT (s). 10 ms failed half of the runs on a loaded host
(load average 5.6); 50 ms rides through host stalls of tens of ms, and a reply that
never comes still ends the run in the safe state within 50 ms plus one period."""

Channel = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_/.:-]+$")]
Channels = Annotated[list[Channel], Field(max_length=3)]
Offset = Annotated[float, Field(ge=-1.0, le=1.0)]


class SerialSection(StrictModel):
    port: Annotated[str, Field(min_length=1, max_length=256)] | None = None
    baudrate: Annotated[int, Field(ge=300, le=20_000_000)] = 1_000_000
    reply_timeout_s: Annotated[float, Field(gt=0.0, le=1.0)] = DEFAULT_REPLY_TIMEOUT_S
    hello_timeout_s: Annotated[float, Field(gt=0.0, le=30.0)] = 1.0


class NidaqSection(StrictModel):
    """NI-DAQmx channel map (one physical channel per axis) and linear scales:
    SI = (volts - offset_v) * gain; the encoder counts X4 at ``encoder_m_per_tick``.

    ``force_sensor`` is empty (no force sensor: NaN) or one channel per axis.
    Timing: hardware-timed single point at the control rate when
    ``hardware_timed`` is true or ``sample_clock_source`` names a terminal
    (e.g. ``/Dev1/PFI0``; empty with ``hardware_timed``: the card's onboard
    clock); otherwise on demand, the host loop supplying the timing.
    """

    head_pressure: Channels = ["Dev1/ai0", "Dev1/ai1"]
    rod_pressure: Channels = ["Dev1/ai2", "Dev1/ai3"]
    acceleration: Channels = ["Dev1/ai4", "Dev1/ai5"]
    force_sensor: Channels = []
    encoder: Channels = ["Dev1/ctr0", "Dev1/ctr1"]
    valve: Channels = ["Dev1/ao0", "Dev1/ao1"]
    hardware_timed: bool = False
    sample_clock_source: Annotated[str, Field(max_length=64, pattern=r"^[A-Za-z0-9_/.:-]*$")] = ""
    ai_terminal_config: Literal["RSE", "NRSE", "DIFF", "PSEUDO_DIFF", "DEFAULT"] = "RSE"
    pressure_pa_per_v: Annotated[float, Field(gt=0.0, le=1e8)] = 100e3
    pressure_offset_v: Annotated[float, Field(ge=-10.0, le=10.0)] = 0.0
    atmospheric_pressure_pa: Annotated[float, Field(gt=50e3, le=120e3)] = 101325.0
    accel_m_per_s2_per_v: Annotated[float, Field(gt=0.0, le=1e6)] = 9.80665
    accel_offset_v: Annotated[float, Field(ge=-10.0, le=10.0)] = 2.5
    force_n_per_v: Annotated[float, Field(gt=0.0, le=1e6)] = 2.0
    force_offset_v: Annotated[float, Field(ge=-10.0, le=10.0)] = 0.0
    encoder_m_per_tick: Annotated[float, Field(gt=0.0, le=1e-2)] = 10e-6
    ai_min_v: Annotated[float, Field(ge=-10.0, le=10.0)] = -10.0
    ai_max_v: Annotated[float, Field(ge=-10.0, le=10.0)] = 10.0

    @field_validator("ai_max_v")
    @classmethod
    def _ai_range_is_a_range(cls, v: float, info: ValidationInfo) -> float:
        lo = info.data.get("ai_min_v")
        if lo is not None and not v > lo:
            raise ValueError(f"must be > ai_min_v ({lo!r})")
        return v

    @property
    def is_hardware_timed(self) -> bool:
        """Whether the analog tasks run on a sample clock (see the class docstring)."""
        return self.hardware_timed or bool(self.sample_clock_source)


class HomingSection(StrictModel):
    position_offset_m: Annotated[list[Offset], Field(max_length=3)] = []
    """Raw encoder reading at mid-stroke, per axis (m); empty = not homed (offset 0)."""
    stroke_found_m: Annotated[list[Annotated[float, Field(ge=0.0, le=2.0)]],
                              Field(max_length=3)] = []
    """End-to-end travel found by homing, per axis (m), for the record."""


class RigConfig(StrictModel):
    serial: SerialSection = SerialSection()
    nidaq: NidaqSection = NidaqSection()
    homing: HomingSection = HomingSection()

    def offsets_m(self, n_axes: int) -> list[float]:
        """The homing offset of each axis (0 where not homed)."""
        off = list(self.homing.position_offset_m)
        return (off + [0.0] * n_axes)[:n_axes]


def loads_rig(data: dict, where: str = "rig") -> RigConfig:
    return validate(RigConfig, data, where)


def load_rig(path: str | Path | None) -> RigConfig:
    """The rig file at ``path`` (None: every default)."""
    if path is None:
        return RigConfig()
    from .io import read_toml

    return loads_rig(read_toml(path, "rig file"), str(path))


def dumps_rig(rig: RigConfig) -> str:
    import tomli_w

    return tomli_w.dumps(rig.model_dump(exclude_none=True))

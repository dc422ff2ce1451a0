"""The one recording schema: channel names with units, file attributes, one reader.

Both writers use it: the simulator (:meth:`Recording.save`, all samples at once)
and the runtime (:class:`palpsim.runtime.recorder.Recorder`, streamed in flushed
chunks while the loop runs). Both are read by :func:`load_recording` -- by
``palpsim replay``, ``palpsim identify`` and the analysis -- into a
:class:`Recording`.

An HDF5 file holds one dataset per channel, first axis = sample, with a
``unit`` attribute; the file attributes hold ``schema`` (:data:`SCHEMA`),
``palpsim_version``, ``config_toml`` (the configuration that produced it) and
free-form extras. Every channel written must be one of :data:`CHANNELS`, with
its unit. ``docs/recording.md`` lists them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__

__all__ = ["CHANNELS", "SCHEMA", "Recording", "RecordingSpaceError", "ensure_space",
           "file_attrs", "load_recording"]

SCHEMA = "palpsim-recording/1"

# name: (unit, who writes it, meaning). "sensor": what the rig's sensors read (the
# simulated device gives the same, noise and quantisation included); "controller":
# what the controller computed; "truth": the simulated plant's state, which no rig
# has; "loop": the real-time loop's own timing; "trainee": what the trainee asked for on
# the trainer's page (written by ``palpsim serve``).
CHANNELS: dict[str, tuple[str, str, str]] = {
    "time_s": ("s", "both", "sample time (controller ticks)"),
    "encoder_position_m": ("m", "both", "sensor: wire encoder, platform position"),
    "head_pressure_pa": ("Pa", "both", "sensor: head-chamber pressure"),
    "rod_pressure_pa": ("Pa", "both", "sensor: rod-chamber pressure"),
    "accelerometer_m_per_s2": ("m/s^2", "both", "sensor: platform accelerometer"),
    "force_sensor_n": ("N", "both", "sensor: finger-platform force (NaN if not fitted)"),
    "measured_force_n": ("N", "both", "controller: generation force from the pressure "
                                      "sensors, fg = p1 A1 - p2 A2 - p_atm A_rod"),
    "force_demand_n": ("N", "both", "controller: force demand fd after compensation"),
    "reference_force_n": ("N", "both", "controller: reference fr (tissue + external)"),
    "valve_voltage_v": ("V", "both", "controller: valve command after the D/A"),
    "velocity_estimate_m_per_s": ("m/s", "simulator", "controller: filtered velocity"),
    "position_m": ("m", "simulator", "truth: platform position"),
    "velocity_m_per_s": ("m/s", "simulator", "truth: platform velocity"),
    "true_head_pressure_pa": ("Pa", "simulator", "truth: head-chamber pressure"),
    "generation_force_n": ("N", "simulator", "truth: generation force"),
    "spool_position": ("1", "simulator", "truth: valve spool (-1..1)"),
    "operator_force_n": ("N", "simulator", "truth: force of the finger on the platform"),
    "lateness_s": ("s", "runtime", "loop: tick start after its deadline"),
    "device_time_s": ("s", "runtime", "loop: the device's time stamp of the sample"),
    "finger_intent_m": ("m", "trainer", "trainee: where the pointer puts the finger (x, y)"),
    "press_force_n": ("N", "trainer", "trainee: the pressing force set on the page"),
    "press_depth_m": ("m", "trainer", "trainee: the pressing depth set on the page (3 axes)"),
}


class RecordingSpaceError(OSError):
    """Not enough free disk space to write a recording safely.

    Raised before HDF5 runs out of space: an HDF5 file that hits ENOSPC in the
    middle of a write cannot be closed cleanly (and crashes the process at exit).
    """


SPACE_MARGIN_BYTES = 1 << 20
"""Free space kept on the disk beyond what a write needs (HDF5 metadata, superblock)."""


def ensure_space(path: str | Path, nbytes: int) -> None:
    """RecordingSpaceError unless ``nbytes`` plus a margin fit on ``path``'s disk."""
    import os

    folder = Path(path).parent if not Path(path).is_dir() else Path(path)
    st = os.statvfs(folder)
    free = st.f_bavail * st.f_frsize
    need = int(nbytes) + SPACE_MARGIN_BYTES
    if free < need:
        raise RecordingSpaceError(28, f"disk full: {free} bytes free on {folder}, "
                                      f"{need} needed for the recording")


def check_channel(name: str, unit: str) -> None:
    """ValueError unless ``name`` is a schema channel with unit ``unit``."""
    if name not in CHANNELS:
        raise ValueError(f"recording channel {name!r} is not in the schema "
                         f"(palpsim.recording.CHANNELS)")
    if CHANNELS[name][0] != unit:
        raise ValueError(f"recording channel {name!r}: unit {unit!r}, the schema says "
                         f"{CHANNELS[name][0]!r}")


def file_attrs(config: Any = None, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The file attributes every recording carries (schema, version, configuration)."""
    out: dict[str, Any] = {"schema": SCHEMA, "palpsim_version": __version__}
    if config is not None:
        from .params import dumps_config

        out["config_toml"] = dumps_config(config)
    for k, v in (extra or {}).items():
        out[k] = v if isinstance(v, (int, float, str)) else str(v)
    return out


@dataclass
class Recording:
    """Time series sampled at the controller ticks, with their units and provenance.

    ``channels[name]`` has shape (n_samples, n_axes), (n_samples,) for a scalar
    channel, or (n_samples, n_axes, n_var) for a batch; ``units[name]`` is its
    unit; ``meta`` holds the file attributes (configuration TOML, palpsim
    version, seed, scenario notes).
    """

    time_s: np.ndarray
    channels: dict[str, np.ndarray]
    units: dict[str, str]
    meta: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.channels[name]
        except KeyError:
            raise KeyError(f"no channel {name!r}; have {sorted(self.channels)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.channels

    @property
    def n_axes(self) -> int:
        return next(v.shape[1] for v in self.channels.values() if v.ndim >= 2)

    def window(self, t0_s: float, t1_s: float = np.inf) -> Recording:
        """The samples with t0 <= t < t1."""
        m = (self.time_s >= t0_s) & (self.time_s < t1_s)
        return Recording(self.time_s[m], {k: v[m] for k, v in self.channels.items()},
                         dict(self.units), dict(self.meta))

    def variant(self, j: int) -> Recording:
        """One variant of a batch recording."""
        return Recording(self.time_s, {k: v[..., j] for k, v in self.channels.items()},
                         dict(self.units), dict(self.meta))

    def save(self, path: str | Path) -> Path:
        """Write the recording as HDF5 in the schema (every channel checked against it)."""
        import h5py

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        for name in self.channels:
            check_channel(name, self.units.get(name, ""))
        ensure_space(path, self.time_s.nbytes + sum(a.nbytes for a in self.channels.values()))
        with h5py.File(path, "w") as f:
            d = f.create_dataset("time_s", data=self.time_s)
            d.attrs["unit"] = "s"
            for name, arr in self.channels.items():
                d = f.create_dataset(name, data=arr)
                d.attrs["unit"] = self.units[name]
            attrs = {k: v for k, v in self.meta.items()
                     if k not in ("schema", "palpsim_version")}
            for k, v in file_attrs(extra=attrs).items():
                f.attrs[k] = v
        return path


def load_recording(path: str | Path) -> Recording:
    """Read a recording of either writer into memory.

    A file whose streaming writer was killed opens too (SWMR): rows never written
    (NaN time) are dropped and every channel is cut to the shortest.

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        Not a palpsim recording (no ``time_s`` dataset).
    """
    import h5py

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such recording")
    try:
        f = h5py.File(p, "r", swmr=True)  # also opens a file whose writer was killed
    except OSError:
        f = h5py.File(p, "r")
    with f:
        meta = {k: _py(v) for k, v in f.attrs.items()}
        data = {k: ds[()] for k, ds in f.items() if isinstance(ds, h5py.Dataset)}
        units = {k: str(_py(f[k].attrs.get("unit", ""))) for k in data}
    if "time_s" not in data:
        raise ValueError(f"{p}: not a palpsim recording (no time_s dataset)")
    n = min(len(v) for v in data.values())
    valid = np.flatnonzero(~np.isnan(data["time_s"][:n]))
    n = int(valid[-1]) + 1 if valid.size else 0
    t = data.pop("time_s")[:n]
    units.pop("time_s", None)
    return Recording(t, {k: v[:n] for k, v in data.items()}, units, meta)


def _py(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v

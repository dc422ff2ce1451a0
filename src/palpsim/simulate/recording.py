"""Recordings: named arrays with units, plus the metadata that produced them."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Recording:
    """Time series sampled at the controller ticks.

    ``channels[name]`` has shape (n_samples, n_axes) (or (n_samples, n_axes,
    n_var) for a batch); ``units[name]`` is its unit; ``meta`` holds the resolved
    configuration (TOML text), palpsim version, seed and scenario notes.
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
        return next(iter(self.channels.values())).shape[1]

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
        """Write HDF5 (``.h5``) or NumPy (``.npz``) by suffix; units become attributes."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".npz":
            np.savez_compressed(path, time_s=self.time_s, **self.channels)
            return path
        import h5py

        with h5py.File(path, "w") as f:
            d = f.create_dataset("time_s", data=self.time_s)
            d.attrs["unit"] = "s"
            for name, arr in self.channels.items():
                d = f.create_dataset(name, data=arr)
                d.attrs["unit"] = self.units.get(name, "")
            for k, v in self.meta.items():
                f.attrs[k] = v if isinstance(v, (int, float, str)) else str(v)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        import h5py

        with h5py.File(path, "r") as f:
            t = f["time_s"][()]
            ch = {k: f[k][()] for k in f.keys() if k != "time_s"}
            units = {k: str(f[k].attrs.get("unit", "")) for k in ch}
            meta = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        return cls(t, ch, units, meta)

"""Loss-free streaming of loop samples to HDF5 in the one recording schema, and a replay plot.

The file follows :mod:`palpsim.recording` (channel names and units from
``CHANNELS``, the attributes of ``file_attrs``), as the simulator's
``Recording.save`` does, and is read back by ``palpsim.recording.load_recording``.
Layout: one chunked, resizable dataset per channel (first axis = sample).

Crash safety: the file is written with ``libver="latest"`` in SWMR mode.
Samples go into a preallocated staging buffer of ``flush_interval_s`` worth
of rows; when it is full the rows are appended to every dataset and the file
is flushed. After a ``kill -9`` the file opens (``palpsim.recording.load_recording`` uses
``swmr=True``) with everything up to the last flush. Float datasets are
filled with NaN, and the reader trims rows whose ``time_s`` is NaN and
aligns all channels to the shortest, so a crash in the middle of an append
never shows unwritten rows.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..recording import (
    RecordingSpaceError,
    check_channel,
    ensure_space,
    file_attrs,
    load_recording,
)

__all__ = ["Recorder", "replay"]

TIME_CHANNEL = "time_s"


class Recorder:
    """Append fixed-shape samples to an HDF5 file in flushed chunks.

    Parameters
    ----------
    path : str or Path
        Output file (overwritten).
    channels : mapping
        ``name -> (shape, unit)``: per-sample shape (``()`` for a scalar) and
        unit string. A ``time_s`` channel (s) is always added.
    sample_period_s : float
        Nominal sample period (s), stored and used to size the chunks.
    flush_interval_s : float
        Data older than this (in sample time) is on disk (s).
    attrs : mapping, optional
        Extra file attributes (strings or numbers).
    config : DeviceConfig, optional
        Stored as TOML text in the ``config_toml`` attribute.

    Notes
    -----
    The loop writes a row with ``row = rec.begin_row()``, fills
    ``rec.buffer(name)[row]`` for each channel, then ``rec.end_row()``;
    nothing is allocated per row. Every ``chunk_rows`` rows, ``end_row``
    appends and flushes (one HDF5 write per channel).
    """

    def __init__(self, path: str | Path, channels: Mapping[str, tuple[tuple[int, ...], str]],
                 *, sample_period_s: float, flush_interval_s: float = 0.25,
                 attrs: Mapping[str, Any] | None = None, config: Any = None) -> None:
        if not sample_period_s > 0.0:
            raise ValueError(f"sample_period_s must be > 0, got {sample_period_s!r}")
        if not flush_interval_s > 0.0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        self.path = Path(path)
        self.chunk_rows = max(1, int(math.ceil(flush_interval_s / sample_period_s - 1e-9)))
        chans = {TIME_CHANNEL: ((), "s")}
        chans.update({k: (tuple(v[0]), str(v[1])) for k, v in channels.items()})
        for name, (_, unit) in chans.items():
            check_channel(name, unit)
        self.channels = chans
        self._file = h5py.File(self.path, "w", libver="latest")
        f = self._file
        extra = {"sample_period_s": float(sample_period_s),
                 "flush_interval_s": float(flush_interval_s), "created_unix_s": time.time(),
                 **(attrs or {})}
        for k, v in file_attrs(config, extra).items():
            f.attrs[k] = v
        self._ds: list[h5py.Dataset] = []
        self._buf: dict[str, np.ndarray] = {}
        for name, (shape, unit) in chans.items():
            ds = f.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape),
                                  chunks=(self.chunk_rows, *shape), dtype="f8",
                                  fillvalue=np.nan)
            ds.attrs["unit"] = unit
            self._ds.append(ds)
            self._buf[name] = np.full((self.chunk_rows, *shape), np.nan)
        self._bufs = list(self._buf.values())
        self._chunk_bytes = sum(b.nbytes for b in self._bufs)
        f.swmr_mode = True  # from here on the file is readable at every flush
        self._row = 0
        self.rows_written = 0
        self.closed = False

    def buffer(self, name: str) -> np.ndarray:
        """The staging buffer of a channel, shape ``(chunk_rows, *shape)``."""
        return self._buf[name]

    def begin_row(self) -> int:
        return self._row

    def end_row(self) -> None:
        self._row += 1
        if self._row == self.chunk_rows:
            self._write_chunk()

    def append(self, **values: Any) -> None:
        """Convenience (allocates): write one row from keyword arguments."""
        r = self.begin_row()
        for k, v in values.items():
            self._buf[k][r] = v
        self.end_row()

    def flush(self) -> None:
        """Write the partial chunk (if any) and flush the file."""
        if not self.closed and self._row:
            self._write_chunk()
        elif not self.closed:
            self._file.flush()

    def _write_chunk(self) -> None:
        n, k = self.rows_written, self._row
        try:  # before HDF5 meets a full disk: it cannot close such a file cleanly
            ensure_space(self.path, 2 * self._chunk_bytes)
        except RecordingSpaceError:
            self._row = 0
            self._file.close()  # what was flushed stays readable
            self.closed = True
            raise
        for ds, buf in zip(self._ds, self._bufs):
            ds.resize(n + k, axis=0)
            ds[n:n + k] = buf[:k]
        self._file.flush()
        self.rows_written = n + k
        self._row = 0

    def close(self, final_attrs: Mapping[str, Any] | None = None) -> None:
        """Flush, close, and (optionally) add attributes such as run statistics."""
        if self.closed:
            return
        try:
            self.flush()
        finally:
            self._file.close()
            self.closed = True
        if final_attrs:
            with h5py.File(self.path, "a", libver="latest") as f:
                for k, v in final_attrs.items():
                    f.attrs[k] = _attr_value(v)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _attr_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, (list, tuple)):
        return "; ".join(str(x) for x in v)
    return v


def replay(path: str | Path, out_png: str | Path) -> Path:
    """Plot a recording (positions, forces, pressures, valve voltage) to a PNG.

    Returns
    -------
    Path
        The written image.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = load_recording(path)
    t = rec.time_s
    panels = [
        ("position", [("encoder_position_m", 1e3, "mm"), ("position_m", 1e3, "mm")]),
        ("force", [("measured_force_n", 1.0, "N"), ("reference_force_n", 1.0, "N"),
                   ("force_sensor_n", 1.0, "N")]),
        ("pressure", [("head_pressure_pa", 1e-3, "kPa"), ("rod_pressure_pa", 1e-3, "kPa")]),
        ("valve", [("valve_voltage_v", 1.0, "V")]),
    ]
    panels = [(title, [c for c in chans if c[0] in rec]) for title, chans in panels]
    panels = [pc for pc in panels if pc[1]]
    if not panels:  # a generic recording: one panel per channel
        panels = [(k, [(k, 1.0, rec.units.get(k, ""))]) for k in rec.channels]
    n = max(1, len(panels))
    fig, axes = plt.subplots(n, 1, sharex=True, figsize=(8, 2.2 * n), squeeze=False)
    for ax, (title, chans) in zip(axes[:, 0], panels):
        for name, scale, unit in chans:
            y = np.asarray(rec[name], dtype=float).reshape(len(t), -1) * scale if len(t) \
                else np.zeros((0, 1))
            for j in range(y.shape[1]):
                ax.plot(t, y[:, j], lw=0.8, label=f"{name}[{j}] ({unit})")
        ax.set_ylabel(title)
        ax.legend(fontsize=6, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"{Path(path).name}: {len(t)} samples", fontsize=9)
    fig.tight_layout()
    out = Path(out_png)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out

"""Loss-free streaming of loop samples to HDF5 in the one recording schema, and a replay plot.

The file follows :mod:`palpsim.recording` (channel names and units from
``CHANNELS``, the attributes of ``file_attrs``), as the simulator's
``Recording.save`` does, and is read back by ``palpsim.recording.load_recording``.
Layout: one chunked, resizable dataset per channel (first axis = sample).

The loop never touches the disk. Rows go into a ring of shared memory; a
writer *process* (not a thread: h5py holds the GIL through a write, 6-14 ms a
chunk, which a writer thread would steal from the loop) appends what is new to
the datasets and flushes the file every ``flush_interval_s`` of samples. The
loop's ``end_row`` is a few stores; at each chunk boundary it also checks the
free disk space and whether the writer has kept up. If the writer falls a
whole ring (``buffer_s``) behind, or the disk fills, ``end_row`` raises an
OSError and the loop stops safe: a recording is complete or says where it ends,
never silently holey.

Crash safety: the file is written with ``libver="latest"`` in SWMR mode and
flushed after every append, so it opens after any crash (``load_recording``
uses ``swmr=True``) with everything up to the last flush. If the loop's
process dies (``kill -9``), the writer notices, writes what the ring holds and
closes the file. Float datasets are filled with NaN, and the reader trims rows
whose ``time_s`` is NaN and aligns all channels to the shortest.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from multiprocessing import shared_memory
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

__all__ = ["Recorder", "RecordingOverrun", "replay"]

TIME_CHANNEL = "time_s"
WRITER_START_TIMEOUT_S = 60.0
"""How long the writer process may take to start and create the file (s)."""
CLOSE_TIMEOUT_S = 60.0
"""How long ``flush``/``close`` wait for the writer to drain the ring (s)."""

# the ring's header: int64 words in front of the channel rings
_HEAD, _TAIL, _CLOSING, _FLUSH, _STATUS = range(5)
_HEADER_WORDS = 8
_OK, _FAILED, _DONE = 0, 1, 2


class RecordingOverrun(OSError):
    """The writer did not keep up: a whole ring of samples is still unwritten."""


@dataclass(frozen=True)
class _Spec:
    """What the writer process needs (picklable)."""

    path: str
    shm_name: str
    channels: dict[str, tuple[tuple[int, ...], str]]
    offsets: dict[str, int]
    ring_rows: int
    chunk_rows: int
    attrs: dict[str, Any]
    poll_s: float
    parent_pid: int


def _views(buf, spec_channels, offsets, ring_rows) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    header = np.ndarray((_HEADER_WORDS,), dtype=np.int64, buffer=buf, offset=0)
    rings = {name: np.ndarray((ring_rows, *shape), dtype=np.float64, buffer=buf,
                              offset=offsets[name])
             for name, (shape, _) in spec_channels.items()}
    return header, rings


class Recorder:
    """Append fixed-shape samples to an HDF5 file through a writer process.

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
        Data older than this (in sample time) is on disk (s), once the writer
        keeps up.
    buffer_s : float
        Length of the shared ring (s of samples): how far the writer may fall
        behind (a slow disk, a busy host) before the recording ends.
    attrs : mapping, optional
        Extra file attributes (strings or numbers).
    config : DeviceConfig, optional
        Stored as TOML text in the ``config_toml`` attribute.

    Notes
    -----
    The loop writes a row with ``row = rec.begin_row()``, fills
    ``rec.buffer(name)[row]`` for each channel, then ``rec.end_row()``;
    nothing is allocated per row and nothing waits for the disk.
    """

    def __init__(self, path: str | Path, channels: Mapping[str, tuple[tuple[int, ...], str]],
                 *, sample_period_s: float, flush_interval_s: float = 0.25,
                 buffer_s: float = 4.0, attrs: Mapping[str, Any] | None = None,
                 config: Any = None) -> None:
        if not sample_period_s > 0.0:
            raise ValueError(f"sample_period_s must be > 0, got {sample_period_s!r}")
        if not flush_interval_s > 0.0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if not buffer_s >= 2 * flush_interval_s:
            raise ValueError(f"buffer_s must be >= 2 flush intervals, got {buffer_s!r}")
        self.path = Path(path)
        self.chunk_rows = max(1, int(math.ceil(flush_interval_s / sample_period_s - 1e-9)))
        n_chunks = max(2, int(math.ceil(buffer_s / flush_interval_s - 1e-9)))
        self.ring_rows = self.chunk_rows * n_chunks
        chans = {TIME_CHANNEL: ((), "s")}
        chans.update({k: (tuple(v[0]), str(v[1])) for k, v in channels.items()})
        for name, (_, unit) in chans.items():
            check_channel(name, unit)
        self.channels = chans
        offsets, size = {}, _HEADER_WORDS * 8
        for name, (shape, _) in chans.items():
            offsets[name] = size
            size += self.ring_rows * math.prod(shape) * 8
        self._chunk_bytes = (size - _HEADER_WORDS * 8) // n_chunks
        ensure_space(self.path, 2 * self._chunk_bytes)
        extra = {"sample_period_s": float(sample_period_s),
                 "flush_interval_s": float(flush_interval_s), "created_unix_s": time.time(),
                 **(attrs or {})}
        self._shm = shared_memory.SharedMemory(create=True, size=size)
        self._hdr, self._buf = _views(self._shm.buf, chans, offsets, self.ring_rows)
        self._hdr[:] = 0
        for b in self._buf.values():
            b.fill(np.nan)
        spec = _Spec(str(self.path), self._shm.name, chans, offsets, self.ring_rows,
                     self.chunk_rows, file_attrs(config, extra),
                     poll_s=min(0.05, flush_interval_s / 4), parent_pid=os.getpid())
        self._proc, self._conn = _start_writer(spec)
        self._head = 0
        self._row = 0
        self.closed = False
        self.error: str | None = None
        self._final_rows = 0
        self._released = False

    # -- the loop's side (no allocation, no disk) ---------------------------------
    def buffer(self, name: str) -> np.ndarray:
        """The ring of a channel, shape ``(ring_rows, *shape)``; index it by ``begin_row()``."""
        return self._buf[name]

    def begin_row(self) -> int:
        return self._row

    def end_row(self) -> None:
        if self.closed:
            return
        self._head += 1
        self._hdr[_HEAD] = self._head  # publishes the row to the writer
        self._row = self._head % self.ring_rows
        if self._head % self.chunk_rows == 0:
            self._check_chunk()

    def _check_chunk(self) -> None:
        """At a chunk boundary: the writer is alive and has room, and the disk has space."""
        h = self._hdr
        if h[_STATUS] == _FAILED or not self._proc.is_alive():
            self._fail(OSError(f"recording ended early: {self._writer_error()}"))
        if self._head + self.chunk_rows - int(h[_TAIL]) > self.ring_rows:
            behind = (self._head - int(h[_TAIL])) / self.chunk_rows
            self._fail(RecordingOverrun(
                f"recording ended early: the writer is {behind:.0f} flush intervals behind "
                f"and the ring is full (a disk too slow for this rate)"))
        try:  # before HDF5 meets a full disk: it cannot close such a file cleanly
            ensure_space(self.path, 2 * self._chunk_bytes)
        except RecordingSpaceError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        """Stop taking rows and raise ``exc``; the writer writes what it has and closes the
        file. Nothing waits here (this runs in the loop's tick): ``close`` joins."""
        self.error = str(exc)
        self.closed = True
        self._hdr[_CLOSING] = 1
        raise exc

    # -- everyone's side -------------------------------------------------------
    @property
    def rows_written(self) -> int:
        """Rows on disk (appended and flushed by the writer)."""
        return int(self._hdr[_TAIL]) if not self._released else self._final_rows

    def append(self, **values: Any) -> None:
        """Convenience (allocates): write one row from keyword arguments."""
        r = self.begin_row()
        for k, v in values.items():
            self._buf[k][r] = v
        self.end_row()

    def flush(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Wait until every row so far is on disk (blocks: not for the loop's tick)."""
        if self.closed:
            return
        self._hdr[_FLUSH] = self._head
        deadline = time.monotonic() + timeout_s
        while int(self._hdr[_TAIL]) < self._head:
            if self._hdr[_STATUS] == _FAILED or not self._proc.is_alive():
                raise OSError(f"recording: {self._writer_error()}")
            if time.monotonic() > deadline:
                raise OSError(f"recording: the writer did not flush within {timeout_s:g} s")
            time.sleep(0.002)

    def _writer_error(self) -> str:
        try:
            if self._conn.poll():
                return str(self._conn.recv())
        except (EOFError, OSError):
            pass
        return "the writer process stopped"

    def _finish(self) -> None:
        """Tell the writer to drain and close; wait for it; free the ring."""
        if self._released:
            return
        self._released = self.closed = True
        self._hdr[_CLOSING] = 1
        self._proc.join(CLOSE_TIMEOUT_S)
        if self._proc.is_alive():  # pragma: no cover - a hung disk
            self._proc.terminate()
            self._proc.join(5.0)
        self._final_rows = int(self._hdr[_TAIL])
        failed = self._hdr[_STATUS] == _FAILED or self._proc.exitcode != 0
        message = self._writer_error() if failed else None
        del self._hdr, self._buf
        self._shm.close()
        self._shm.unlink()
        self._conn.close()
        if failed and self.error is None:
            self.error = message
            raise OSError(f"recording: {message}")

    def close(self, final_attrs: Mapping[str, Any] | None = None) -> None:
        """Drain, close, and (optionally) add attributes such as run statistics."""
        if self._released:
            return
        ended_early = self.closed
        self._finish()
        if ended_early:
            return
        if final_attrs:
            with h5py.File(self.path, "a", libver="latest") as f:
                for k, v in final_attrs.items():
                    f.attrs[k] = _attr_value(v)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _start_writer(spec: _Spec):
    """Spawn the writer (a fresh interpreter: forking a process with threads can leave a
    lock held in the child) and wait until it has created the file."""
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_writer_main, args=(spec, child), name="palpsim-recorder",
                       daemon=True)
    proc.start()
    child.close()
    if not parent.poll(WRITER_START_TIMEOUT_S):
        proc.terminate()
        raise OSError(f"{spec.path}: the recording writer did not start")
    msg = parent.recv()
    if msg != "ready":
        proc.join(5.0)
        raise OSError(f"{spec.path}: {msg}")
    return proc, parent


def _stay_out_of_the_loops_way() -> None:
    """Lower the writer's priority and keep it off the CPU the loop pins itself to (the
    highest-numbered one, ``palpsim.runtime.rtcheck``): its HDF5 work then never shares
    a core with the tick."""
    try:
        os.nice(10)
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) > 1:
            os.sched_setaffinity(0, cpus[:-1])
    except (AttributeError, OSError):  # not Linux, or not permitted: best effort
        pass


def _writer_main(spec: _Spec, conn) -> None:  # runs in the writer process
    _stay_out_of_the_loops_way()
    shm = shared_memory.SharedMemory(name=spec.shm_name)  # the parent unlinks it
    hdr, rings = _views(shm.buf, spec.channels, spec.offsets, spec.ring_rows)
    try:
        f = h5py.File(spec.path, "w", libver="latest")
    except OSError as exc:
        hdr[_STATUS] = _FAILED
        conn.send(f"cannot create the recording ({exc})")
        return
    try:
        _write_loop(spec, f, hdr, rings, conn)
    except Exception as exc:  # noqa: BLE001 - reported to the loop, which stops safe
        hdr[_STATUS] = _FAILED
        try:
            conn.send(f"{type(exc).__name__}: {exc}")
        except OSError:
            pass
    finally:
        try:
            f.close()
        finally:
            del hdr, rings
            shm.close()


def _write_loop(spec: _Spec, f, hdr, rings, conn) -> None:
    for k, v in spec.attrs.items():
        f.attrs[k] = v
    ds = {}
    for name, (shape, unit) in spec.channels.items():
        d = f.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape),
                             chunks=(spec.chunk_rows, *shape), dtype="f8", fillvalue=np.nan)
        d.attrs["unit"] = unit
        ds[name] = d
    f.swmr_mode = True  # from here on the file is readable at every flush
    conn.send("ready")
    tail = 0
    while True:
        head = int(hdr[_HEAD])
        closing = bool(hdr[_CLOSING]) or os.getppid() != spec.parent_pid
        wanted = head - tail >= spec.chunk_rows or (
            head > tail and (closing or int(hdr[_FLUSH]) > tail))
        if wanted:
            _append(ds, rings, tail, head, spec.ring_rows)
            f.flush()
            tail = head
            hdr[_TAIL] = tail
        elif closing:
            hdr[_STATUS] = _DONE
            return
        else:
            time.sleep(spec.poll_s)


def _append(ds, rings, tail: int, head: int, ring_rows: int) -> None:
    """Rows ``tail .. head`` of the ring (wrapping) appended to every dataset."""
    n = head - tail
    a = tail % ring_rows
    first = min(n, ring_rows - a)
    for name, d in ds.items():
        d.resize(head, axis=0)
        r = rings[name]
        d[tail:tail + first] = r[a:a + first]
        if first < n:
            d[tail + first:head] = r[:n - first]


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

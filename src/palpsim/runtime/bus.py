"""State bus: the loop publishes one snapshot per tick; viewers read without blocking it.

Single writer, any number of readers, no locks. The latest value lives in a
preallocated float64 array guarded by a sequence counter (a seqlock): the
writer makes the counter odd, copies the snapshot in, makes it even again.
A reader copies the data between two reads of the counter and retries if the
counter was odd or changed, so it always gets a consistent snapshot and the
writer never waits. An optional decimated history ring (every
``history_decimation``-th publish) feeds live plots under the same counter.

All state (counter, ring head, data, history) sits in numpy arrays, so the
bus can be placed over a ``multiprocessing.shared_memory`` buffer for a
viewer in another process (``StateBus(..., buffer=shm.buf)``;
``StateBus.nbytes(...)`` gives the size).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping

import numpy as np

__all__ = ["StateBus"]

_CTRL = 4  # seq, publishes, history head, history count


class StateBus:
    """Latest-value slot plus optional history ring, seqlock-protected.

    Parameters
    ----------
    layout : mapping
        ``field -> shape`` (``()`` for a scalar); every value is float64.
    history : int
        Rows in the decimated history ring (0 = none).
    history_decimation : int
        Every how many publishes a row goes into the history.
    buffer : writable buffer, optional
        Memory to place the bus in (e.g. shared memory); zero-initialised.
    """

    def __init__(self, layout: Mapping[str, tuple[int, ...]], *, history: int = 0,
                 history_decimation: int = 1, buffer=None) -> None:
        if history < 0 or history_decimation < 1:
            raise ValueError("history must be >= 0 and history_decimation >= 1")
        self.layout = {k: tuple(v) for k, v in layout.items()}
        self._slices: dict[str, tuple[slice, tuple[int, ...]]] = {}
        off = 0
        for k, shape in self.layout.items():
            n = int(math.prod(shape))
            self._slices[k] = (slice(off, off + n), shape)
            off += n
        self.size = off
        self.history_rows = int(history)
        self.history_decimation = int(history_decimation)
        nbytes = self.nbytes(layout, history=history)
        raw = np.zeros(nbytes, dtype=np.uint8) if buffer is None \
            else np.frombuffer(buffer, dtype=np.uint8, count=nbytes)
        self._ctrl = raw[:_CTRL * 8].view(np.int64)
        self._data = raw[_CTRL * 8:(_CTRL + off) * 8].view(np.float64)
        self._hist = raw[(_CTRL + off) * 8:].view(np.float64).reshape(self.history_rows, off)
        self.staging = np.zeros(off)  # the writer fills this, then calls publish()
        self._views = {k: self.staging[s].reshape(shape) for k, (s, shape) in
                       self._slices.items()}

    @staticmethod
    def nbytes(layout: Mapping[str, tuple[int, ...]], *, history: int = 0) -> int:
        size = sum(int(math.prod(s)) for s in layout.values())
        return 8 * (_CTRL + size * (1 + history))

    # -- writer (the loop) -------------------------------------------------------
    def field(self, name: str) -> np.ndarray:
        """Writable view of ``name`` in the writer's staging area (fill, then publish)."""
        return self._views[name]

    def publish(self) -> None:
        """Make the staging area the latest snapshot (allocation-free, never blocks)."""
        c = self._ctrl
        c[0] += 1  # odd: write in progress
        np.copyto(self._data, self.staging)
        n = c[1]
        if self.history_rows and n % self.history_decimation == 0:
            head = c[2]
            np.copyto(self._hist[head], self.staging)
            c[2] = (head + 1) % self.history_rows
            if c[3] < self.history_rows:
                c[3] += 1
        c[1] = n + 1
        c[0] += 1  # even: consistent

    # -- readers -----------------------------------------------------------------
    @property
    def publishes(self) -> int:
        return int(self._ctrl[1])

    def read(self, max_tries: int = 10_000) -> dict[str, np.ndarray] | None:
        """A consistent copy of the latest snapshot (``None`` before the first publish)."""
        for i in range(max_tries):
            if i:
                time.sleep(0)  # let the writer finish (readers may wait, the writer never)
            s1 = int(self._ctrl[0])
            if s1 & 1:
                continue
            data = self._data.copy()
            n = int(self._ctrl[1])
            if int(self._ctrl[0]) == s1:
                if n == 0:
                    return None
                return {k: data[s].reshape(shape).copy() if shape else data[s][0].copy()
                        for k, (s, shape) in self._slices.items()}
        raise TimeoutError("state bus: no consistent snapshot (writer too busy)")

    def history(self, max_tries: int = 10_000) -> dict[str, np.ndarray]:
        """The history ring, oldest first: ``field -> array (rows, *shape)``."""
        for i in range(max_tries):
            if i:
                time.sleep(0)
            s1 = int(self._ctrl[0])
            if s1 & 1:
                continue
            head, count = int(self._ctrl[2]), int(self._ctrl[3])
            h = self._hist.copy()
            if int(self._ctrl[0]) == s1:
                idx = (np.arange(count) + (head - count)) % max(1, self.history_rows)
                rows = h[idx]
                return {k: rows[:, s].reshape(count, *shape) for k, (s, shape)
                        in self._slices.items()}
        raise TimeoutError("state bus: no consistent history (writer too busy)")

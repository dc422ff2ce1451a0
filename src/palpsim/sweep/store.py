"""A study's results on disk: a labelled dataset in a Zarr store, written chunk by chunk.

Why Zarr (through xarray): a study's chunk is one Zarr chunk of every variable, a file
of its own, so each finished chunk is written without rewriting anything else, the
driver never holds more than one chunk's results, and a study killed mid-write loses
at most the chunk being written (its status is set only after its data). xarray opens
the store as a labelled dataset (``open_results``): dimension ``variant`` with one
coordinate per varied parameter (a grid study unstacks to one dimension per
parameter), ``setting`` and ``axis`` (an experiment's metric rows) or
``stiffness_n_per_m`` (the limit search's grid), one variable per metric and, where
the paper gives the value, ``<metric>_agrees`` (1 agrees, 0 differs: the experiments'
one verdict). The spec's text, its digest and the palpsim version are attributes.

``chunk_status`` is 0 for a chunk not yet computed, 1 done, 2 failed (its error text in
the attribute ``chunk_errors``). A resumed study computes every chunk not done.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..params import ParameterError
from .spec import LIMIT_EVALUATION, SweepSpec, n_variants

MISSING, DONE, FAILED = 0, 1, 2
FLUSH_S = 1.0
"""Finished chunks are written at most this long after the last write (s): a study
killed meanwhile computes them again."""
FLUSH_CHUNKS = 16
"""... or when this many are kept (the driver's memory stays a few chunks)."""
STORE_NAME = "results.zarr"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("palpsim")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "unknown"


def _tables_of_rows(results: list, metrics: tuple[str, ...] | None) -> dict:
    """Experiment rows of a chunk as arrays: ``{name: (dims, array)}`` and coordinates."""
    first = results[0]
    names = [m for m in dict.fromkeys(r.metric for r in first)
             if metrics is None or m in metrics]
    if metrics is not None:
        missing = [m for m in metrics if m not in names]
        if missing:
            have = ", ".join(dict.fromkeys(r.metric for r in first))
            raise ParameterError(f"sweep.metrics: {missing[0]!r} is not a metric of this "
                                 f"evaluation (it reports: {have})")
    settings = list(dict.fromkeys(r.setting for r in first if r.metric in names))
    axes = list(dict.fromkeys(r.axis for r in first if r.metric in names))
    si = {s: i for i, s in enumerate(settings)}
    ai = {a: i for i, a in enumerate(axes)}
    shape = (len(results), len(settings), len(axes))
    out: dict[str, Any] = {}
    judged = {r.metric for r in first if r.verdict != "n/a" and r.metric in names}
    for name in names:
        out[name] = np.full(shape, np.nan)
        if name in judged:
            out[f"{name}_agrees"] = np.full(shape, np.nan)
    for j, rows in enumerate(results):
        for r in rows:
            if r.metric not in out:
                continue
            k = (j, si[r.setting], ai[r.axis])
            out[r.metric][k] = _float(r.value)
            if r.metric in judged and r.verdict != "n/a":
                out[f"{r.metric}_agrees"][k] = 1.0 if r.verdict == "agrees" else 0.0
    dims = ("variant", "setting", "axis")
    return {"vars": {k: (dims, v) for k, v in out.items()},
            "coords": {"setting": np.array(settings, dtype=object),
                       "axis": np.array(axes, dtype=object)}}


def _tables_of_limits(results: list, metrics: tuple[str, ...] | None) -> dict:
    grid = list(results[0]["grid_n_per_m"])
    want = metrics or ("limit_n_per_m", "stable", "measured_stiffness_n_per_mm")
    out = {}
    if "limit_n_per_m" in want:
        out["limit_n_per_m"] = (("variant",), np.array([r["limit_n_per_m"] for r in results]))
        out["limit_stable_n_per_m"] = (("variant",),
                                       np.array([r["stable_n_per_m"] for r in results]))
    if "stable" in want:
        out["stable"] = (("variant", "stiffness_n_per_m"),
                         np.array([r["grid_stable"] for r in results], float))
    if "measured_stiffness_n_per_mm" in want:
        out["measured_stiffness_n_per_mm"] = (
            ("variant", "stiffness_n_per_m"),
            np.array([r["grid_slope_n_per_mm"] for r in results], float))
    return {"vars": out, "coords": {"stiffness_n_per_m": grid}}


def tables(spec: SweepSpec, results: list) -> dict:
    """A chunk's results as the store's variables (``vars``) and their coordinates."""
    if spec.evaluation == LIMIT_EVALUATION:
        return _tables_of_limits(results, spec.metrics)
    return _tables_of_rows(results, spec.metrics)


def _float(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


class ResultStore:
    """The Zarr store of one study at ``path`` (a directory ending in .zarr)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._arrays: dict[str, Any] = {}  # open arrays of the writer (opening reads JSON)
        self._rw = None
        self._pending: list = []  # finished chunks not yet written (see write)
        self._flushed = time.monotonic()

    # -- creating and opening ---------------------------------------------------
    def create(self, spec: SweepSpec, values: np.ndarray, n_chunks: int) -> None:
        import xarray as xr

        self._arrays, self._rw = {}, None
        n = n_variants(spec)
        coords: dict[str, Any] = {"variant": np.arange(n)}
        for i, key in enumerate(spec.keys):
            coords[key] = ("variant", np.asarray(values[:, i], float))
        ds = xr.Dataset({"chunk_status": (("chunk",), np.zeros(n_chunks, np.int8)),
                         "chunk_compute_s": (("chunk",), np.full(n_chunks, np.nan))},
                        coords=coords)
        ds.attrs.update({
            "spec": spec.text, "spec_digest": spec.digest, "palpsim_version": _version(),
            "evaluation": spec.evaluation, "sampling": spec.sampling,
            "parameters": json.dumps(list(spec.keys)), "chunk_size": spec.chunk_size,
            "n_variants": n, "created_utc": _dt.datetime.now(_dt.UTC).isoformat(),
            "chunk_errors": "{}", "title": spec.title, "spec_dir": spec.spec_dir,
            "base_config": spec.base_toml})
        enc = {"chunk_status": {"chunks": (1,)}, "chunk_compute_s": {"chunks": (1,)},
               "variant": {"chunks": (spec.chunk_size,)}}
        enc.update({k: {"chunks": (spec.chunk_size,)} for k in spec.keys})
        ds.to_zarr(self.path, mode="w", consolidated=False, encoding=enc)

    def exists(self) -> bool:
        return (self.path / "zarr.json").is_file()

    def _group(self, mode: str = "r+"):
        import zarr

        return zarr.open_group(self.path, mode=mode)

    def attrs(self) -> dict:
        return dict(self._group("r").attrs)

    def check_same_spec(self, spec: SweepSpec) -> None:
        a = self.attrs()
        if a.get("spec_digest") != spec.digest:
            raise ParameterError(f"{self.path}: holds results of another spec (digest "
                                 f"{a.get('spec_digest')}, this spec {spec.digest}); "
                                 "use another --out or --overwrite")

    def status(self) -> np.ndarray:
        return np.asarray(self._group("r")["chunk_status"][:])

    def errors(self) -> dict[int, str]:
        return {int(k): v for k, v in json.loads(self.attrs().get("chunk_errors", "{}")).items()}

    # -- writing a chunk --------------------------------------------------------
    def _ensure_variables(self, spec: SweepSpec, tab: dict) -> None:
        import dask.array as da
        import xarray as xr

        g = self._group("r")
        have = set(g.array_keys())
        new = {k: v for k, v in tab["vars"].items() if k not in have}
        if not new:
            return
        n = n_variants(spec)
        data, enc = {}, {}
        for name, (dims, arr) in new.items():
            shape = (n, *arr.shape[1:])
            chunks = (spec.chunk_size, *arr.shape[1:])
            data[name] = (dims, da.full(shape, np.nan, chunks=chunks))
            enc[name] = {"chunks": chunks}
        coords = {k: v for k, v in tab["coords"].items() if k not in have}
        # the study's attributes go along: xarray's append replaces the group's attributes
        ds = xr.Dataset(data, coords=coords, attrs=dict(g.attrs))
        ds.to_zarr(self.path, mode="a", compute=False, consolidated=False, encoding=enc)

    def _array(self, name: str):
        a = self._arrays.get(name)
        if a is None:
            if self._rw is None:
                self._rw = self._group()
            a = self._arrays[name] = self._rw[name]
        return a

    def write(self, spec: SweepSpec, chunk, results: list, compute_s: float = math.nan
              ) -> None:
        """Keep a finished chunk; written with the next :meth:`flush` (at the latest
        ``FLUSH_S`` after the last one: each Zarr write costs about 3.6 ms of CPU, which on
        a machine whose cores run the workers is taken from them)."""
        tab = tables(spec, results)
        if not all(k in self._arrays for k in tab["vars"]):
            self.flush()
            self._ensure_variables(spec, tab)
            for k in tab["vars"]:
                self._array(k)
        self._pending.append((chunk, tab, compute_s))
        if time.monotonic() - self._flushed >= FLUSH_S or len(self._pending) >= FLUSH_CHUNKS:
            self.flush()

    def flush(self) -> None:
        """Write the kept chunks: each run of consecutive chunks in one write per variable,
        then their status (after the data: a study killed before it computes them again)."""
        pending, self._pending = sorted(self._pending, key=lambda p: p[0].index), []
        self._flushed = time.monotonic()
        runs: list[list] = []
        for p in pending:
            if runs and runs[-1][-1][0].index + 1 == p[0].index:
                runs[-1].append(p)
            else:
                runs.append([p])
        for run in runs:
            first, last = run[0][0], run[-1][0]
            for name in run[0][1]["vars"]:
                block = np.concatenate([tab["vars"][name][1] for _, tab, _ in run])
                self._array(name)[first.start:last.stop] = block
            self._array("chunk_compute_s")[first.index:last.index + 1] = [c for *_, c in run]
        for run in runs:
            first, last = run[0][0], run[-1][0]
            self._array("chunk_status")[first.index:last.index + 1] = DONE
        if pending:  # a chunk that failed before and is done now has no error any more
            g = self._group()
            errs = json.loads(g.attrs.get("chunk_errors", "{}"))
            done = {str(c.index) for c, *_ in pending}
            if done & set(errs):
                g.attrs["chunk_errors"] = json.dumps({k: v for k, v in errs.items()
                                                      if k not in done})

    def fail(self, chunk, text: str, compute_s: float = math.nan) -> None:
        self.flush()
        g = self._group()
        self._array("chunk_compute_s")[chunk.index] = compute_s
        errs = json.loads(g.attrs.get("chunk_errors", "{}"))
        errs[str(chunk.index)] = text
        g.attrs["chunk_errors"] = json.dumps(errs)
        self._array("chunk_status")[chunk.index] = FAILED


def open_results(path: str | Path):
    """The study at ``path`` (a .zarr store or the --out directory) as an xarray Dataset;
    a grid study has one dimension per varied parameter."""
    import xarray as xr

    p = Path(path)
    if (p / STORE_NAME).is_dir():
        p = p / STORE_NAME
    if not (p / "zarr.json").is_file():
        raise ParameterError(f"{path}: no study results here")
    ds = xr.open_zarr(p, consolidated=False)
    keys = json.loads(ds.attrs["parameters"])
    if ds.attrs.get("sampling") == "grid" and "variant" in ds.dims:
        per_chunk = ds[["chunk_status", "chunk_compute_s"]]
        ds = ds.drop_vars(list(per_chunk))
        if len(keys) == 1:  # one parameter: its coordinate becomes the dimension
            ds = ds.swap_dims(variant=keys[0]).drop_vars("variant")
        else:
            ds = ds.set_index(variant=keys).unstack("variant")
        ds = ds.merge(per_chunk)
    return ds

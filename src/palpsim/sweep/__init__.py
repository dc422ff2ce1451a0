"""Studies of many closed-loop runs: sweeps, Monte Carlo, stability maps, sensitivity.

One engine (:mod:`.engine`) runs every study's chunks inline, on local processes or on a
Dask cluster; :mod:`.spec` reads ``palpsim sweep``'s TOML spec, :mod:`.store` keeps the
results as a labelled, resumable Zarr dataset, :mod:`.analysis` reads them back
(SALib indices, maps, the report). See docs/sweep.md.
"""

from .engine import (
    Chunk,
    Engine,
    InlineExecutor,
    Tasks,
    chunks_of,
    default_workers,
    run_all,
)
from .evaluate import ConfigSpace, ExperimentEvaluation, LimitEvaluation, Row, VariantSpace
from .spec import SweepSpec, load_spec, parse_spec

__all__ = ["Chunk", "ConfigSpace", "Engine", "ExperimentEvaluation", "InlineExecutor",
           "LimitEvaluation", "Row", "SweepSpec", "Tasks", "VariantSpace", "chunks_of",
           "default_workers", "load_spec", "parse_spec", "run_all"]

"""The last stage of a run: its :class:`~flexarm.simulation.Record` as an ``xarray.Dataset``.

The only stage that needs xarray and pandas (half a second to import): everything before it,
and a batch's summary rows, work on the record's NumPy arrays, so a command imports them only
where a dataset is made (docs/batch.md, benchmarks/RESULTS.md: command line).
"""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd
import xarray as xr

from . import accessor  # noqa: F401 (every dataset flexarm makes has its ds.flexarm accessor)
from .simulation import COORDS, Record

__all__ = ["to_dataset"]


def to_dataset(record: Record) -> xr.Dataset:
    """The run's signals as a dataset: dimensions ``t`` and those of :data:`~flexarm.simulation.COORDS`,
    each signal with its unit and description (``record.meta``), the run's attributes."""
    # The signals are float64 NumPy arrays already: fastpath skips xarray's conversion, which
    # probes every array for a dask array and so imports dask.array (half a second of a
    # `flexarm run`) whenever dask is installed (xarray 2026.9, ``as_compatible_data``).
    variables = {
        name: xr.Variable(("t", dim), record.values[name], {"units": unit, "long_name": doc}, fastpath=True)
        for name, (dim, unit, doc) in record.meta.items()
    }
    coords, indexes = _coordinates(record.t)
    variables.update(coords)
    dims = {"t": record.t.size, **{dim: len(labels) for dim, labels in COORDS.items()}}
    # xarray's constructor merges and aligns its arguments, copying every variable twice (1 ms
    # of a 13 ms simulate). These variables are new and aligned by construction (one time
    # axis, the labels' indexes), so the dataset is assembled from them directly, as xarray's
    # own operations assemble their results (Dataset._construct_direct). tests/test_simulation.py
    # holds it identical to the constructor's dataset and to xarray's internal invariants.
    return xr.Dataset._construct_direct(variables, set(coords), dims, dict(record.attrs), indexes)


@functools.cache
def _label_indexes() -> dict[str, xr.indexes.PandasIndex]:
    """The indexes of the labels of :data:`COORDS` (immutable: every dataset shares them), NumPy string dtype kept."""
    indexes = {}
    for dim, labels in COORDS.items():
        values = np.asarray(labels)
        indexes[dim] = xr.indexes.PandasIndex(pd.Index(values), dim, coord_dtype=values.dtype)
    return indexes


def _coordinates(t: np.ndarray) -> tuple[dict[str, xr.Variable], dict[str, xr.indexes.PandasIndex]]:
    """The dimension coordinates and their indexes: time ``t`` [s] and the labels of :data:`COORDS`.

    New variables for every dataset (a user may change their attributes), from pandas indexes,
    which xarray takes as they are (from arrays it would probe them for dask arrays, importing dask).
    """
    indexes = {"t": xr.indexes.PandasIndex(pd.Index(t), "t"), **_label_indexes()}
    variables = {name: var for index in indexes.values() for name, var in index.create_variables().items()}
    variables["t"].attrs = {"units": "s", "long_name": "time"}
    return variables, indexes

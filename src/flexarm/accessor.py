"""The ``ds.flexarm`` accessor on run datasets: ``ds.flexarm.plot()``, ``.tcp_error()``, ``.summary()``.

Registered on :class:`xarray.Dataset` when flexarm and xarray are both imported, whichever
first (importing flexarm does not import xarray: flexarm's ``__init__`` registers it as xarray
is imported). Matplotlib is imported only when :meth:`FlexarmAccessor.plot` is called::

    ds = flexarm.simulate(flexarm.scenario("sim1", "A"))
    ds.flexarm.summary()["tcp_err_max_mm"]
    fig = ds.flexarm.plot(out="run.png")
"""

from __future__ import annotations

import xarray as xr

from . import metrics

__all__ = ["FlexarmAccessor"]


@xr.register_dataset_accessor("flexarm")
class FlexarmAccessor:
    """Methods of a flexarm run, as ``ds.flexarm.<method>``."""

    def __init__(self, ds: xr.Dataset) -> None:
        self._ds = ds

    def plot(self, **kw: object):  # noqa: ANN201 (a matplotlib Figure; not imported here)
        """Overview figure of the run: :func:`flexarm.plotting.run_plot` (keywords: ``out``)."""
        from .plotting import run_plot

        return run_plot(self._ds, **kw)

    def tcp_error(self) -> xr.DataArray:
        """Distance between the true and the reference tcp at every sample [m] (:func:`flexarm.metrics.tcp_error`)."""
        return metrics.tcp_error(self._ds)

    def summary(self) -> dict[str, float]:
        """Max and RMS tcp error and peak torques (:func:`flexarm.metrics.summary`)."""
        return metrics.summary(self._ds)

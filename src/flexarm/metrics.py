"""Figures of merit of a run: tcp error and peak torques (printed by ``flexarm run``, batch rows).

For people, one unit per quantity: tcp errors in mm, torques in N m, and the names of the
figures say it (``tcp_err_max_mm``); the datasets themselves stay SI (:func:`tcp_error` in m).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .simulation import COORDS, Record

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["tcp_error", "summary", "MM_PER_M"]


def tcp_error(ds: xr.Dataset) -> xr.DataArray:
    """Distance between the true and the reference tcp position at every sample [m]."""
    import xarray as xr

    P, P_ref = (ds[name].transpose("t", ...).values for name in ("P", "P_ref"))
    return xr.DataArray(_tcp_error(P, P_ref), coords={"t": ds["t"]}, dims="t",
                        attrs={"units": "m", "long_name": "tcp error"})


def _tcp_error(P: np.ndarray, P_ref: np.ndarray) -> np.ndarray:
    """:func:`tcp_error`'s values, shape (n,) [m], from tcp positions of shape (n, 2) [m]."""
    return np.hypot(*(P - P_ref).T)


#: Millimetres per metre: tcp errors are given to people in mm.
MM_PER_M = 1e3


def summary(ds: xr.Dataset | Record) -> dict[str, float]:
    """Max and RMS tcp error and peak commanded and applied motor torques per joint.

    ``ds``: a run's dataset, or its :class:`~flexarm.simulation.Record` (the same figures from
    its arrays, without xarray: a batch's summary rows). Keys (the unit last):
    ``tcp_err_max_mm``, ``tcp_err_rms_mm`` [mm], ``tau_m_peak_1_Nm``, ``tau_m_peak_2_Nm``,
    ``u_m_peak_1_Nm``, ``u_m_peak_2_Nm`` [N m].
    """
    if isinstance(ds, Record):
        values = ds.values
    else:
        values = {name: ds[name].transpose("t", ...).values for name in ("P", "P_ref", "tau_m", "u_m")}
    err = _tcp_error(values["P"], values["P_ref"]) * MM_PER_M
    out = {"tcp_err_max_mm": float(err.max()), "tcp_err_rms_mm": float(np.sqrt(np.mean(err**2)))}
    for name in ("tau_m", "u_m"):
        peak = np.abs(values[name]).max(axis=0)
        out.update({f"{name}_peak_{j}_Nm": float(v) for j, v in zip(COORDS["joint"], peak)})
    return out

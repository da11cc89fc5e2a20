"""Figures of merit of a run: tcp error and peak torques (printed by ``flexarm run``, batch rows)."""

from __future__ import annotations

import numpy as np
import xarray as xr

__all__ = ["tcp_error", "summary"]


def tcp_error(ds: xr.Dataset) -> xr.DataArray:
    """Distance between the true and the reference tcp position at every sample [m]."""
    err = np.hypot(*(ds["P"] - ds["P_ref"]).transpose("axis", "t").values)
    return xr.DataArray(err, coords={"t": ds["t"]}, dims="t", attrs={"units": "m", "long_name": "tcp error"})


def summary(ds: xr.Dataset) -> dict[str, float]:
    """Max and RMS tcp error [m] and peak commanded and applied motor torques [N m] per joint."""
    err = tcp_error(ds).values
    out = {"tcp_err_max": float(err.max()), "tcp_err_rms": float(np.sqrt(np.mean(err**2)))}
    for name in ("tau_m", "u_m"):
        peak = np.abs(ds[name].values).max(axis=0)
        out.update({f"{name}_peak_{j}": float(v) for j, v in zip(ds["joint"].values, peak)})
    return out

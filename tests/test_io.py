"""Outputs: atomic writes (nothing partial on failure or Ctrl-C), formats with the same numbers."""

from __future__ import annotations

import numpy as np
import pytest

import flexarm
from flexarm.errors import InputFileError
from flexarm.io import atomic_path, check_destination, format_for, write_dataset


@pytest.mark.parametrize("exc", [RuntimeError("disk full"), KeyboardInterrupt()])
def test_failure_or_ctrl_c_leaves_no_file(tmp_path, exc):
    target = tmp_path / "run.nc"
    with pytest.raises(type(exc)):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half a file")
            raise exc
    assert list(tmp_path.iterdir()) == []


def test_failure_leaves_an_existing_output_untouched(tmp_path):
    target = tmp_path / "run.csv"
    target.write_text("previous result")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_text("new, incomplete")
            raise KeyboardInterrupt
    assert target.read_text() == "previous result"
    assert list(tmp_path.iterdir()) == [target]


def test_interrupted_dataset_write_leaves_no_file(tmp_path, monkeypatch):
    ds = flexarm.simulate(flexarm.scenario("ideal", "A"))

    def interrupted(ds, path):
        path.write_bytes(b"CDF half of it")  # Ctrl-C in the middle of writing
        raise KeyboardInterrupt

    monkeypatch.setattr(flexarm.io, "_write_nc", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_dataset(ds, tmp_path / "run.nc")
    assert list(tmp_path.iterdir()) == []


def test_destinations_checked(tmp_path):
    with pytest.raises(InputFileError, match="does not exist"):
        check_destination(tmp_path / "missing" / "run.nc")
    with pytest.raises(InputFileError, match="is a directory"):
        check_destination(tmp_path)
    with pytest.raises(InputFileError, match="accepted: .nc, .mat, .csv"):
        format_for(tmp_path / "run.xlsx")
    assert format_for(tmp_path / "run.dat", "csv") == "csv"
    with pytest.raises(InputFileError, match="accepted"):
        format_for(tmp_path / "run.nc", "xls")


def test_the_same_numbers_in_every_format(tmp_path):
    import scipy.io
    import xarray as xr

    ds = flexarm.simulate(flexarm.scenario("sim1", "B", seed=2))
    write_dataset(ds, tmp_path / "r.nc")
    write_dataset(ds, tmp_path / "r.mat")
    write_dataset(ds, tmp_path / "r.csv")
    with xr.open_dataset(tmp_path / "r.nc") as nc:
        for name in ds.data_vars:
            np.testing.assert_array_equal(nc[name].values, ds[name].values)
        assert nc.attrs["seed"] == 2 and nc.attrs["scenario"] == "sim1"
    mat = scipy.io.loadmat(tmp_path / "r.mat")
    np.testing.assert_array_equal(mat["acc_meas"], ds["acc_meas"].values)
    np.testing.assert_array_equal(mat["t"][:, 0], ds["t"].values)
    assert str(mat["metadata"]["path"][0, 0][0]) == "B"
    lines = (tmp_path / "r.csv").read_text().splitlines()
    meta = [line for line in lines if line.startswith("#")]
    assert "# seed = 2" in meta and any(line.startswith("# flexarm_version") for line in meta)
    header = lines[len(meta)].split(",")
    table = np.loadtxt(tmp_path / "r.csv", delimiter=",", comments="#", skiprows=len(meta) + 1)
    np.testing.assert_array_equal(table[:, header.index("qm_meas_2")], ds["qm_meas"].values[:, 1])
    np.testing.assert_array_equal(table[:, header.index("P_z")], ds["P"].values[:, 1])

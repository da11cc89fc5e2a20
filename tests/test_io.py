"""Outputs: atomic writes (nothing partial on failure or Ctrl-C); every format reads back the same dataset."""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import flexarm
from flexarm import cli, effects
from flexarm.errors import FlexarmWarning, InputFileError
from flexarm.io import atomic_path, check_destination, format_for, read_dataset, write_dataset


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


@pytest.fixture(scope="module")
def busy() -> xr.Dataset:
    """A run with every effect on, so that every signal carries numbers."""
    return flexarm.simulate(flexarm.scenario("sim2", "B", seed=2, tcp_force=effects.TcpForce(),
                                             motor_chirp=effects.MotorChirp()))


@pytest.mark.parametrize("ext", [".nc", ".mat", ".csv"])
def test_every_format_reads_back_the_same_dataset(tmp_path, busy, ext):
    f = write_dataset(busy, tmp_path / f"r{ext}")
    back = read_dataset(f)
    xr.testing.assert_identical(back, busy)  # signals, dims, labels, units, descriptions, metadata
    for name in busy.variables:
        np.testing.assert_array_equal(back[name].values, busy[name].values)  # bit for bit
    assert back.attrs["settings"] == busy.attrs["settings"] and back.attrs["seed"] == 2
    assert flexarm.scenario_from_dataset(back) == flexarm.scenario_from_dataset(busy)
    # and again from what was read (NetCDF gives NumPy attribute values)
    again = write_dataset(back, tmp_path / f"again{ext}")
    xr.testing.assert_identical(read_dataset(again), busy)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_numbers_read_back_exactly(tmp_path_factory, busy, data):
    tmp = tmp_path_factory.mktemp("numbers")
    small = busy.isel(t=slice(0, data.draw(st.integers(1, 4)))).copy(deep=True)  # not a view of busy
    values = st.floats(allow_nan=False, width=64) | st.sampled_from([0.0, -0.0, 5e-324, 1.7976931348623157e308])
    for name in ("P", "acc_meas", "tau_ripple"):
        shape = small[name].shape
        small[name].values[...] = np.array(data.draw(st.lists(values, min_size=shape[0] * 2, max_size=shape[0] * 2))).reshape(shape)
    for ext in (".nc", ".mat", ".csv"):
        back = read_dataset(write_dataset(small, tmp / f"r{ext}"))
        xr.testing.assert_identical(back, small)
        for name in ("P", "acc_meas", "tau_ripple"):
            assert np.array_equal(np.signbit(back[name].values), np.signbit(small[name].values))


def test_csv_is_a_plain_table_with_its_metadata_beside_it(tmp_path, busy):
    import json

    import pandas as pd

    f = write_dataset(busy, tmp_path / "r.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.csv.json"]
    lines = f.read_text().splitlines()
    assert lines[0].split(",")[:4] == ["t", "P_ref_x", "P_ref_z", "P_x"]  # the header is the first line
    table = pd.read_csv(f)  # plain pandas, no options
    assert table.shape == (busy.sizes["t"], 1 + 2 * len(flexarm.simulation.SIGNALS))
    np.testing.assert_allclose(table["qm_meas_2"], busy["qm_meas"].values[:, 1], rtol=1e-15)
    np.testing.assert_allclose(table["acc_meas_xs"], busy["acc_meas"].values[:, 0], rtol=1e-15)
    np.testing.assert_allclose(table["t"], busy["t"].values, rtol=1e-15)
    meta = json.loads((tmp_path / "r.csv.json").read_text())
    units = {c: v["attrs"]["units"] for v in meta["variables"].values() for c in v["columns"]}
    assert units["t"] == "s" and units["P_x"] == "m" and units["F_tcp_z"] == "N" and units["acc_meas_zs"] == "m/s^2"
    assert set(units) == set(table.columns)
    assert meta["attrs"]["seed"] == 2 and meta["attrs"]["scenario"] == "sim2" and meta["attrs"]["path"] == "B"


def test_mat_has_units_and_metadata_for_matlab(tmp_path, busy):
    import scipy.io

    m = scipy.io.loadmat(write_dataset(busy, tmp_path / "r.mat"), simplify_cells=True)
    assert m["P"].shape == (busy.sizes["t"], 2) and m["t"].shape == (busy.sizes["t"],)
    assert m["metadata"]["path"] == "B" and m["metadata"]["seed"] == 2
    assert m["metadata"]["units"]["acc_meas"] == "m/s^2" and m["metadata"]["units"]["tau_chirp"] == "N m"


def test_format_given_for_another_extension(tmp_path, busy):
    f = write_dataset(busy, tmp_path / "r.dat", "csv")
    assert (tmp_path / "r.dat.json").is_file()
    xr.testing.assert_identical(read_dataset(f, "csv"), busy)
    with pytest.raises(InputFileError, match="unknown run-file extension '.dat'"):
        read_dataset(f)


def test_unreadable_run_files(tmp_path, busy):
    with pytest.raises(InputFileError, match="run file not found"):
        read_dataset(tmp_path / "none.nc")
    f = write_dataset(busy, tmp_path / "r.csv")
    (tmp_path / "r.csv.json").unlink()
    with pytest.raises(InputFileError, match=r"metadata file r\.csv\.json is missing"):
        read_dataset(f)
    for ext, content in ((".nc", b"not netcdf"), (".mat", b"not matlab"), (".csv", b"t,x\n1,2\n")):
        bad = tmp_path / f"bad{ext}"
        bad.write_bytes(content)
        if ext == ".csv":  # a sidecar that fits the table, whose columns do not fit the sidecar
            (tmp_path / "bad.csv.json").write_text(json.dumps({
                "rows": 1, "sha256": hashlib.sha256(content).hexdigest(),
                "variables": {"t": {"dims": ["t"], "attrs": {}, "columns": ["t"]},
                              "P": {"dims": ["t", "axis"], "attrs": {}, "columns": ["P_x", "P_z"]}}}))
        with pytest.raises(InputFileError) as exc:
            read_dataset(bad)
        assert str(bad) in str(exc.value) and "\n" not in str(exc.value)


@contextlib.contextmanager
def file_size_limit(nbytes: int):
    """Files of this process limited to ``nbytes`` (RLIMIT_FSIZE): a write beyond fails as on a
    full disk, with an OSError from the system (EFBIG), for every library that writes."""
    resource = pytest.importorskip("resource")
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the kernel stops the process
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)


@pytest.mark.parametrize("ext", [".nc", ".mat", ".csv"])
def test_a_full_disk_is_the_systems_oserror_in_every_format(tmp_path, busy, ext):
    with file_size_limit(64 * 1024), pytest.raises(OSError) as exc:  # the files are about 1 MB
        write_dataset(busy, tmp_path / f"r{ext}")
    assert exc.value.errno == errno.EFBIG  # not netCDF4's "RuntimeError: NetCDF: HDF error"
    assert list(tmp_path.iterdir()) == []


def test_another_netcdf_failure_is_one_oserror_naming_the_file(tmp_path, busy, monkeypatch):
    import netCDF4

    def failing(path, mode, format):  # noqa: A002, ANN001, ANN202
        raise RuntimeError("NetCDF: HDF error")  # what netCDF4 raises, here with room to spare

    monkeypatch.setattr(netCDF4, "Dataset", failing)
    with pytest.raises(OSError) as exc:
        write_dataset(busy, tmp_path / "r.nc")
    assert str(exc.value) == f"{tmp_path / 'r.nc'}: cannot write the nc file (NetCDF: HDF error)"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("ext", [".nc", ".mat", ".csv"])
def test_the_same_run_gives_the_same_bytes(tmp_path, busy, ext):
    a, b = (write_dataset(busy, tmp_path / f"{name}{ext}").read_bytes() for name in ("a", "b"))
    assert a == b


def test_a_full_disk_is_one_line_of_the_command_line(tmp_path, capsys, busy):
    with file_size_limit(64 * 1024):
        status = cli.main(["run", "--scenario", "sim1", "--path", "A", "--out", str(tmp_path / "r.nc")])
    err = capsys.readouterr().err
    assert status == 1 and err == f"flexarm run: error: [Errno {errno.EFBIG}] {os.strerror(errno.EFBIG)}\n"
    assert list(tmp_path.iterdir()) == []


def test_csv_records_its_rows_and_hash_and_a_foreign_sidecar_is_refused(tmp_path, busy):
    other = busy.copy(deep=True)
    other.attrs["seed"] = 9
    other["P"].values[-1, 0] += 1e-3  # another run of the same length
    for name, ds in (("mine", busy), ("other", other), ("short", busy.isel(t=slice(0, 500)))):
        (tmp_path / name).mkdir()
        write_dataset(ds, tmp_path / name / "r.csv")
    meta = json.loads((tmp_path / "mine" / "r.csv.json").read_text())
    assert meta["rows"] == busy.sizes["t"]
    assert meta["sha256"] == hashlib.sha256((tmp_path / "mine" / "r.csv").read_bytes()).hexdigest()
    mine = tmp_path / "mine" / "r.csv"
    for name, match in (("other", "its bytes do not match the SHA-256 that its metadata file r.csv.json records"),
                        ("short", f"has {busy.sizes['t']} data rows where its metadata file r.csv.json records 500")):
        shutil.copy(tmp_path / name / "r.csv.json", tmp_path / "mine" / "r.csv.json")
        with pytest.raises(InputFileError, match="metadata of another run") as exc:
            read_dataset(mine)
        assert str(exc.value).startswith(f"{mine}: {match}") and "\n" not in str(exc.value)


def test_a_csv_cut_short_or_changed_is_refused(tmp_path, busy):
    f = write_dataset(busy, tmp_path / "r.csv")
    good = f.read_bytes()
    lines = good.splitlines(keepends=True)
    f.write_bytes(b"".join(lines[:1000]))  # the header and 999 rows
    with pytest.raises(InputFileError, match=f"has 999 data rows where .* records {busy.sizes['t']}"):
        read_dataset(f)
    f.write_bytes(good[:-5])  # cut inside the last row
    with pytest.raises(InputFileError, match="do not match the SHA-256"):
        read_dataset(f)
    f.write_bytes(good.replace(b"\n0,", b"\n-0,", 1))  # one number changed, same rows
    with pytest.raises(InputFileError, match="do not match the SHA-256"):
        read_dataset(f)
    f.write_bytes(good)
    xr.testing.assert_identical(read_dataset(f), busy)


def test_an_interrupted_csv_write_never_leaves_a_pair_that_reads(tmp_path, busy, monkeypatch):
    f = write_dataset(busy, tmp_path / "r.csv")
    old_csv, old_meta = f.read_bytes(), (tmp_path / "r.csv.json").read_bytes()
    renamed = []
    replace = os.replace

    def interrupted_after_first(src, dst):  # Ctrl-C between the two renames
        if renamed:
            raise KeyboardInterrupt
        renamed.append(Path(dst).name)
        replace(src, dst)

    monkeypatch.setattr(os, "replace", interrupted_after_first)
    with pytest.raises(KeyboardInterrupt):
        write_dataset(busy.isel(t=slice(0, 100)), f)
    monkeypatch.undo()
    assert renamed == ["r.csv"]  # the CSV first, its sidecar last
    assert f.read_bytes() != old_csv and (tmp_path / "r.csv.json").read_bytes() == old_meta
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.csv.json"]
    with pytest.raises(InputFileError, match="has 100 data rows where"):
        read_dataset(f)


def test_a_sidecar_without_its_hash_reads_with_a_warning(tmp_path, busy):
    f = write_dataset(busy, tmp_path / "r.csv")
    meta = json.loads((tmp_path / "r.csv.json").read_text())
    del meta["rows"], meta["sha256"]  # as flexarm wrote it before the check
    (tmp_path / "r.csv.json").write_text(json.dumps(meta))
    with pytest.warns(FlexarmWarning, match=r"r\.csv\.json: records no row count and hash of r\.csv"):
        back = read_dataset(f)
    xr.testing.assert_identical(back, busy)

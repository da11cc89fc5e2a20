"""Writing and reading run datasets: NetCDF, MATLAB and CSV (docs/model.md section 10 names).

Each format reads back into the same dataset (:func:`read_dataset`); docs/formats.md
describes the files.

Every file is written to a temporary file beside its destination and renamed into place only
when complete, so a failure or Ctrl-C never leaves a partial or damaged output. A destination
given as a symbolic link is the file it points to: that file is written, the link kept.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import io
import json
import os
import secrets
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from .errors import FlexarmError, FlexarmWarning, InputFileError, shown

if TYPE_CHECKING:
    import xarray as xr

__all__ = [
    "FORMATS", "write_dataset", "read_dataset", "sidecar", "atomic_path", "check_destination", "check_directory",
    "remove_stale_parts", "format_for",
]

Format = Literal["nc", "mat", "csv"]
#: Output formats by file extension.
FORMATS: dict[str, Format] = {".nc": "nc", ".mat": "mat", ".csv": "csv"}
#: Dataset attributes recorded in every format.
METADATA = ("scenario", "scenario_version", "path", "seed", "ts", "controller", "flexarm_version", "platform",
            "settings")


def _file_name(target: str | os.PathLike) -> Path:
    """``target`` as a Path; a name with a null character (no file system takes one) is refused."""
    if "\0" in os.fspath(target):
        raise InputFileError(f"{shown(os.fspath(target))}: a file name cannot contain a null character")
    return Path(target)


def check_destination(target: str | os.PathLike) -> Path:
    """Refuse, before any work, an output whose directory is missing or not writable; return
    the file to write: ``target``, or the file a symbolic link ``target`` points to (written
    in its place, the link kept). A ``.csv`` run file's metadata file (:func:`sidecar`) is
    checked too.

    Raises
    ------
    InputFileError
        Naming the file and what is wrong with it or its directory.
    """
    given = target = _file_name(target)
    if target.is_symlink():
        try:
            target = target.resolve()
        except (OSError, RuntimeError) as exc:  # RuntimeError: a loop of links (Python < 3.13)
            raise InputFileError(f"{target}: cannot follow the symbolic link ({exc})") from None
    directory = target.parent
    if not directory.is_dir():
        raise InputFileError(f"{target}: cannot write, directory {directory} does not exist")
    if not os.access(directory, os.W_OK | os.X_OK):
        raise InputFileError(f"{target}: cannot write, directory {directory} is not writable")
    if target.is_dir():
        raise InputFileError(f"{target}: is a directory, not an output file")
    if target.exists() and not target.is_file():  # a device or a pipe: renaming onto it would replace it
        raise InputFileError(f"{target}: is not a regular file (a device, pipe or socket); give a file name")
    if given.suffix.lower() == ".csv":  # beside the name given, where write_dataset puts it
        check_destination(sidecar(given))
    return target


def check_directory(target: str | os.PathLike) -> Path:
    """Refuse, before any work, an output directory that cannot be created or written.

    ``target`` may exist (then it must be a writable directory) or not (then its nearest
    existing ancestor must be a writable directory, so that it can be created).

    Raises
    ------
    InputFileError
        Naming the directory and what is wrong.
    """
    target = _file_name(target)
    if target.exists():
        if not target.is_dir():
            raise InputFileError(f"{target}: exists and is not a directory")
        if not os.access(target, os.W_OK | os.X_OK):
            raise InputFileError(f"{target}: cannot write, the directory is not writable")
        return target
    ancestor = target.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InputFileError(f"{target}: cannot create, {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise InputFileError(f"{target}: cannot create, directory {ancestor} is not writable")
    return target


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike, *, remove_stale: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` on success only.

    The temporary file is ``.NAME.PID-RANDOM.part`` (RANDOM: 16 hexadecimal digits); leftovers
    of processes that no longer exist (killed while writing ``target``) are removed first
    (:func:`remove_stale_parts`), unless ``remove_stale`` is false (a writer of many files into
    one directory, which cleans it once: the search lists the whole directory). Its name is
    chosen before it is created, so that an exception at any point after its creation (a
    signal, raised as one, arrives between any two lines) removes it.

    Raises
    ------
    InputFileError
        The destination directory does not exist or is not writable.
    """
    target = check_destination(target)
    if remove_stale:
        remove_stale_parts(target.parent, target.name)
    tmp_path = target.with_name(f".{target.name}.{os.getpid()}-{secrets.token_hex(8)}{PART_SUFFIX}")
    try:
        try:  # the usual mode of a new file: 0666 less the umask
            os.close(os.open(tmp_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except OSError as exc:
            raise InputFileError(f"{target}: cannot write: {exc.strerror}") from None
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


#: Suffix of the temporary files of :func:`atomic_path`.
PART_SUFFIX = ".part"


def remove_stale_parts(directory: str | os.PathLike, name: str | None = None) -> list[Path]:
    """Remove the temporary files that killed writers left in ``directory`` (of ``name`` only,
    if given); return them.

    A temporary file is stale when the process named in it (``.NAME.PID-RANDOM.part``) no longer
    exists, or when it names none (older versions). Files of running processes are kept, so
    two processes writing into one directory do not disturb each other.
    """
    pattern = f".{glob.escape(name)}.*{PART_SUFFIX}" if name is not None else f".*{PART_SUFFIX}"
    removed = []
    for part in Path(directory).glob(pattern):
        pid = part.name[: -len(PART_SUFFIX)].rpartition(".")[2].partition("-")[0]
        if pid.isdigit() and _alive(int(pid)):
            continue
        with contextlib.suppress(OSError):
            part.unlink()
            removed.append(part)
    return removed


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):  # gone, or no process could have that number
        return False
    except PermissionError:  # another user's process
        return True
    return True


def format_for(path: str | os.PathLike, fmt: str | None = None) -> Format:
    """The output format: ``fmt`` if given, else from the file's extension."""
    if fmt is not None:
        if fmt not in FORMATS.values():
            raise InputFileError(f"format {shown(fmt)}: accepted: {', '.join(FORMATS.values())}")
        return fmt  # type: ignore[return-value]
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise InputFileError(
            f"{path}: unknown run-file extension {shown(ext or '(none)')}; accepted: "
            f"{', '.join(FORMATS)} (or give --format)"
        )
    return FORMATS[ext]


def write_dataset(ds: xr.Dataset, path: str | os.PathLike, fmt: str | None = None) -> Path:
    """Write a run's dataset as NetCDF (``.nc``), MATLAB (``.mat``) or CSV (``.csv``).

    The same numbers in every format (CSV with 17 significant digits) and everything else
    :func:`read_dataset` needs to rebuild the same dataset (dimensions, labels, units,
    descriptions and the run's metadata: scenario, path, seed, Ts, version, settings): in the
    file itself for NetCDF and MATLAB, in a JSON file beside a CSV (:func:`sidecar`), so that
    the CSV is a plain table whose first line is the header. docs/formats.md describes the files.
    """
    path = Path(path)
    kind = format_for(path, fmt)
    if kind == "csv":
        # the CSV renamed into place first, its sidecar last: interrupted between the two, the
        # new CSV is beside the old sidecar (or none), whose hash read_dataset then refuses
        with atomic_path(sidecar(path)) as tmp_meta, atomic_path(path) as tmp:
            _write_csv(ds, tmp, tmp_meta, path.name)
        return path
    with atomic_path(path) as tmp:
        try:
            (_write_nc if kind == "nc" else _write_mat)(ds, tmp)
        except RuntimeError as exc:  # netCDF4's "NetCDF: HDF error" where the system gave no cause
            raise OSError(f"{path}: cannot write the {kind} file ({exc})") from exc
    return path


def sidecar(path: str | os.PathLike) -> Path:
    """The JSON file beside a CSV run file that holds its metadata and units: ``run.csv.json``.

    It also records the CSV's number of data rows (``rows``) and the SHA-256 of its bytes
    (``sha256``), which :func:`read_dataset` checks: a CSV cut short or changed, or a sidecar
    of another run, is refused.
    """
    path = Path(path)
    return path.with_name(path.name + ".json")


def _signals(ds: xr.Dataset) -> list[str]:
    return [name for name in ds.data_vars if ds[name].dims[0] == "t"]


def _plain(value: object) -> object:
    """A JSON-ready attribute value (NumPy scalars from a NetCDF file become Python numbers)."""
    return value.item() if isinstance(value, np.generic) else value


def _layout(ds: xr.Dataset) -> dict[str, object]:
    """What a file needs besides the numbers to rebuild the dataset (JSON-ready)."""
    def attrs(a: dict) -> dict:
        return {k: _plain(v) for k, v in a.items()}

    return {
        "attrs": attrs(ds.attrs),
        "coords": {name: {"values": [_plain(v) for v in c.values], "attrs": attrs(c.attrs)}
                   for name, c in ds.coords.items() if name != "t"},
        "variables": {name: {"dims": list(ds[name].dims), "attrs": attrs(ds[name].attrs)}
                      for name in ["t", *_signals(ds)]},
    }


def _columns(ds: xr.Dataset, name: str) -> list[str]:
    """CSV column names of a signal: ``t``, or ``<name>_<label>`` per label of its second dimension."""
    da = ds[name]
    return [name] if da.ndim == 1 else [f"{name}_{label}" for label in da[da.dims[1]].values]


def _from_layout(layout: dict, data: dict[str, np.ndarray]) -> xr.Dataset:
    """The dataset from a :func:`_layout` and each variable's values (t first, then 2-D signals)."""
    coords = {name: (name, c["values"], c["attrs"]) for name, c in layout["coords"].items()}
    variables = layout["variables"]
    n = np.asarray(data["t"]).size
    t = variables["t"]
    coords["t"] = ("t", np.asarray(data["t"], dtype=float).reshape(n), t["attrs"])
    data_vars = {name: (tuple(v["dims"]), np.asarray(data[name], dtype=float).reshape(n, -1), v["attrs"])
                 for name, v in variables.items() if name != "t"}
    import xarray as xr

    return xr.Dataset(data_vars, coords=coords, attrs=layout["attrs"])


def _write_nc(ds: xr.Dataset, path: Path) -> None:
    """NetCDF-4 through the netCDF4 library, in the layout ``xarray.open_dataset`` reads back.

    Written directly rather than by ``Dataset.to_netcdf``, whose dask-scheduler probe imports
    dask.distributed on every write: 0.15 s of a 1.3 s ``flexarm run``.

    Raises
    ------
    OSError
        The system refused the writing (no space left, a quota, a file size limit): its own
        error, as for the other formats (:func:`_raise_system_error`).
    RuntimeError
        netCDF4 failed otherwise.
    """
    import netCDF4

    try:
        with netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
            for dim, size in ds.sizes.items():
                nc.createDimension(dim, size)
            for name, var in ds.variables.items():
                if var.dtype.kind in "OUS":
                    out = nc.createVariable(name, str, var.dims)
                    out[:] = np.asarray(var.values, dtype=object)
                else:
                    out = nc.createVariable(name, var.dtype, var.dims)
                    out[:] = var.values
                out.setncatts(var.attrs)
            nc.setncatts(ds.attrs)
    except (RuntimeError, OSError):  # netCDF4's errors ("NetCDF: HDF error") name no cause
        _raise_system_error(path, ds.nbytes)
        raise


def _raise_system_error(path: Path, nbytes: int) -> None:
    """Raise the system's error behind a failed write of ``path``, if any: found by writing
    ``nbytes`` (at least what the file needs) more to it with Python, which a full disk, a
    quota or a file size limit refuse too, with their errno.

    The HDF5 library reports every failed write as ``NetCDF: HDF error``, without the cause.
    """
    chunk = bytes(_PROBE_CHUNK)
    with open(path, "ab") as fh:
        fh.writelines(chunk for _ in range(0, max(nbytes, 1), _PROBE_CHUNK))


#: Bytes written at a time by :func:`_raise_system_error` [bytes].
_PROBE_CHUNK = 1 << 20


def _write_mat(ds: xr.Dataset, path: Path) -> None:
    """Each signal a (samples, 2) matrix under its own name, ``t`` a column, and a ``metadata``
    struct: the run's attributes, ``units`` (per signal) and ``layout`` (JSON, for reading back)."""
    from scipy.io import savemat

    mdict: dict[str, object] = {"t": ds["t"].values[:, None]}
    for name in _signals(ds):
        mdict[name] = ds[name].values
    metadata = {k: _plain(ds.attrs[k]) for k in METADATA if k in ds.attrs}
    metadata["units"] = {name: ds[name].attrs.get("units", "") for name in ["t", *_signals(ds)]}
    metadata["layout"] = json.dumps(_layout(ds))
    mdict["metadata"] = metadata
    with open(path, "wb") as fh:
        savemat(fh, mdict, do_compression=True, oned_as="column")


def _write_csv(ds: xr.Dataset, path: Path, meta: Path, name: str) -> None:
    """The table (header first, one column per signal and label) and its JSON metadata file,
    which records the table's number of rows and the SHA-256 of its bytes (:func:`sidecar`)."""
    names = ["t", *_signals(ds)]
    header = [c for n in names for c in _columns(ds, n)]
    table = np.column_stack([ds[n].values.reshape(ds.sizes["t"], -1) for n in names])
    text = io.StringIO(newline="")
    np.savetxt(text, table, delimiter=",", fmt="%.17g", header=",".join(header), comments="")
    content = text.getvalue().encode("utf-8")
    path.write_bytes(content)
    layout = _layout(ds)
    for n in names:
        layout["variables"][n]["columns"] = _columns(ds, n)
    document = {"description": f"metadata of the flexarm run file {name} (docs/formats.md)",
                "rows": table.shape[0], "sha256": hashlib.sha256(content).hexdigest(), **layout}
    meta.write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")


def read_dataset(path: str | os.PathLike, fmt: str | None = None) -> xr.Dataset:
    """Read a run file written by :func:`write_dataset` back into the same dataset.

    NetCDF (``.nc``), MATLAB (``.mat``) or CSV (``.csv``, with its JSON file beside it, see
    :func:`sidecar`), by extension or ``fmt``: the same signals, dimensions, labels, units,
    descriptions and metadata, the same numbers.

    Raises
    ------
    InputFileError
        The file (or a CSV's JSON file) is missing, or is not a flexarm run file of its format.
    """
    path = Path(path)
    kind = format_for(path, fmt)
    if not path.is_file():
        raise InputFileError(f"{path}: run file not found")
    reader = {"nc": _read_nc, "mat": _read_mat, "csv": _read_csv}[kind]
    try:
        return reader(path)
    except FlexarmError:
        raise
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise InputFileError(f"{path}: not a flexarm {kind} run file ({type(exc).__name__}: {exc})") from None


def _read_nc(path: Path) -> xr.Dataset:
    import xarray as xr

    with xr.open_dataset(path, engine="netcdf4") as ds:
        ds = ds.load()
    for name, c in ds.coords.items():  # labels come back as object arrays of str
        if c.dtype == object:
            ds[name] = c.astype(str)
    return ds


def _read_mat(path: Path) -> xr.Dataset:
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        m = loadmat(path, simplify_cells=True)
    except MatReadError as exc:
        raise ValueError(exc) from None
    layout = json.loads(m["metadata"]["layout"])
    return _from_layout(layout, {name: m[name] for name in layout["variables"]})


def _read_csv(path: Path) -> xr.Dataset:
    meta = sidecar(path)
    if not meta.is_file():
        raise InputFileError(f"{path}: its metadata file {meta.name} is missing (flexarm writes it beside "
                             "the CSV; it holds the units, labels and settings needed to read the run back)")
    try:
        layout = json.loads(meta.read_text("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputFileError(f"{meta}: unreadable metadata file ({exc})") from None
    content = path.read_bytes()
    _check_csv(path, meta, layout, content)
    lines = content.decode("utf-8-sig").splitlines()
    header = lines[0].strip().split(",") if lines else []
    table = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    data = {}
    for name, v in layout["variables"].items():
        missing = [c for c in v["columns"] if c not in header]
        if missing:
            raise InputFileError(f"{path}: column(s) {', '.join(missing)} of {meta.name} missing from the header")
        data[name] = table[:, [header.index(c) for c in v["columns"]]]
        v.pop("columns")
    return _from_layout(layout, data)


def _check_csv(path: Path, meta: Path, layout: dict, content: bytes) -> None:
    """Refuse a CSV whose row count or SHA-256 is not the one its metadata file records.

    A metadata file without them (written by an earlier flexarm) cannot be checked: the CSV is
    read with a :class:`~flexarm.errors.FlexarmWarning` (docs/formats.md).
    """
    if "sha256" not in layout:
        warnings.warn(f"{meta}: records no row count and hash of {path.name} (written by an earlier flexarm), "
                      "so the pair cannot be checked; write it again to add them", FlexarmWarning, stacklevel=4)
        return
    rows = max(len(content.splitlines()) - 1, 0)  # the lines after the header
    if rows != layout.get("rows"):
        raise InputFileError(f"{path}: has {rows} data rows where its metadata file {meta.name} records "
                             f"{shown(layout.get('rows'))} (a CSV cut short or changed, or the metadata of another run)")
    if hashlib.sha256(content).hexdigest() != layout["sha256"]:
        raise InputFileError(f"{path}: its bytes do not match the SHA-256 that its metadata file {meta.name} "
                             "records (a CSV changed after writing, or the metadata of another run)")

"""Monte Carlo studies: many runs of one scenario, recorded as they finish, restartable and growable.

:func:`batch` maps :func:`flexarm.simulate` over runs with :func:`flexarm.schedulers.map_runs`:
``"serial"`` runs in this process, ``"local"`` (default) in this process and worker processes
forked from it, and an address (``"tcp://host:8786"``) on a running Dask scheduler.

A run is identified by its path and its index on that path: run ``r`` of path ``p`` takes its
seeds from ``numpy.random.SeedSequence(seed, spawn_key=(key(p), r))``, where ``key(p)`` is
a hash of the path's identity (the name of a predefined path, the content of a CSV file): the
scenario seed, and for scenarios with model errors a uniform draw of the relative errors
within +/- the scenario's range. So a run's numbers depend neither on the scheduler, the
worker count or the order of completion, nor on the number of runs or the other paths of the
study: path A's run 7 is the same run in a study of 20 or 1000 runs, of A alone or of A and B.

Layout of the study directory (``<k>`` is the path's position in ``paths``, from 0)::

    DIR/study.json             settings (CSV path files with their sha256), options as given, commands, versions
    DIR/study.lock             held (flock) by the command writing the study: its pid, host and command
    DIR/records/<k>/<r>.json   one record per finished run, written as it completes (write-then-rename)
    DIR/runs/<k>/<r>.nc        the run's signals (keep_signals)
    DIR/summary.csv            one row per run, by path then run (rebuilt from the records at the end)

A study killed at any moment loses only the runs in flight (the chunks of up to
:data:`~flexarm.schedulers.RUNS_PER_TASK` runs that workers hold); the same command started again skips the
recorded runs and completes; with more ``runs`` it computes only the new ones. A record carries
a checksum (sha256 of its content and of the study's identity): a damaged record (an empty or
truncated file), an edited one or one of another study is computed again, with a
:class:`FlexarmWarning`. A directory holding a different study (other settings, however given:
options, parameter or scenario files; an edited CSV path file; another version of flexarm) is
refused, and so is a directory in use by another command (one command at a time holds a study:
an exclusive lock of ``study.lock`` that the system releases when the holder ends, however).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import numbers
import os
import shlex
import socket
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .effects import MODEL_ERROR_FIELDS, ModelError
from .errors import FlexarmError, FlexarmWarning, InputFileError, StudyError, shown
from .io import atomic_path, check_directory, remove_stale_parts
from .parameters import read_text_file
from .scenarios import MAX_SEED
from .schedulers import WORKER_TIMEOUT, Runner, map_runs

__all__ = [
    "Study",
    "batch",
    "run_one",
    "map_runs",
    "read_summary",
    "error_distribution",
    "SUMMARY_COLUMNS",
    "MAX_RUNS",
]

_METRICS = ("tcp_err_max_mm", "tcp_err_rms_mm", "tau_m_peak_1_Nm", "tau_m_peak_2_Nm", "u_m_peak_1_Nm", "u_m_peak_2_Nm")
#: Columns of summary.csv, in order (``run``: the run's index on its path).
SUMMARY_COLUMNS = (
    ("run", "scenario", "path", "seed", "status")
    + tuple(f"err_{n}" for n in MODEL_ERROR_FIELDS)
    + _METRICS
    + ("error",)
)
#: Layout of the study directory and of the seeding (2: records per path, seeds by path and
#: run; 1, flexarm <= 0.1 before it: one global run index).
STUDY_FORMAT = 2
#: Most runs of one study (all paths): each is a record file, and the directory is listed on
#: every start; beyond this a study is better split into several directories.
MAX_RUNS = 1_000_000
#: The lock file of a study directory (:func:`_hold`).
LOCK_FILE = "study.lock"
#: Seconds a refused command waits for the holder of a study to write its name into the lock
#: file (it does so microseconds after taking the lock).
_HOLDER_WAIT = 1.0


@dataclass(frozen=True)
class Study:
    """The settings of a study: what makes two studies the same one.

    Attributes
    ----------
    scenario : str
        Registered scenario name.
    paths : tuple of str
        Paths (names ``A``-``D`` or CSV files); each gets ``runs`` runs. A single string is
        one path.
    runs : int
        Runs per path.
    seed : int
        The study's seed, 0 <= seed <= 2**63 - 1.
    keep_signals : bool
        Keep each run's dataset as ``runs/<k>/<r>.nc``.
    params : dict or None
        Parameter overrides as read from a TOML file (``{"robot": {...}, "controller": {...}}``).
    ts : float or None
        Sample period override [s].
    model_error : dict or None
        Ranges of the relative model errors (``{"k_low": 0.2, ...}``, fields of
        :class:`~flexarm.effects.ModelError`, each in [0, 1) or a pair of them) replacing the
        scenario's own.
    config : str or path-like or None
        A scenario file (its text, or the file, read here): every setting of the runs, as
        ``flexarm info --toml`` writes it; then ``scenario`` may be None (the file's ``name``).
        Its path is replaced by each of ``paths``, its seed by each run's; ``params``, ``ts``
        and ``model_error`` apply over it.

    Raises
    ------
    StudyError, ScenarioError, ParameterError, PathError, InputFileError
        Anything that would make every run fail, found before any run starts: a bad setting,
        an unknown scenario, a parameter, path or CSV file that is invalid, a path that leaves
        the workspace or exceeds its limits.
    """

    scenario: str | None
    paths: tuple[str, ...]
    runs: int
    seed: int = 0
    keep_signals: bool = False
    params: dict[str, Any] | None = None
    ts: float | None = None
    model_error: dict[str, Any] | None = None
    config: str | None = None
    #: The scenario of each path before a run's seed and draw (CSV files are read once, here:
    #: workers need not see them).
    bases: tuple[Any, ...] = field(init=False, repr=False, compare=False)
    #: sha256 of each CSV path file's bytes (None for a predefined path).
    path_sha256: tuple[str | None, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from .paths import PREDEFINED, get_path
        from .scenariofile import scenario_from_toml
        from .scenarios import scenario

        if isinstance(self.config, os.PathLike):
            object.__setattr__(self, "config", read_text_file(self.config, "scenario file"))
        if self.config is not None and not isinstance(self.config, str):
            raise StudyError(f"config = {shown(self.config)}: must be the text of a scenario file, or the file")
        if not isinstance(self.scenario, str) and not (self.scenario is None and self.config is not None):
            raise StudyError(f"scenario = {shown(self.scenario)}: must be a scenario name such as 'sim1'")
        paths = (self.paths,) if isinstance(self.paths, str) else self.paths
        try:
            paths = tuple(paths)
        except TypeError:
            raise StudyError(f"paths = {shown(self.paths)}: must be a path name or a sequence of them") from None
        if not paths:
            raise StudyError("paths: at least one path is needed")
        for p in paths:
            if not isinstance(p, str):
                raise StudyError(f"paths: {shown(p)} is not a path name (A-D) or a CSV file name")
        paths = tuple(p.upper() if p.upper() in PREDEFINED else p for p in paths)
        object.__setattr__(self, "paths", paths)
        _check_int("runs", self.runs, 1, MAX_RUNS // len(paths))
        _check_int("seed", self.seed, 0, MAX_SEED)
        object.__setattr__(self, "runs", int(self.runs))  # a NumPy integer would not go into JSON
        object.__setattr__(self, "seed", int(self.seed))
        if not isinstance(self.keep_signals, bool):
            raise StudyError(f"keep_signals = {shown(self.keep_signals)}: must be True or False")
        if self.ts is not None:
            if isinstance(self.ts, bool) or not isinstance(self.ts, numbers.Real):
                raise StudyError(f"ts = {shown(self.ts)}: must be a number of seconds or None")
            object.__setattr__(self, "ts", float(self.ts))
        for name in ("params", "model_error"):  # as study.json will hold them (lists, not tuples)
            try:
                object.__setattr__(self, name, json.loads(json.dumps(getattr(self, name), allow_nan=False)))
            except (TypeError, ValueError) as exc:
                raise StudyError(f"{name} = {shown(getattr(self, name))}: must be plain numbers, lists and "
                                 f"tables ({exc})") from None
        overrides = self._overrides()
        if self.config is None:
            bases = tuple(scenario(self.scenario, get_path(p), **overrides) for p in paths)
        else:
            bases = tuple(scenario_from_toml(self.config, path=get_path(p), **overrides) for p in paths)
            if self.scenario is not None and self.scenario != bases[0].name:
                raise StudyError(f"scenario = {shown(self.scenario)}, but the scenario file is of "
                                 f"{shown(bases[0].name)}: give one of them")
            object.__setattr__(self, "scenario", bases[0].name)
        object.__setattr__(self, "bases", bases)
        # after the paths are read (get_path refuses a file too large to hash)
        digests = tuple(_sha256(p) if p not in PREDEFINED else None for p in paths)
        seen: dict[str, str] = {}
        for p, d in zip(paths, digests):
            ident = d or p
            if ident in seen:
                raise StudyError(f"paths: {shown(p)} is the same path as {shown(seen[ident])}; give each path once")
            seen[ident] = p
        object.__setattr__(self, "path_sha256", digests)
        for sc in self.bases:  # everything that does not depend on a run's draw
            if sc.model_error is not None:
                _check_ranges(sc.model_error)
            sc.path.sample(sc.complexity.apply(sc.ffw_robot), sc.ts, limits=sc.limits)

    @property
    def total(self) -> int:
        """Runs of the study, all paths."""
        return self.runs * len(self.paths)

    def keys(self) -> list[tuple[int, int]]:
        """Every run as ``(k, r)``: path index, run index; by path, then run."""
        return [(k, r) for k in range(len(self.paths)) for r in range(self.runs)]

    def _overrides(self) -> dict[str, Any]:
        from .parameters import ControllerParameters, RobotParameters

        out: dict[str, Any] = {}
        if self.params is not None:
            if not isinstance(self.params, dict):
                raise StudyError(f"params = {shown(self.params)}: must be a dict of tables, as read from TOML")
            sets = {cls.TOML_TABLE: cls for cls in (RobotParameters, ControllerParameters)}
            unknown = sorted(set(self.params) - set(sets))
            if unknown:
                raise StudyError(f"params: unknown table(s) {', '.join(map(repr, unknown))}; "
                                 f"accepted: {', '.join(sets)}")
            for table, cls in sets.items():
                values = self.params.get(table, {})
                if not isinstance(values, dict):
                    raise StudyError(f"params[{shown(table)}] = {shown(values)}: must be a table (dict) of values")
                out[table] = cls.nominal().replace(**_tuples(values))
        if self.ts is not None:
            out["ts"] = self.ts
        if self.model_error is not None:
            if not isinstance(self.model_error, dict):
                raise StudyError(f"model_error = {shown(self.model_error)}: must be a dict NAME -> range")
            try:
                out["model_error"] = ModelError(**self.model_error)
            except TypeError:
                unknown = sorted(set(self.model_error) - set(MODEL_ERROR_FIELDS))
                raise StudyError(
                    f"model_error: unknown parameter(s) {', '.join(map(str, unknown))}; "
                    f"accepted: {', '.join(MODEL_ERROR_FIELDS)}"
                ) from None
        return out

    def path_index(self, path: int | str) -> int:
        """The index ``k`` of a path given by index or as listed in :attr:`paths`."""
        if isinstance(path, str):
            name = path.upper() if path.upper() in self.paths else path
            if name not in self.paths:
                raise StudyError(f"path {shown(path)} is not in this study ({', '.join(self.paths)})")
            return self.paths.index(name)
        if isinstance(path, bool) or not isinstance(path, int) or not 0 <= path < len(self.paths):
            raise StudyError(f"path index {shown(path)}: must be 0 ... {len(self.paths) - 1}")
        return path

    def seeds(self, run: int, path: int | str = 0) -> tuple[int, np.random.SeedSequence]:
        """The scenario seed of a run and the seed sequence of its model-error draw."""
        k = self.path_index(path)
        if isinstance(run, bool) or not isinstance(run, int) or run < 0:
            raise StudyError(f"run {shown(run)}: must be an integer >= 0")
        key = _path_key(self.paths[k], self.path_sha256[k])
        ss = np.random.SeedSequence(self.seed, spawn_key=(key, run))
        return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1)), ss.spawn(1)[0]

    def draw(self, run: int, path: int | str = 0) -> ModelError | None:
        """The model errors drawn for a run within the scenario's ranges (None without any)."""
        k = self.path_index(path)
        ranges = self.bases[k].model_error
        if ranges is None or ranges.is_zero():
            return None
        return ranges.draw(np.random.default_rng(self.seeds(run, k)[1]))

    def scenario_for(self, run: int, path: int | str = 0):  # noqa: ANN201
        """The scenario of run ``run`` on a path (index or name), and its drawn model error."""
        k = self.path_index(path)
        drawn = self.draw(run, k)
        changes = {"seed": self.seeds(run, k)[0]} | ({"model_error": drawn} if drawn is not None else {})
        return self.bases[k].replace(**changes), drawn

    def to_json(self) -> dict[str, Any]:
        """What makes two studies the same, as plain data (study.json's ``study``): the paths (and
        the sha256 of CSV files), runs, seed, signals kept, and the settings every run starts
        from (the scenario file's content, seed and path left out), however they were given."""
        settings = [{k: v for k, v in base.summary().items() if k not in ("seed", "path")} for base in self.bases]
        return {
            "scenario": self.scenario,
            "paths": list(self.paths),
            "path_sha256": list(self.path_sha256),
            "runs": self.runs,
            "seed": self.seed,
            "keep_signals": self.keep_signals,
            "settings": json.loads(json.dumps(settings)),
        }

    def inputs(self) -> dict[str, Any]:
        """The settings as given (recorded in study.json for the record; compared through their
        effect, :meth:`to_json`)."""
        return {"params": self.params, "ts": self.ts, "model_error": self.model_error, "config": self.config}


def _check_int(name: str, value: Any, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not low <= value <= high:
        raise StudyError(f"{name} = {shown(value)}: must be an integer in [{low}, {high}]")


def _check_ranges(ranges: ModelError) -> None:
    """A range is a half-width in [0, 1): a draw of -100 % or less would leave no parameter."""
    for name in MODEL_ERROR_FIELDS:
        for v in np.atleast_1d(getattr(ranges, name)):
            if not 0.0 <= v < 1.0:
                raise StudyError(f"model_error {name} = {shown(getattr(ranges, name))}: a range of relative "
                                 "errors must be in [0, 1) (drawn within +/- it)")


def _sha256(file: str) -> str | None:
    try:
        return hashlib.sha256(Path(file).read_bytes()).hexdigest()
    except (OSError, ValueError):  # ValueError: a name with a null byte
        return None  # get_path names what is wrong with the file


def _path_key(name: str, sha256: str | None) -> int:
    """The path's part of a run's seed: from its identity, not its place in the study."""
    identity = f"csv:{sha256}" if sha256 is not None else f"predefined:{name}"
    return int.from_bytes(hashlib.sha256(identity.encode()).digest()[:16], "little")


def _tuples(table: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}


def run_one(study: Study, key: tuple[int, int]) -> tuple[dict[str, Any], bytes | None]:
    """Simulate run ``key = (k, r)`` (path index, run index); return its summary row (and
    NetCDF bytes if kept; xarray is imported only then).

    A run that fails with a :class:`~flexarm.errors.FlexarmError` (e.g. a parameter draw that
    makes the loop diverge) returns a row with ``status = "failed"``, the error, and the
    seed and model errors drawn.
    """
    from .metrics import summary
    from .simulation import record

    k, r = key
    sc, drawn = study.scenario_for(r, k)
    row: dict[str, Any] = {"path_index": k, "run": r, "scenario": study.scenario, "path": study.paths[k],
                           "seed": sc.seed}
    for n in MODEL_ERROR_FIELDS:
        row[f"err_{n}"] = _plain(getattr(drawn, n)) if drawn is not None else 0.0
    try:
        signals = record(sc)
    except FlexarmError as exc:
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return row, None
    row.update(summary(signals), status="ok", error="")  # from the arrays: no xarray
    if not study.keep_signals:
        return row, None
    from .dataset import to_dataset

    data = _netcdf_bytes(to_dataset(signals))
    row["signals_bytes"] = len(data)
    return row, data


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _netcdf_bytes(ds) -> bytes:  # noqa: ANN001
    """The dataset as NetCDF-4 bytes (built on a worker, written by the client)."""
    import tempfile

    from .io import write_dataset

    with tempfile.TemporaryDirectory() as tmp:
        return write_dataset(ds, Path(tmp) / "run.nc").read_bytes()


class _Directory:
    """The study directory of the command ``command``: settings check, lock, records, summary."""

    def __init__(self, root: Path, study: Study, command: str) -> None:
        self.root = root
        self.meta = root / "study.json"
        self.study = study
        self.command = command
        self.settings = {"format": STUDY_FORMAT, "study": study.to_json(), "flexarm_version": __version__}
        # what a record's checksum includes besides its content: the settings but runs, which a
        # study grows by, and the flexarm version (hashed once: a resume checks every record)
        identity = self.settings | {"study": {k: v for k, v in self.settings["study"].items() if k != "runs"}}
        self.identity = hashlib.sha256(json.dumps(identity, sort_keys=True).encode("utf-8")).hexdigest()
        try:
            check_directory(root)
        except InputFileError as exc:
            raise StudyError(str(exc)) from None
        if (root / LOCK_FILE).is_file():  # a study in use is refused as such, whatever its settings
            _release(_hold(root, command))
        self.existing = self._read_existing()

    def _read_existing(self) -> dict[str, Any] | None:
        """The recorded study, if any; refuse one that is not this study (or a smaller one)."""
        if not self.meta.exists():
            if self.root.is_dir() and any(p.name != LOCK_FILE for p in self.root.iterdir()):
                raise StudyError(f"{self.root} holds other files and no study.json (not a flexarm study); "
                                 "give a new or empty --out directory")
            return None
        try:
            existing = json.loads(self.meta.read_text("utf-8"))
            if not isinstance(existing, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as exc:
            raise StudyError(f"{self.meta}: unreadable study file ({exc}); use a new --out directory") from None
        if existing.get("format") != STUDY_FORMAT:
            raise StudyError(
                f"{self.root} holds a study of an older layout (format {existing.get('format', 1)}, "
                f"this flexarm writes {STUDY_FORMAT}); use a new --out directory"
            )
        old, new = existing.get("study") or {}, self.settings["study"]
        if not isinstance(old, dict):
            old = {}
        diff = [k for k in new if k != "runs" and old.get(k) != new[k]]
        if "path_sha256" in diff and old.get("paths") == new["paths"]:
            changed = [p for p, a, b in zip(new["paths"], old.get("path_sha256") or [], new["path_sha256"])
                       if a != b]
            raise StudyError(
                f"{self.root} holds a study of path file(s) {', '.join(changed)} as they were "
                "(sha256 recorded in study.json); the file changed since: restore it, or use a new "
                "--out directory for the new path"
            )
        if "settings" in diff and old.get("paths") == new["paths"]:
            keys = sorted({k for a, b in zip(old.get("settings") or [{}], new["settings"]) for k in _differ(a, b)})
            diff[diff.index("settings")] = ", ".join(keys[:6]) + (", ..." if len(keys) > 6 else "")
        if diff or existing.get("flexarm_version") != __version__:
            what = ", ".join(diff) if diff else f"flexarm version {existing.get('flexarm_version')}"
            raise StudyError(
                f"{self.root} holds a different study (differs in: {what}); "
                "use a new --out directory or the original settings"
            )
        if not isinstance(old.get("runs"), int) or old["runs"] > new["runs"]:
            raise StudyError(
                f"{self.root} holds {shown(old.get('runs'))} runs per path; --runs can grow a study "
                "but not shrink it: give at least as many"
            )
        return existing

    @contextlib.contextmanager
    def held(self) -> Iterator[dict[tuple[int, int], dict[str, Any]]]:
        """Hold the study (:func:`_hold`), create (or grow) the directory; yield the valid records
        of runs already done. The study is checked again under the lock: another command may
        have written it since this one first looked."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StudyError(f"{self.root}: cannot create the study directory: {exc}") from None
        fd = _hold(self.root, self.command)
        try:
            self.existing = self._read_existing()
            yield self._open()
        finally:
            _release(fd)

    def _open(self) -> dict[tuple[int, int], dict[str, Any]]:
        try:
            if self.existing is None or self.existing["study"]["runs"] != self.study.runs:
                commands = (self.existing or {}).get("commands", []) + [self.command]
                versions = {"numpy": np.__version__, "python": sys.version.split()[0]}
                given = (self.existing or {}).get("given", self.study.inputs())
                with atomic_path(self.meta) as tmp:
                    tmp.write_text(json.dumps(self.settings | {"given": given, "commands": commands,
                                                               "versions": versions}, indent=2))
            for k in range(len(self.study.paths)):
                for sub in ("records",) + (("runs",) if self.study.keep_signals else ()):
                    (self.root / sub / str(k)).mkdir(parents=True, exist_ok=True)
                    remove_stale_parts(self.root / sub / str(k))  # half-written by a killed study
        except OSError as exc:
            raise StudyError(f"{self.root}: cannot create the study directory: {exc}") from None
        return self._done()

    def _record(self, k: int, r: int) -> Path:
        return self.root / "records" / str(k) / f"{r}.json"

    def _signals(self, k: int, r: int) -> Path:
        return self.root / "runs" / str(k) / f"{r}.nc"

    def _done(self) -> dict[tuple[int, int], dict[str, Any]]:
        done = {}
        for k in range(len(self.study.paths)):
            for f in (self.root / "records" / str(k)).glob("*.json"):
                if not (f.stem.isdigit() and int(f.stem) < self.study.runs):
                    continue
                r = int(f.stem)
                record, problem = self._check(f, k, r)
                if problem is None:
                    done[k, r] = record
                    continue
                warnings.warn(f"{f}: {problem}; run {r} of path {self.study.paths[k]} is computed again",
                              FlexarmWarning, stacklevel=2)
                f.unlink(missing_ok=True)
        return done

    def _check(self, f: Path, k: int, r: int) -> tuple[dict[str, Any] | None, str | None]:
        """A record and what is wrong with it (None: a complete record of run (k, r) of this study)."""
        try:
            record = json.loads(f.read_text("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            return None, f"unreadable record ({type(exc).__name__}: {exc})"
        if not isinstance(record, dict) or record.get("checksum") != self._checksum(record):
            return None, "its checksum does not match (edited, or a record of another study or version)"
        if record.get("run") != r or record.get("path_index") != k:
            return None, "not the record of this run (of another run)"
        status = record.get("status")
        needed = set(SUMMARY_COLUMNS) - (set() if status == "ok" else set(_METRICS))
        if status not in ("ok", "failed") or not needed <= set(record):
            return None, "incomplete record"
        if self.study.keep_signals and record["status"] == "ok":
            signals = self._signals(k, r)
            size = signals.stat().st_size if signals.exists() else None
            if size != record.get("signals_bytes"):
                return None, f"its signals {signals} are missing or damaged"
        return record, None

    def _checksum(self, record: dict[str, Any]) -> str:
        """sha256 of a record's content (its ``checksum`` left out) and of the study's identity."""
        content = {k: v for k, v in record.items() if k != "checksum"}
        text = json.dumps([self.identity, content], sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def store(self, record: dict[str, Any], data: bytes | None) -> None:
        """Write a run's record (with its checksum) and signals by write-then-rename: a killed
        process leaves either the whole file or none. Not synced to disk (a few ms a run): after
        a power cut a record may be empty, and is then computed again (:meth:`_check`). The
        directory was cleaned of stale temporary files when opened."""
        k, r = record["path_index"], record["run"]
        if data is not None:
            with atomic_path(self._signals(k, r), remove_stale=False) as tmp:
                tmp.write_bytes(data)
        with atomic_path(self._record(k, r), remove_stale=False) as tmp:
            tmp.write_text(json.dumps(record | {"checksum": self._checksum(record)}), encoding="utf-8")

    def write_summary(self, records: dict[tuple[int, int], dict[str, Any]]) -> Path:
        out = self.root / "summary.csv"
        with atomic_path(out) as tmp:
            with open(tmp, "w", newline="", encoding="utf-8") as fh:
                w = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS, extrasaction="ignore")
                w.writeheader()
                for key in self.study.keys():
                    w.writerow({c: _fmt(records[key].get(c, "")) for c in SUMMARY_COLUMNS})
        return out


def _differ(a: Any, b: Any, prefix: str = "") -> list[str]:
    """The dotted keys where two JSON-like tables differ (``robot.k_low``)."""
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [prefix or "settings"] if a != b else []
    out = []
    for key in sorted(set(a) | set(b)):
        out += _differ(a.get(key), b.get(key), f"{prefix}.{key}" if prefix else key)
    return out


def _fmt(v: Any) -> Any:
    if isinstance(v, list):
        return " ".join(repr(x) for x in v)
    return repr(v) if isinstance(v, float) else v


def read_summary(path: str | os.PathLike) -> list[dict[str, str]]:
    """The rows of a study's ``summary.csv`` (strings, as written); ``path`` may be the study
    directory.

    Raises
    ------
    InputFileError
        No readable summary.csv there.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise InputFileError(f"{shown(path)}: not the path of a study summary or directory")
    path = Path(path)
    if path.is_dir():
        if (path / "study.json").is_file() and not (path / "summary.csv").exists():
            raise InputFileError(f"{path}: the study is not complete (no summary.csv yet): run the same "
                                 "flexarm batch command again to finish it")
        path = path / "summary.csv"
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputFileError(f"{path}: cannot read the study summary ({exc})") from None
    if rows and not {"path", "status", "tcp_err_max_mm"} <= set(rows[0]):
        raise InputFileError(f"{path}: not a flexarm study summary (columns path, status, tcp_err_max_mm)")
    return rows


def error_distribution(rows: Sequence[dict[str, str]]) -> dict[str, dict[str, Any]]:
    """The tcp errors of a study's runs per path, for its distribution (plot, statistics).

    Returns
    -------
    dict
        Per path (in the study's order): ``max_mm`` and ``rms_mm``, the runs' maximum and RMS
        tcp errors [mm] sorted ascending (runs that succeeded), and ``failed``, the number of
        runs that failed.
    """
    out: dict[str, dict[str, Any]] = {}
    for row in rows:
        d = out.setdefault(row["path"], {"max": [], "rms": [], "failed": 0})
        if row["status"] != "ok":
            d["failed"] += 1
            continue
        d["max"].append(float(row["tcp_err_max_mm"]))
        d["rms"].append(float(row["tcp_err_rms_mm"]))
    return {p: {"max_mm": np.sort(d["max"]), "rms_mm": np.sort(d["rms"]), "failed": d["failed"]}
            for p, d in out.items()}


def batch(
    study: Study,
    out: str | os.PathLike,
    *,
    scheduler: str = "local",
    workers: int | None = None,
    worker_timeout: float = WORKER_TIMEOUT,
    progress: bool | None = None,
    command: str = "",
) -> Path:
    """Run (or complete, or grow) a study into directory ``out``; return its summary.csv path.

    Parameters
    ----------
    study : Study
        What to run.
    out : path
        The study directory (created; an existing one must hold the same study, with at most
        as many runs: then only the missing runs are computed).
    scheduler : {"serial", "local"} or address
        Where to run (:mod:`flexarm.schedulers`): in this process; in this process and
        ``workers - 1`` worker processes; or on a Dask scheduler (``"tcp://host:8786"``).
    workers : int, optional
        Processes of the local scheduler, this one included (default: the machine's cores).
    worker_timeout : float
        Seconds to wait while a cluster has no worker before stopping with a ClusterError.
    progress : bool, optional
        Show a progress bar (default: when stderr is a terminal).
    command : str
        The command line, recorded in study.json and, while the study is held, in its lock
        file (default: this process's ``sys.argv``).

    Raises
    ------
    StudyError
        The directory holds a different study, is in use by another command (one at a time
        holds a study: the message names the holder's pid, host and command) or cannot be
        written, or the scheduler cannot be reached.
    ClusterError
        The cluster had no worker for ``worker_timeout`` seconds, lost its scheduler, or a
        run kept killing workers (finished runs stay recorded).
    """
    if not isinstance(study, Study):
        raise StudyError(f"study = {shown(study)}: must be a flexarm.batch.Study")
    if not isinstance(out, (str, os.PathLike)):
        raise StudyError(f"out = {shown(out)}: must be the path of the study directory")
    runner = Runner(scheduler, workers, worker_timeout)
    directory = _Directory(Path(out), study, command or shlex.join(sys.argv))
    show = sys.stderr.isatty() if progress is None else progress
    # a scheduler that cannot be reached leaves no directory behind
    with runner, directory.held() as records:
        todo = [key for key in study.keys() if key not in records]
        with _progress(study.total, study.total - len(todo), show) as advance:
            for record, data in runner.map(partial(run_one, study), todo):
                directory.store(record, data)
                records[record["path_index"], record["run"]] = record
                advance()
        return directory.write_summary(records)


#: File descriptors of the study locks this process holds: closed in a forked child (a worker),
#: so that only this process holds them, and a worker left running cannot keep a study locked.
_HELD: set[int] = set()


def _forget_held() -> None:
    for fd in _HELD:
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD.clear()


os.register_at_fork(after_in_child=_forget_held)


def _hold(root: Path, command: str) -> int:
    """Take the exclusive lock of study directory ``root`` (``flock`` of :data:`LOCK_FILE`, which
    the system releases when the process ends, however it ends) and write the holder into it:
    pid, host, command. Return the lock's file descriptor.

    Raises
    ------
    StudyError
        Another command holds the study (the message names it), or the lock cannot be taken.
    """
    import fcntl

    lock = root / LOCK_FILE
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise StudyError(f"{lock}: cannot open the study's lock file: {exc.strerror}") from None
    deadline = time.monotonic() + _HOLDER_WAIT
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
            if holder or time.monotonic() > deadline:  # else its holder is about to name itself
                os.close(fd)
                raise StudyError(f"{root} is in use by another command ({holder or 'unnamed'}); "
                                 "wait for it to end, or use another --out directory") from None
            time.sleep(0.01)
        except OSError as exc:  # a file system without locks
            os.close(fd)
            raise StudyError(f"{lock}: cannot lock the study directory: {exc.strerror}") from None
    _HELD.add(fd)
    name = " ".join(command.splitlines())  # the holder in one line
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} on host {socket.gethostname()}: {name}\n".encode(), 0)
    return fd


def _release(fd: int) -> None:
    """Leave a study: the lock file emptied (a holder is only named while it holds it), unlocked."""
    _HELD.discard(fd)
    with contextlib.suppress(OSError):
        os.ftruncate(fd, 0)
    os.close(fd)


class _progress:
    """A tqdm progress bar on stderr when wanted; a no-op otherwise."""

    def __init__(self, total: int, done: int, show: bool) -> None:
        self.bar = None
        if show:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="run", file=sys.stderr, smoothing=0.1)

    def __enter__(self) -> Callable[[], None]:
        return (lambda: self.bar.update(1)) if self.bar is not None else (lambda: None)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()

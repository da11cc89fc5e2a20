"""The scoring harness: estimators run on simulated scenario-path pairs and seeds, scored against
the true tcp position; the table as text and CSV.

Per record (scenario, path, seed) and estimator: the tcp RMSE and maximum error, and, where the
estimate carries a covariance, the mean normalised estimation error squared (NEES, ideal 2: the
number of coordinates) and the fraction of samples whose error lies within the 95 % ellipse
(ideal 0.95) (docs/estimators.md).
"""

from __future__ import annotations

import csv
import math
import os
import re
from collections.abc import Iterable, Sequence, Sized
from functools import partial
from pathlib import Path

import numpy as np

from ..errors import EstimatorError, shown
from .interface import Estimate, Estimator, estimator_input
from .registry import ESTIMATORS, resolve, run_estimator

__all__ = [
    "score",
    "score_dataset",
    "tcp_scores",
    "aggregate",
    "format_table",
    "write_csv",
    "parse_seeds",
    "COLUMNS",
    "DEFAULT_ESTIMATORS",
    "DEFAULT_SCENARIOS",
    "CHI2_95",
    "MAX_SEEDS",
]

#: Columns of a score row (and of the CSV written by ``flexarm score``); ``nees`` and
#: ``coverage`` are None (empty in the CSV) for an estimate without covariance.
COLUMNS = ("estimator", "scenario", "path", "seed", "rmse_mm", "max_mm", "nees", "coverage")
#: What :func:`score` runs by default: the baselines, the plain filter and the calibrating filter
#: and smoother (a second or two per record together). ``"all"`` names every built-in.
DEFAULT_ESTIMATORS = ("motor", "motor-deflection", "ekf", "ekf-cal", "rts-cal")
DEFAULT_SCENARIOS = ("sim1", "sim2", "sim3", "sim4", "sim5")
#: Most seeds of one score: each is a row per estimator, scenario and path held in memory, and
#: 10 000 seeds of the default estimators, scenarios and paths compute for days.
MAX_SEEDS = 10_000
#: The 95 % quantile of the chi-square distribution with 2 degrees of freedom, ``-2 ln 0.05``:
#: a sample is within the 95 % ellipse of its covariance when its NEES is at most this.
CHI2_95 = -2.0 * math.log(0.05)


def _items(value: object, what: str) -> list:
    """A list of names: one string (or callable) is one item, not its characters."""
    if isinstance(value, str) or callable(value):
        return [value]
    try:
        items = list(value)  # type: ignore[call-overload]
    except TypeError:
        raise EstimatorError(f"{what} = {shown(value)}: must be a name or a list of names") from None
    if not items:
        raise EstimatorError(f"nothing to score: no {what} given")
    return items


def _once(items: Sequence[object], what: str, given: object) -> None:
    """Refuse a repeated item: a statistic "over 2 seeds" of one seed, a row written twice."""
    seen: set[object] = set()
    for item in items:
        if item in seen:
            raise EstimatorError(f"{what} {shown(given)}: {shown(item)} is repeated (each is scored once)")
        seen.add(item)


def parse_seeds(spec: int | str | Iterable[int]) -> list[int]:
    """Seeds from an int, an iterable of ints or a text ``"0-9"``, ``"1,4,7"``, ``"0-4,9"``.

    Raises
    ------
    EstimatorError
        Anything else, a negative seed, a descending range, a repeated seed, or more than
        :data:`MAX_SEEDS` seeds.
    """
    if isinstance(spec, str):
        seeds: list[int] = []
        for part in spec.split(","):
            m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
            if m is None:
                raise EstimatorError(f"seeds {shown(spec)}: expected N, N-M or a comma-separated list of them")
            lo, hi = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
            if hi < lo:
                raise EstimatorError(f"seeds {shown(spec)}: range {lo}-{hi} is descending")
            if len(seeds) + hi - lo + 1 > MAX_SEEDS:
                raise EstimatorError(f"seeds {shown(spec)}: more than {MAX_SEEDS} seeds, the most of one score")
            seeds.extend(range(lo, hi + 1))
    else:
        if isinstance(spec, Sized) and len(spec) > MAX_SEEDS:  # before a list of them is made
            raise EstimatorError(f"seeds: {len(spec)} of them, more than {MAX_SEEDS}, the most of one score")
        seeds = _items(spec, "seeds") if not isinstance(spec, int) else [spec]
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise EstimatorError(f"seed {shown(s)}: must be an integer >= 0")
    seeds = [int(s) for s in seeds]
    _once(seeds, "seeds", spec)
    return seeds


def score(
    estimators: str | Estimator | Iterable[str | Estimator] = DEFAULT_ESTIMATORS,
    scenarios: str | Iterable[str] = DEFAULT_SCENARIOS,
    paths: str | Iterable[str] = ("A", "B", "C", "D"),
    seed: int | None = None,
    *,
    seeds: int | str | Iterable[int] | None = None,
    scheduler: str = "serial",
    workers: int | None = None,
) -> list[dict[str, object]]:
    """Score estimators on scenario-path pairs and seeds: the tcp error against the true ``P``.

    Every estimator, scenario, path and seed is checked before anything runs. Each record
    (scenario, path, seed) is simulated once (compiled kernel) and every estimator sees its
    :func:`estimator_input`. The records run on the batch machinery
    (:func:`flexarm.batch.map_runs`): in this process by default, or on a local cluster or a
    Dask scheduler's address for many records; there, give estimators by name or
    ``module:callable`` (or as module-level functions), so that workers can load them.

    Parameters
    ----------
    estimators : str, callable or iterable of them
        Built-in names (:data:`~flexarm.estimators.ESTIMATORS`; ``"all"`` for every one),
        ``"module:callable"`` or callables. Default :data:`DEFAULT_ESTIMATORS`.
    scenarios, paths : str or iterable of str
        Registered scenarios (default :data:`DEFAULT_SCENARIOS`) and paths (``"A"``-``"D"``
        or CSV files). A single string is one name.
    seed : int, optional
        One seed (default 0).
    seeds : int, str or iterable of int, optional
        Several seeds instead (``range(10)``, ``"0-9"``, ...; see :func:`parse_seeds`).

    Returns
    -------
    list of dict
        One row per (scenario, path, seed, estimator), in that loop order, with keys
        :data:`COLUMNS`: ``estimator``, ``scenario``, ``path`` (str), ``seed`` (int),
        ``rmse_mm`` and ``max_mm`` (the RMS and largest tcp distance over all samples [mm]),
        ``nees`` and ``coverage`` (:func:`tcp_scores`; None without a covariance).

    Raises
    ------
    EstimatorError, ScenarioError, PathError
        An unknown estimator, scenario or path, bad seeds, or an estimator that fails or
        returns a bad estimate.
    """
    from .. import scenario as make_scenario
    from ..batch import map_runs

    if seed is not None and seeds is not None:
        raise EstimatorError("give seed= or seeds=, not both")
    seed_list = parse_seeds(seeds if seeds is not None else (0 if seed is None else seed))
    names = _estimators(estimators)
    scenarios, paths = _items(scenarios, "scenarios"), _items(paths, "paths")
    _once(scenarios, "scenarios", scenarios)
    _once(paths, "paths", paths)
    records = [(s, p, k) for s in scenarios for p in paths for k in seed_list]
    labels: dict[tuple[str, str, int], tuple[str, str]] = {}
    for s, p, k in records:
        sc = make_scenario(s, p, seed=k)
        label = (sc.name, sc.path.name, k)  # what the table and the CSV rows name a record by
        if label in labels:  # two names of one scenario (sim1, sim1-v1), one CSV file twice, two files of one name
            raise EstimatorError(f"scenario {shown(s)} on path {shown(p)} and scenario {shown(labels[label][0])} on path "
                                 f"{shown(labels[label][1])} are both labelled {sc.name} on path {sc.path.name}: "
                                 "give each scenario and path once, and paths of different names")
        labels[label] = (s, p)
    done = dict(map_runs(partial(_score_record, tuple(names)), list(enumerate(records)),
                         scheduler=scheduler, workers=workers, error=EstimatorError))
    return [row for i in range(len(records)) for row in done[i]]


def _estimators(estimators: object) -> list:
    """The estimators to run ("all" expanded), each resolvable and named once."""
    names = _items(estimators, "estimators")
    if "all" in names:
        names = [n for e in names for n in (ESTIMATORS if e == "all" else [e])]
    _once([resolve(e)[0] for e in names], "estimators", estimators)
    return names


def tcp_scores(est: Estimate, P_true: np.ndarray) -> dict[str, float | None]:
    """The scores of one estimate against the true tcp positions ``P_true`` (n, 2) [m].

    Returns
    -------
    dict
        ``rmse_mm``, ``max_mm``: RMS and largest distance [mm]; ``nees``: the mean over samples
        of ``e^T P_cov^-1 e`` (ideal 2, larger: overconfident); ``coverage``: the fraction of
        samples with ``e^T P_cov^-1 e <= CHI2_95`` (ideal 0.95). The last two are None when
        the estimate has no ``P_cov``.
    """
    e = np.asarray(est.P, dtype=float) - P_true
    dist = np.hypot(e[:, 0], e[:, 1])
    out: dict[str, float | None] = {
        "rmse_mm": float(np.sqrt(np.mean(dist**2)) * 1e3),
        "max_mm": float(dist.max() * 1e3),
        "nees": None,
        "coverage": None,
    }
    if est.P_cov is not None:
        c = np.asarray(est.P_cov, dtype=float)
        a, b, d = c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]
        q = (d * e[:, 0] ** 2 - 2.0 * b * e[:, 0] * e[:, 1] + a * e[:, 1] ** 2) / (a * d - b * b)
        out["nees"] = float(np.mean(q))
        out["coverage"] = float(np.mean(q <= CHI2_95))
    return out


def _score_record(estimators: tuple, item: tuple[int, tuple[str, str, int]]) -> tuple[int, list[dict]]:
    """Simulate one record and score every estimator on it (one task of :func:`score`)."""
    from .. import scenario as make_scenario
    from .. import simulate

    index, (scenario_name, path, seed) = item
    sc = make_scenario(scenario_name, path, seed=seed)
    return index, score_dataset(estimators, simulate(sc), sc)


def score_dataset(estimators: str | Estimator | Iterable[str | Estimator], ds, sc=None) -> list[dict[str, object]]:  # noqa: ANN001
    """Score estimators on one run: a dataset from :func:`flexarm.simulate` or a run file.

    ``sc`` is the run's scenario (any, also one not in the registry); by default the one
    recorded in the dataset (:func:`flexarm.scenario_from_dataset`), so a run file read by
    :func:`flexarm.io.read_dataset` can be scored as it is. Rows as :func:`score` returns them.

    Raises
    ------
    EstimatorError
        An unknown estimator, or one that fails or returns a bad estimate.
    """
    if sc is None:
        from ..scenariofile import scenario_from_dataset

        sc = scenario_from_dataset(ds)
    names = _estimators(estimators)
    inp = estimator_input(ds, sc)
    P_true = ds["P"].transpose("t", "axis").values
    bad = ~np.isfinite(P_true).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise EstimatorError(f"the run's true tcp position P is not finite at sample {k} (t = {k * sc.ts:.4f} s): "
                             "there is no truth to score against")
    rows = []
    for name, f in (resolve(e) for e in names):
        est = run_estimator(f, inp, name)
        rows.append({"estimator": name, "scenario": sc.name, "path": sc.path.name, "seed": sc.seed,
                     **tcp_scores(est, P_true)})
    return rows


def aggregate(rows: Sequence[dict[str, object]]) -> list[dict[str, object]]:
    """The rows of :func:`score` summarised over seeds: one per (estimator, scenario, path).

    Returns
    -------
    list of dict
        In first-appearance order, with ``estimator``, ``scenario``, ``path``, ``seeds`` (how
        many), ``rmse_mm`` (mean), ``rmse_sd_mm`` (sample standard deviation over seeds; 0 for
        one seed), ``max_mm`` (the largest over seeds), ``nees`` and ``coverage`` (means; None
        without covariance).
    """
    groups: dict[tuple[str, str, str], list[dict[str, object]]] = {}
    for r in rows:
        groups.setdefault((str(r["estimator"]), str(r["scenario"]), str(r["path"])), []).append(r)
    out = []
    for (name, scen, path), rs in groups.items():
        rmse = np.array([float(r["rmse_mm"]) for r in rs])
        row: dict[str, object] = {
            "estimator": name, "scenario": scen, "path": path, "seeds": len(rs),
            "rmse_mm": float(rmse.mean()),
            "rmse_sd_mm": float(rmse.std(ddof=1)) if len(rs) > 1 else 0.0,
            "max_mm": max(float(r["max_mm"]) for r in rs),
        }
        for key in ("nees", "coverage"):
            values = [r.get(key) for r in rs]
            row[key] = None if any(v is None for v in values) else float(np.mean(values))
        out.append(row)
    return out


def format_table(rows: Sequence[dict[str, object]]) -> str:
    """The rows (of :func:`score`, any number of seeds) as aligned text tables [um].

    First the tcp RMSE per estimator (mean +- standard deviation over seeds where there are
    several) and the largest error; then, for the estimators that report a covariance, the
    mean NEES and the 95 % coverage.
    """
    summary = aggregate(rows)
    names = list(dict.fromkeys(str(r["estimator"]) for r in summary))
    pairs = list(dict.fromkeys((str(r["scenario"]), str(r["path"])) for r in summary))
    cell = {(str(r["scenario"]), str(r["path"]), str(r["estimator"])): r for r in summary}
    several = any(int(r["seeds"]) > 1 for r in summary)

    def rmse(r: dict) -> str:
        mean, digits = float(r["rmse_mm"]) * 1e3, _decimals(float(r["rmse_mm"]) * 1e3)
        sd = f"+-{float(r['rmse_sd_mm']) * 1e3:.{digits}f}" if several else ""
        peak = float(r["max_mm"]) * 1e3
        return f"{mean:.{digits}f}{sd} / {peak:.{_decimals(peak)}f}"

    def nees(r: dict) -> str:
        if r["nees"] is None:
            return ""
        value = float(r["nees"])
        return f"{value:.{_decimals(value)}f} / {float(r['coverage']):.2f}"

    def table(title: str, columns: list[str], text, sub: str) -> list[str]:  # noqa: ANN001
        width = max([len(sub)] + [len(n) for n in columns]
                    + [len(text(cell[(s, p, n)])) for s, p in pairs for n in columns if (s, p, n) in cell])
        lines = [title, f"{'scenario':<9} {'path':<5}" + "".join(f" {n:>{width}}" for n in columns),
                 f"{'':<9} {'':<5}" + "".join(f" {sub:>{width}}" for _ in columns)]
        for s, p in pairs:
            lines.append(f"{s:<9} {p:<5}" + "".join(
                f" {text(cell[(s, p, n)]) if (s, p, n) in cell else '':>{width}}" for n in columns))
        return lines

    seeds = max(int(r["seeds"]) for r in summary)
    over = f" (mean{' +- sd' if several else ''} over {seeds} seed{'s' if seeds > 1 else ''})"
    lines = table(f"tcp error [um]{over}", names, rmse, "rmse / max")
    with_cov = [n for n in names if all(cell[(s, p, n)]["nees"] is not None
                                        for s, p in pairs if (s, p, n) in cell)]
    if with_cov:
        lines += [""] + table("mean NEES (ideal 2) / fraction within the 95 % ellipse (ideal 0.95)",
                              with_cov, nees, "nees / 95 %")
    return "\n".join(lines)


def _decimals(value: float) -> int:
    """Decimals that show three significant digits of a value >= 0.001 (none above 100)."""
    return max(0, 2 - math.floor(math.log10(value))) if value > 0 else 3


def write_csv(rows: Sequence[dict[str, object]], out: str | os.PathLike) -> Path:
    """Write the rows of :func:`score` as CSV with the columns :data:`COLUMNS`, one line per
    (estimator, scenario, path, seed) (atomically: complete or not at all); ``nees`` and
    ``coverage`` are empty where the estimate had no covariance."""
    from ..io import atomic_path

    def text(v: object) -> str:
        if v is None:
            return ""
        return repr(float(v)) if isinstance(v, float) else str(v)

    out = Path(out)
    with atomic_path(out) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            for r in rows:
                w.writerow([text(r.get(c)) for c in COLUMNS])
    return out

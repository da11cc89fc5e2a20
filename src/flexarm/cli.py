"""The ``flexarm`` command line: a thin shell over the library.

Bad input ends with exit status 2 and a one- or two-line message on stderr (no traceback
unless ``--debug``); a run that fails (diverges) with status 1.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import FlexarmError, FlexarmWarning, one_line, shown
from .scenarios import MAX_SEED

if TYPE_CHECKING:
    from .learning import IlcResult

__all__ = ["main"]


def _integer(minimum: int, maximum: int | None = None):  # noqa: ANN202
    """An argparse type: an integer in [minimum, maximum], with a message saying what is accepted."""
    accepted = f"accepted: {minimum}, {minimum + 1}, {minimum + 2}, ..." + (
        f" up to {maximum}" if maximum is not None else "")

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{shown(text)} is not an integer ({accepted})") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is less than {minimum} ({accepted})")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{value} is more than {maximum} ({accepted})")
        return value

    return parse


_seed, _count = _integer(0, MAX_SEED), _integer(1)


def _ranges(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in filter(None, text.split(",")):
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{shown(item)} is not NAME=NUMBER (e.g. k_low=0.2)") from None
    return out


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shown(text)} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number > 0")
    return value


def _scenario_from_args(args: argparse.Namespace):  # noqa: ANN202
    """The scenario of --scenario or --config, with --path, --seed, --params and --ts over it."""
    from . import scenario, scenario_from_toml
    from .errors import ScenarioError
    from .parameters import ControllerParameters, RobotParameters, load_parameters

    overrides: dict[str, object] = {}
    if args.params is not None:
        sets = load_parameters(args.params)
        overrides["robot"] = sets[RobotParameters]
        overrides["controller"] = sets[ControllerParameters]
    if args.ts is not None:
        overrides["ts"] = args.ts
    config = getattr(args, "config", None)
    if config is not None:
        if args.scenario is not None:
            raise ScenarioError("give --scenario or --config, not both (the file names its scenario in 'name')")
        if args.seed is not None:
            overrides["seed"] = args.seed
        return scenario_from_toml(config, path=args.path, **overrides)
    if args.scenario is None or args.path is None:
        missing = " and ".join(o for o, v in (("--scenario", args.scenario), ("--path", args.path)) if v is None)
        raise ScenarioError(f"{missing} needed (or a scenario file: --config FILE.toml)")
    return scenario(args.scenario, args.path, seed=args.seed or 0, **overrides)


def _cmd_run(args: argparse.Namespace) -> int:
    from .io import check_destination, format_for, write_dataset
    from .metrics import summary
    from .simulation import record

    format_for(args.out, args.format)  # refuse a bad destination before computing
    check_destination(args.out)
    if args.plot is not None:
        from .plotting import figure_format

        figure_format(args.plot)
        check_destination(args.plot)
    sc = _scenario_from_args(args)
    rec = record(sc, controller=args.controller)
    from .dataset import to_dataset

    ds = to_dataset(rec)
    write_dataset(ds, args.out, args.format)
    s = summary(ds)
    print(f"scenario {sc.name}, path {sc.path.name}, seed {sc.seed}, Ts {sc.ts:g} s, "
          f"controller {ds.attrs['controller']}, {ds.sizes['t']} samples -> {args.out}")
    print(f"tcp error: max {s['tcp_err_max_mm']:.4f} mm, rms {s['tcp_err_rms_mm']:.4f} mm")
    print(f"peak motor torque: {s['tau_m_peak_1_Nm']:.3f} N m (joint 1), {s['tau_m_peak_2_Nm']:.3f} N m (joint 2)")
    if args.plot is not None:
        from .plotting import run_plot

        run_plot(ds, out=args.plot)
        print(f"plot -> {args.plot}")
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    import shlex

    from .batch import Study, batch, error_distribution, read_summary
    from .errors import ScenarioError
    from .parameters import load_parameters, parse_toml, read_text_file

    if args.plot is not None:  # refuse a bad destination before computing
        from .io import check_destination
        from .plotting import figure_format

        figure_format(args.plot)
        check_destination(args.plot)
    if (args.scenario is None) == (args.config is None):
        raise ScenarioError("give --scenario or --config (a scenario file), one of them")
    params = None
    if args.params is not None:
        load_parameters(args.params)  # validates the file (clear errors before any run)
        params = parse_toml(read_text_file(args.params, "parameter file"), str(args.params))
    study = Study(args.scenario, tuple(p.strip() for p in args.path.split(",") if p.strip()), args.runs,
                  seed=args.seed if args.seed is not None else 0, keep_signals=args.keep_signals,
                  params=params, ts=args.ts, model_error=args.model_error, config=args.config)
    command = shlex.join(["flexarm", *sys.argv[1:]])
    with _quiet_dask(args):
        summary = batch(study, args.out, scheduler=args.scheduler, workers=args.workers,
                        worker_timeout=args.worker_timeout, command=command)
    rows = read_summary(summary)
    print(f"{len(rows)} runs of {study.scenario} on {','.join(study.paths)} -> {summary}")
    for path, d in error_distribution(rows).items():
        if d["max_mm"].size:
            print(f"  path {path}: tcp error max over runs {d['max_mm'][-1]:.4f} mm, "
                  f"median of run maxima {np.median(d['max_mm']):.4f} mm"
                  + (f"; {d['failed']} failed" if d["failed"] else ""))
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        first = failed[0]
        example = f"e.g. run {first['run']} of path {first['path']}: {first['error']}"
        if len(failed) == len(rows):
            print(f"flexarm batch: error: all {len(rows)} runs failed ({example})", file=sys.stderr)
            return 1
        print(f"{len(failed)} run(s) failed (see the 'error' column), {example}")
    if args.plot is not None:
        from .plotting import study_plot

        study_plot(rows, out=args.plot)
        print(f"plot -> {args.plot}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from .parameters import ControllerParameters, RobotParameters, load_parameters
    from .scenarios import registered

    if args.toml:
        print(_scenario_from_args(args).to_toml(), end="")
        return 0
    if args.params is not None:
        sets = load_parameters(args.params)
        robot, controller = sets[RobotParameters], sets[ControllerParameters]
        source = str(args.params)
    else:
        robot, controller = RobotParameters.nominal(), ControllerParameters.nominal()
        source = "nominal (flexarm/data/nominal.toml)"
    print(f"Parameters: {source}")
    for params in (robot, controller):
        print(f"  {params.TOML_TABLE} parameters:")
        print(f"    {'name':<8} {'value (joint 1, joint 2)':<26} {'unit':<12} meaning")
        for name, unit, doc in params.describe():
            v = getattr(params, name)
            text = f"{v[0]:.6g}, {v[1]:.6g}" if isinstance(v, tuple) else f"{v:.6g}"
            print(f"    {name:<8} {text:<26} {unit:<12} {doc}")
    print("Scenarios:")
    for spec in registered():
        print(f"  {spec.name:<6} (v{spec.version})  {spec.description}")
    print("A complete scenario file (every setting, commented): flexarm info --toml [--scenario NAME]")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from .io import check_destination, read_dataset
    from .plotting import figure_format, run_plot

    figure_format(args.out)  # refuse a bad destination before reading
    check_destination(args.out)
    if args.run.is_dir():  # a study directory: the distribution of its runs' tcp errors
        from .batch import read_summary
        from .plotting import study_plot

        study_plot(read_summary(args.run), out=args.out)
    else:
        run_plot(read_dataset(args.run), out=args.out)
    print(f"plot -> {args.out}")
    return 0


def _cmd_paths(args: argparse.Namespace) -> int:
    from . import paths
    from .parameters import RobotParameters, load_parameters

    robot = load_parameters(args.params)[RobotParameters] if args.params is not None else None
    if args.plot is not None:
        from .io import check_destination
        from .plotting import figure_format, paths_plot

        figure_format(args.plot)
        check_destination(args.plot)
    for name in paths.PREDEFINED:
        path = paths.predefined(name)
        s = path.sample(robot or RobotParameters.nominal(), 0.01)
        x, z = s.P[0, 0]
        peak = max(abs(complex(*v)) for v in s.P[1])
        print(f"  {name}  {path.duration:4.2f} s  start ({x:.2f}, {z:.2f}) m  peak speed {peak:.2f} m/s  "
              f"{path.description}")
    if args.plot is not None:
        paths_plot(robot, out=args.plot)
        print(f"plot -> {args.plot}")
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    from .io import check_destination, read_dataset
    from .plotting import animation_format, arm_animation

    animation_format(args.out)  # refuse a bad destination before reading
    check_destination(args.out)
    arm_animation(read_dataset(args.run), out=args.out, exaggerate=args.exaggerate, fps=args.fps,
                  stride=args.stride)
    print(f"animation -> {args.out}")
    return 0


def _cmd_score(args: argparse.Namespace) -> int:
    import time

    from .errors import EstimatorError, InputFileError
    from .estimators import DEFAULT_SCENARIOS, aggregate, format_table, parse_seeds, score, write_csv
    from .io import check_destination

    def names(text: str) -> list[str]:
        return [part.strip() for part in text.split(",") if part.strip()]

    if args.out is not None:  # refuse a bad destination before computing
        if args.out.suffix.lower() != ".csv":
            raise InputFileError(f"{args.out}: the score table is written as CSV; give a .csv file")
        check_destination(args.out)
    if args.plot is not None:
        from .plotting import figure_format

        figure_format(args.plot)
        check_destination(args.plot)
    start = time.perf_counter()
    if args.run is not None:
        from .estimators import score_dataset
        from .io import read_dataset

        given = [o for o in ("scenarios", "paths", "seed", "seeds") if getattr(args, o) is not None]
        if given:
            raise EstimatorError(f"--run scores the run in the file; --{', --'.join(given)} "
                                 f"{'does' if len(given) == 1 else 'do'} not apply")
        ds = read_dataset(args.run)
        rows = score_dataset(names(args.estimators), ds)
        what = f"run file {args.run} (seed {ds.attrs.get('seed')})"
    else:
        seeds = parse_seeds(args.seeds if args.seeds is not None else (args.seed or 0))
        with _quiet_dask(args):
            rows = score(names(args.estimators), names(args.scenarios or ",".join(DEFAULT_SCENARIOS)),
                         names(args.paths or "A,B,C,D"), seeds=seeds, scheduler=args.scheduler,
                         workers=args.workers)
        pairs = len({(r["scenario"], r["path"]) for r in rows})
        which = f"seed {seeds[0]}" if len(seeds) == 1 else f"{len(seeds)} seeds ({args.seeds})"
        what = f"{pairs} scenario-path pair(s) x {which}"
    elapsed = time.perf_counter() - start
    print(format_table(rows))
    print(f"{what}, scored in {elapsed:.2f} s")
    if args.out is not None:
        write_csv(rows, args.out)
        print(f"table -> {args.out}")
    if args.plot is not None:
        from .plotting import score_plot

        score_plot(aggregate(rows), out=args.plot)
        print(f"plot -> {args.plot}")
    return 0


def _cmd_ilc(args: argparse.Namespace) -> int:
    """The learning, each run printed (and ``--out`` rewritten) as it finishes; a failure or a
    signal in a later run keeps the runs done (table, ``--out``, ``--plot``), then is reported."""
    from .io import check_destination
    from .learning import LearningLaw, ilc

    for dest in (args.out, args.plot):  # refuse a bad destination before computing
        if dest is not None:
            check_destination(dest)
    if args.plot is not None:
        from .plotting import figure_format

        figure_format(args.plot)
    law = LearningLaw(gain=args.gain, cutoff=args.cutoff, inverse=args.inverse)
    sc = _scenario_from_args(args)
    done = None  # the runs finished so far

    def finished(result: IlcResult) -> None:  # each run printed, and the table rewritten, as it finishes
        nonlocal done
        if done is None:
            print("\n".join(result.table_head()))
        done = result
        print(result.table_line(result.row(result.iterations)), flush=True)
        if args.out is not None:
            result.write_csv(args.out)

    try:
        ilc(sc, iterations=args.iterations, estimator=args.estimator, law=law, on_iteration=finished)
    except BaseException:  # an error or a signal in a later run: what is done is kept, then reported
        if done is not None:
            print(f"stopped after iteration {done.iterations} of {args.iterations}: kept iterations 0-{done.iterations}")
            _ilc_outputs(done, args)
        raise
    _ilc_outputs(done, args)
    return 0


def _ilc_outputs(result: IlcResult, args: argparse.Namespace) -> None:
    """The table's last line, its CSV (complete: written again) and the figure of the runs done."""
    print(result.table_foot())
    if args.out is not None:
        result.write_csv(args.out)
        print(f"table -> {args.out}")
    if args.plot is not None:
        from .plotting import ilc_plot

        ilc_plot(result, out=args.plot)
        print(f"plot -> {args.plot}")


def _scenario_options(p: argparse.ArgumentParser, *, config: bool = False, seed_help: str | None = None) -> None:
    """The scenario options; with ``config`` also --config (then --scenario is optional)."""
    p.add_argument("--scenario", required=not config, metavar="NAME",
                   help="registered scenario: sim1, sim2, sim3, sim4 or ideal (see 'flexarm info')"
                        + ("; or give --config" if config else ""))
    if config:
        p.add_argument("--config", type=Path, metavar="FILE.toml",
                       help="scenario file with every setting (write one with 'flexarm info --toml'); "
                            "--path, --seed, --params and --ts override it")
    p.add_argument("--seed", type=_seed, default=None if config else 0, metavar="N",
                   help=seed_help or "seed of the run's random streams, an integer >= 0 (default 0"
                        + (", or the scenario file's)" if config else ")"))
    p.add_argument("--params", type=Path, metavar="FILE.toml",
                   help="TOML file with [robot] and/or [controller] values replacing the nominal ones")
    p.add_argument("--ts", type=_positive_float, metavar="SECONDS",
                   help="controller sample period in s (default 0.001)")


def _parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; with ``command``, only that command's options are built.

    Every command is listed (for ``flexarm --help`` and a misspelt command), but the options of
    ``score``, ``ilc`` and ``batch`` name the built-in estimators, the learning law's defaults
    and the schedulers' timeout, whose modules import scipy.optimize and the process-pool
    machinery: a ``flexarm run`` need not pay for them (the way pip builds only the command it
    runs). None builds every command's options (the help pages, docs/cli.md).
    """
    from . import __version__

    parser = _Parser(
        prog="flexarm",
        description="Simulator of a 2-DOF flexible-joint industrial manipulator with a tool accelerometer.",
    )
    parser.add_argument("--version", action="version", version=f"flexarm {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = sub.add_parser("run", help="simulate one scenario on one path and write its signals",
                         description="Simulate one scenario on one path; write the signals and print a summary.")
    _scenario_options(run, config=True)
    run.add_argument("--path", metavar="{A,B,C,D,FILE.csv}",
                     help="predefined path A-D, or a CSV file with columns t,x,z (s, m, m); "
                          "needed unless the scenario file gives one")
    run.add_argument("--out", required=True, type=Path, metavar="FILE",
                     help="output file: .nc (NetCDF), .mat (MATLAB) or .csv")
    run.add_argument("--format", choices=("nc", "mat", "csv"),
                     help="output format, overriding the file extension")
    run.add_argument("--plot", type=Path, metavar="FILE.png", help="also draw the run's overview figure")
    run.add_argument("--controller", metavar="MODULE:FACTORY",
                     help="run your own controller instead of the compiled PID: a factory (function or class) "
                          "returning an object with reset(ctx) and step(k, obs) (see flexarm.controllers); "
                          "modules in the current directory are found; 'pid' is the built-in PID in Python")
    run.set_defaults(func=_cmd_run)

    def built_when_run(name: str, func: Callable[[argparse.Namespace], int],
                       options: Callable[[argparse.ArgumentParser], None], **texts: str) -> None:
        """A command whose options are built only when it is the one run (or for all)."""
        p = sub.add_parser(name, **texts)
        p.set_defaults(func=func)
        if command in (None, name):
            options(p)

    built_when_run(
        "batch", _cmd_batch, _batch_options,
        help="run a Monte Carlo study of many runs, locally or on a Dask cluster",
        description="Run N runs per path of one scenario (each run's seeds spawned from --seed by path "
                    "and run index; model errors drawn per run within the scenario's range) and write "
                    "DIR/summary.csv. Restartable: the same command completes an interrupted study; "
                    "a larger --runs grows it, computing only the new runs.")

    info = sub.add_parser("info", help="print the parameter set and the scenario table, or a scenario file",
                          description="Print the parameter set (nominal or --params) and the registered "
                                      "scenarios; with --toml, a complete scenario file instead.")
    info.add_argument("--params", type=Path, metavar="FILE.toml", help="a user's parameter file to show (or use)")
    info.add_argument("--toml", action="store_true",
                      help="print a complete, commented scenario file (TOML) of --scenario on --path, which "
                           "'flexarm run --config' and flexarm.scenario_from_toml read unchanged")
    info.add_argument("--scenario", default="sim1", metavar="NAME", help="with --toml: the scenario (default sim1)")
    info.add_argument("--path", default="A", metavar="{A,B,C,D,FILE.csv}", help="with --toml: the path (default A)")
    info.add_argument("--seed", type=_seed, default=0, metavar="N", help="with --toml: the seed (default 0)")
    info.add_argument("--ts", type=_positive_float, metavar="SECONDS", help="with --toml: the sample period in s")
    info.set_defaults(func=_cmd_info)

    plot = sub.add_parser("plot", help="draw the overview figure of a run file, or of a batch study",
                          description="Draw a run's tcp path, tcp error, motor torques and accelerometer signals; "
                                      "or, for a batch study directory, the distribution of its runs' tcp errors.")
    plot.add_argument("run", type=Path, metavar="RUN|STUDY_DIR",
                      help="a run file written by 'flexarm run --out': .nc, .mat or .csv (with its .csv.json); "
                           "or a study directory of 'flexarm batch'")
    plot.add_argument("--out", required=True, type=Path, metavar="FILE.png",
                      help="figure file; the format follows the extension (.png, .pdf, .svg, ...)")
    plot.set_defaults(func=_cmd_plot)

    pth = sub.add_parser("paths", help="list the predefined paths A-D, optionally draw them",
                         description="List the predefined tcp paths A-D; with --plot draw them like the report's figure 4.1.")
    pth.add_argument("--plot", type=Path, metavar="FILE.png",
                     help="draw the four paths into this figure file (.png, .pdf, .svg, ...)")
    pth.add_argument("--params", type=Path, metavar="FILE.toml",
                     help="TOML file whose [robot] link lengths replace the nominal ones")
    pth.set_defaults(func=_cmd_paths)

    ani = sub.add_parser("animate", help="write an animated GIF of the arm moving through a run",
                         description="Animate a run: the arm, its motor side (qm/eta, dashed) and the tcp trace.")
    ani.add_argument("run", type=Path, metavar="RUN",
                     help="a run file written by 'flexarm run --out': .nc, .mat or .csv (with its .csv.json)")
    ani.add_argument("--out", required=True, type=Path, metavar="FILE.gif", help="the animated GIF to write")
    ani.add_argument("--exaggerate", type=_positive_float, default=1.0, metavar="X",
                     help="multiply the joint deflection qa - qm/eta in the drawn arm by X, "
                          "so the flexibility is visible (default 1: true scale; try 50)")
    ani.add_argument("--fps", type=_count, default=25, metavar="N", help="frames per second (default 25)")
    ani.add_argument("--stride", type=_count, metavar="N",
                     help="samples per frame (default: real time at --fps, at most 150 frames)")
    ani.set_defaults(func=_cmd_animate)

    built_when_run(
        "score", _cmd_score, _score_options,
        help="score tool-position estimators against the simulated truth",
        description="Simulate each scenario on each path and seed, run each estimator on what the controller "
                    "knows and print the tcp error (RMSE and max) of its estimate against the true tcp position, "
                    "and for estimators that report a covariance the mean NEES and the 95 % coverage "
                    "(docs/estimators.md).")
    built_when_run(
        "ilc", _cmd_ilc, _ilc_options,
        help="iterative learning control: learn reference corrections over repeated runs of a path",
        description="Run a path again and again, each time with new noise; after each run estimate the tcp "
                    "path with an estimator (from what the controller knows) and update corrections of the "
                    "motor reference and feed-forward torque (plant-inversion ILC with a zero-phase Q filter). "
                    "Prints the estimated and the true tcp error (RMS and max, mm) per iteration.")
    return parser


def _batch_options(bat: argparse.ArgumentParser) -> None:
    """The options of ``flexarm batch`` (the Dask timeout's default is the schedulers')."""
    from .schedulers import WORKER_TIMEOUT

    _scenario_options(bat, config=True, seed_help="seed of the study, an integer >= 0 (default 0): each run's "
                                                  "seeds are spawned from it, its path and its index")
    bat.add_argument("--path", required=True, metavar="A[,B,...]",
                     help="comma-separated paths (A-D or CSV files); each gets --runs runs")
    bat.add_argument("--runs", required=True, type=_count, metavar="N", help="runs per path, an integer >= 1")
    bat.add_argument("--out", required=True, type=Path, metavar="DIR", help="study directory")
    bat.add_argument("--scheduler", default="local", metavar="serial|local|ADDRESS",
                     help="'serial' (in this process), 'local' (default: this process and --workers - 1 "
                          "worker processes) or the address of a running Dask scheduler, e.g. tcp://host:8786")
    bat.add_argument("--workers", type=_count, metavar="K",
                     help="processes of the local scheduler, this one included (default: the machine's cores)")
    bat.add_argument("--model-error", type=_ranges, metavar="NAME=RANGE[,...]",
                     help="ranges of the relative model errors drawn per run, replacing the scenario's "
                          "(e.g. k_low=0.2,k_high=0.2,f_c=0.5; names: d, k_low, k_high, psi, f_d, f_c, "
                          "mu_k, beta, alpha, m)")
    bat.add_argument("--keep-signals", action="store_true",
                     help="also keep each run's signals as DIR/runs/<k>/<run>.nc (k: the path's place in --path, from 0)")
    bat.add_argument("--worker-timeout", type=_positive_float, default=WORKER_TIMEOUT, metavar="SECONDS",
                     help="stop (exit 1, finished runs kept) when a Dask cluster has had no worker for "
                          f"this long (default {WORKER_TIMEOUT:g})")
    bat.add_argument("--plot", type=Path, metavar="FILE.png",
                     help="also draw the distribution (empirical CDF) of the runs' tcp errors per path")


def _score_options(sco: argparse.ArgumentParser) -> None:
    """The options of ``flexarm score`` (they name the built-in estimators)."""
    from .estimators import DEFAULT_ESTIMATORS, DEFAULT_SCENARIOS, ESTIMATORS

    sco.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS), metavar="NAME[,...]",
                     help=f"comma-separated estimators: the built-ins {', '.join(ESTIMATORS)}; 'all' for "
                          "every built-in; or module:callable (a user's function f(EstimatorInput) -> "
                          f"Estimate). Default {','.join(DEFAULT_ESTIMATORS)}")
    sco.add_argument("--scenarios", metavar="NAME[,...]",
                     help=f"comma-separated scenarios (default {','.join(DEFAULT_SCENARIOS)})")
    sco.add_argument("--paths", metavar="PATH[,...]",
                     help="comma-separated paths: A-D or CSV files (default A,B,C,D)")
    seeds = sco.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=_seed, metavar="N", help="seed of every run (default 0)")
    seeds.add_argument("--seeds", metavar="N-M[,...]",
                       help="score on several seeds, e.g. 0-9 or 0,3,5: mean and spread over them in the "
                            "table, one CSV row per seed")
    sco.add_argument("--run", type=Path, metavar="RUN",
                     help="score this run file (.nc, .mat or .csv, e.g. from 'flexarm run --config') instead of "
                          "simulating --scenarios x --paths: its recorded settings give the estimators' inputs")
    sco.add_argument("--out", type=Path, metavar="TABLE.csv",
                     help="also write the scores as CSV, one row per estimator, scenario, path and seed: "
                          "estimator,scenario,path,seed,rmse_mm,max_mm,nees,coverage")
    sco.add_argument("--plot", type=Path, metavar="FILE.png", help="also draw the RMSE bar chart (mean over seeds)")
    sco.add_argument("--scheduler", default="serial", metavar="serial|local|ADDRESS",
                     help="where the records run, as for 'flexarm batch' (default serial; a local cluster "
                          "pays off for many seeds or the learners ekf-fit, rts-fit)")
    sco.add_argument("--workers", type=_count, metavar="K",
                     help="processes of the local scheduler, this one included (default: the machine's cores)")


def _ilc_options(il: argparse.ArgumentParser) -> None:
    """The options of ``flexarm ilc`` (they give the learning law's defaults)."""
    from .learning import COLUMNS, MAX_ITERATIONS, LearningLaw

    default_law = LearningLaw()
    _scenario_options(il, config=True)
    il.add_argument("--path", metavar="{A,B,C,D,FILE.csv}",
                    help="predefined path A-D, or a CSV file with columns t,x,z (s, m, m); "
                         "needed unless the scenario file gives one")
    il.add_argument("--iterations", type=_integer(0, MAX_ITERATIONS), default=10, metavar="N",
                    help=f"learning updates, an integer in 0..{MAX_ITERATIONS}; N + 1 runs (about 0.2 s each on a "
                         "predefined path), the first without corrections, each printed as it finishes (default 10)")
    il.add_argument("--estimator", default="ekf", metavar="NAME",
                    help="estimator learnt from: motor, motor-deflection, ekf, ekf-bias or module:callable "
                         "(default ekf); 'truth' learns from the simulated true tcp, a comparison that no real "
                         "controller can make")
    il.add_argument("--gain", type=_positive_float, default=default_law.gain, metavar="G",
                    help=f"learning gain in (0, 1] (default {default_law.gain:g})")
    il.add_argument("--cutoff", type=_positive_float, default=default_law.cutoff, metavar="HZ",
                    help=f"cutoff of the zero-phase Q filter in Hz (default {default_law.cutoff:g})")
    il.add_argument("--inverse", choices=("feedforward", "gear"), default=default_law.inverse,
                    help="how an arm-angle correction becomes reference corrections: through the feed-forward "
                         "(the model inverse, motor reference and torque; default) or through the gear alone "
                         "(motor reference only: the P-type baseline, stable only with --cutoff 10 or lower)")
    il.add_argument("--out", type=Path, metavar="TABLE.csv", help="also write the table as CSV: " + ",".join(COLUMNS))
    il.add_argument("--plot", type=Path, metavar="FILE.png", help="also draw the error per iteration")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (with a pointer to --help), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class _Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP: unwinds like Ctrl-C, so that temporary outputs are removed and a
    cluster is closed on the way out."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _terminate(signum: int, frame: object) -> None:
    raise _Terminated(signum)



@contextlib.contextmanager
def _handlers(command: str) -> Iterator[None]:
    """SIGTERM and SIGHUP handled like Ctrl-C; flexarm's warnings printed as one line each."""
    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001, ANN202
        if issubclass(category, FlexarmWarning):
            print(f"flexarm {command}: warning: {one_line(str(message))}", file=sys.stderr)
        else:
            default(message, category, filename, lineno, file, line)

    main_thread = threading.current_thread() is threading.main_thread()
    signals = (signal.SIGTERM, signal.SIGHUP) if main_thread else ()
    old = {signum: signal.signal(signum, _terminate) for signum in signals}
    with warnings.catch_warnings():
        default = warnings.showwarning
        warnings.simplefilter("always", FlexarmWarning)
        warnings.showwarning = show
        try:
            yield
        finally:
            for signum, handler in old.items():
                signal.signal(signum, handler)


#: Loggers of Dask that the command line keeps quiet (unless --debug): their warnings and
#: tracebacks (a worker lost, a task recomputed) are Dask's view of what flexarm reports itself.
_DASK_LOGGERS = ("distributed", "tornado")


@contextlib.contextmanager
def _quiet_dask(args: argparse.Namespace) -> Iterator[None]:
    """On a Dask cluster, Dask's logging down to critical messages (all of it with --debug):
    every logger of theirs, since Dask's configuration gives some their own level
    (``distributed.client``: a lost scheduler is logged there, with tracebacks, as the client
    closes)."""
    if args.debug or args.scheduler in ("serial", "local"):
        yield
        return
    import logging

    import distributed  # noqa: F401 (configures its loggers on import: before they are changed)

    loggers = [logging.getLogger(name) for name in list(logging.root.manager.loggerDict)
               if name.partition(".")[0] in _DASK_LOGGERS]
    levels = {logger: logger.level for logger in loggers}
    for logger in loggers:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for logger, level in levels.items():
            logger.setLevel(level)


def _command(argv: Sequence[str]) -> str | None:
    """The command named in ``argv``: its first word not an option (the options before it,
    --debug, --version and --help, take no value); None without one."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``flexarm`` command; returns the exit status.

    Exit status: 0 success; 2 bad input (a FlexarmError, one line on stderr); 1 a run or a
    cluster that failed, or the system refusing (no space left, ...); 130 Ctrl-C; 128 + N
    signal N (SIGTERM, SIGHUP). Interrupted or terminated, no partial output is left behind
    (``flexarm ilc`` keeps complete outputs of the iterations done).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    with _printable():
        return _main(argv)


@contextlib.contextmanager
def _printable() -> Iterator[None]:
    """stdout and stderr print any text: what their encoding cannot hold (a non-ASCII file name
    under PYTHONIOENCODING=ascii or a C locale) as backslash escapes, not a UnicodeEncodeError
    after the work is done; their previous setting back afterwards."""
    previous = []
    for stream in (sys.stdout, sys.stderr):
        errors = getattr(stream, "errors", None)
        if callable(getattr(stream, "reconfigure", None)) and errors in ("strict", None):
            with contextlib.suppress(Exception):  # a stream that cannot change: left as it is
                stream.reconfigure(errors="backslashreplace")
                previous.append((stream, errors or "strict"))
    try:
        yield
    finally:
        for stream, errors in previous:
            with contextlib.suppress(Exception):
                stream.reconfigure(errors=errors)


def _main(argv: list[str]) -> int:
    parser = _parser(_command(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or an option refused by the parser
        return int(exc.code or 0)
    try:
        with _handlers(args.command):
            return args.func(args)
    except FlexarmError as exc:
        if args.debug:
            raise
        print(f"flexarm {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt as exc:
        if args.debug:
            raise
        if isinstance(exc, _Terminated):
            print(f"flexarm {args.command}: terminated ({signal.Signals(exc.signum).name})", file=sys.stderr)
            return 128 + exc.signum
        print(f"flexarm {args.command}: interrupted", file=sys.stderr)
        return 130
    except (OSError, MemoryError) as exc:  # the system refused: disk full, a file removed meanwhile, ...
        if args.debug or isinstance(exc, BrokenPipeError):  # the reader went away: entry() stops quietly
            raise
        what = "out of memory" if isinstance(exc, MemoryError) else one_line(str(exc))
        print(f"flexarm {args.command}: error: {what}", file=sys.stderr)
        return 1


def entry() -> None:  # pragma: no cover (exercised through the installed command)
    """The console command: :func:`main`, then leave without the interpreter's teardown.

    By the time main returns every output is complete, closed and renamed into place, and any
    Dask cluster is closed; tearing down the ~2000 modules of xarray, pandas and dask
    would only add ~0.3 s to every command.
    """
    try:
        status = main()
        sys.stdout.flush()
        sys.stderr.flush()
    except BrokenPipeError:  # the reader went away (`flexarm info | head`): stop quietly
        status = 1
    os._exit(status)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The ``flexarm`` command line: run (outputs in three formats, options), info, help, and errors.

Bad input must end with exit status 2 and a short message on stderr, without a traceback and
without leaving an output file; a run that diverges with status 1.
"""

from __future__ import annotations

import errno
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.io import loadmat

import flexarm
from flexarm import cli, scenario, simulate
from flexarm.parameters import ControllerParameters, RobotParameters
from flexarm.scenarios import registered

SIGNALS = ["P_ref", "P", "qa_ref", "qa", "qa_dot", "qa_ddot", "qm_ref", "qm", "qm_meas",
           "tau_ffw", "tau_m", "u_m", "acc", "acc_meas",
           "F_tcp", "qm_noise", "qm_resolver", "tau_ripple", "tau_chirp", "acc_mount", "acc_offset", "acc_noise"]
LABELS = {"axis": ["x", "z"], "joint": ["1", "2"], "sensor_axis": ["xs", "zs"]}


@pytest.fixture(scope="module")
def expected() -> xr.Dataset:
    return simulate(scenario("sim1", "A"))


def run(argv, capsys) -> tuple[int, str, str]:
    """main(argv): exit status, stdout, stderr."""
    status = cli.main(argv)
    out, err = capsys.readouterr()
    return status, out, err


def assert_bad_input(status, out, err, *words):
    assert status == 2, (status, err)
    assert "Traceback" not in err and "Traceback" not in out
    lines = [line for line in err.splitlines() if line.strip()]
    # the message is one line
    assert len(lines) == 1 and lines[0].startswith("flexarm run: error:"), err
    for w in words:
        assert w in lines[-1], (w, lines[-1])


def run_args(out, *extra):
    return ["run", "--scenario", "sim1", "--path", "A", "--out", str(out), *extra]


# -- run: outputs ------------------------------------------------------------------------------------


def test_run_netcdf(tmp_path, capsys, expected):
    out = tmp_path / "r.nc"
    status, stdout, err = run(run_args(out), capsys)
    assert status == 0, err
    assert err == ""
    assert "scenario sim1, path A, seed 0" in stdout and str(out) in stdout
    assert "tcp error: max" in stdout and "mm" in stdout
    s = flexarm.metrics.summary(expected)
    assert f"{s['tcp_err_max_mm']:.4f} mm" in stdout
    assert "peak motor torque" in stdout
    with xr.open_dataset(out) as ds:
        ds = ds.load()
    assert set(ds.data_vars) == set(SIGNALS)
    for name in SIGNALS:
        np.testing.assert_array_equal(ds[name].values, expected[name].values, err_msg=name)
        assert ds[name].dims == expected[name].dims
    np.testing.assert_array_equal(ds["t"].values, expected["t"].values)
    for dim, labels in LABELS.items():
        assert [str(v) for v in ds[dim].values] == labels
    for key in ("scenario", "path", "seed", "ts", "flexarm_version"):
        assert ds.attrs[key] == expected.attrs[key], key
    # read back through the package too
    np.testing.assert_array_equal(flexarm.io.read_dataset(out)["P"].values, expected["P"].values)
    assert [p.name for p in tmp_path.iterdir()] == ["r.nc"]  # no temporary left behind


def test_run_writes_the_in_process_dataset(tmp_path, capsys, expected):
    """The file read back is the dataset of the same run in this process, to the bit."""
    out = tmp_path / "r.nc"
    status, stdout, err = run(run_args(out), capsys)
    assert (status, err) == (0, "") and "tcp error: max" in stdout
    xr.testing.assert_identical(flexarm.io.read_dataset(out), expected)


def test_run_mat(tmp_path, capsys, expected):
    out = tmp_path / "r.mat"
    status, _, err = run(run_args(out), capsys)
    assert status == 0, err
    m = loadmat(out)
    n = expected.sizes["t"]
    assert m["t"].shape == (n, 1)
    np.testing.assert_array_equal(m["t"][:, 0], expected["t"].values)
    for name in SIGNALS:
        assert m[name].shape == (n, 2), name
        np.testing.assert_array_equal(m[name], expected[name].values, err_msg=name)


def read_csv(path):
    """The run's attributes (from the JSON file beside the CSV), the header and the numbers."""
    import json

    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    rows = [[float(v) for v in line.split(",")] for line in lines[1:] if line]
    meta = json.loads(path.with_name(path.name + ".json").read_text())["attrs"]
    return meta, header, np.array(rows)


def test_run_csv(tmp_path, capsys, expected):
    out = tmp_path / "r.csv"
    status, _, err = run(run_args(out), capsys)
    assert status == 0, err
    meta, header, data = read_csv(out)
    expected_header = ["t"] + [
        f"{name}_{label}" for name in SIGNALS for label in LABELS[expected[name].dims[1]]
    ]
    assert header == expected_header
    assert {"P_x", "P_z", "qm_meas_1", "acc_meas_xs"} <= set(header)
    # 17 significant digits: the same doubles
    np.testing.assert_array_equal(data[:, 0], expected["t"].values)
    for j, col in enumerate(header[1:], start=1):
        name, label = col.rsplit("_", 1)
        np.testing.assert_array_equal(data[:, j], expected[name].sel({expected[name].dims[1]: label}).values,
                                      err_msg=col)
    assert meta["scenario"] == "sim1" and meta["path"] == "A" and meta["seed"] == 0
    assert meta["ts"] == 1e-3 and meta["flexarm_version"] == flexarm.__version__
    xr.testing.assert_identical(flexarm.io.read_dataset(out), expected)


def test_format_overrides_extension(tmp_path, capsys, expected):
    out = tmp_path / "r.dat"
    status, _, err = run(run_args(out, "--format", "csv"), capsys)
    assert status == 0, err
    _, header, data = read_csv(out)
    assert header[0] == "t" and data.shape == (expected.sizes["t"], 1 + 2 * len(SIGNALS))
    out = tmp_path / "r.nc"
    status, _, err = run(run_args(out, "--format", "mat"), capsys)
    assert status == 0, err
    np.testing.assert_array_equal(loadmat(out)["P"], expected["P"].values)


def test_run_params_and_ts(tmp_path, capsys, expected):
    params = tmp_path / "p.toml"
    params.write_text("[robot]\nk_low = [3.3e5, 1.6e5]\n\n[controller]\nKp = [12.0, 6.0]\n")
    out = tmp_path / "r.nc"
    status, _, err = run(run_args(out, "--params", str(params), "--seed", "4"), capsys)
    assert status == 0, err
    robot = RobotParameters.nominal().replace(k_low=(3.3e5, 1.6e5))
    controller = ControllerParameters.nominal().replace(Kp=(12.0, 6.0))
    want = simulate(scenario("sim1", "A", seed=4, robot=robot, controller=controller))
    with xr.open_dataset(out) as ds:
        np.testing.assert_array_equal(ds["P"].values, want["P"].values)
        assert ds.attrs["seed"] == 4
    assert not np.array_equal(want["P"].values, expected["P"].values)

    out2 = tmp_path / "r2.nc"
    status, stdout, err = run(run_args(out2, "--ts", "0.002"), capsys)
    assert status == 0, err
    assert "1651 samples" in stdout
    with xr.open_dataset(out2) as ds:
        assert ds.sizes["t"] == 1651 and ds.attrs["ts"] == 0.002
        np.testing.assert_array_equal(ds["P"].values, simulate(scenario("sim1", "A", ts=2e-3))["P"].values)


def test_run_other_scenario_and_path(tmp_path, capsys):
    out = tmp_path / "r.nc"
    status, stdout, err = run(["run", "--scenario", "ideal", "--path", "d", "--out", str(out)], capsys)
    assert status == 0, err
    with xr.open_dataset(out) as ds:
        assert ds.attrs["scenario"] == "ideal" and ds.attrs["path"] == "D"
        np.testing.assert_array_equal(ds["u_m"].values, ds["tau_m"].values)


# -- run: bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--seed", "-1"], ["--seed", "less than 0"]),
        (["--seed", "1.5"], ["--seed", "not an integer"]),
        (["--seed", "x"], ["--seed"]),
        (["--ts", "0"], ["--ts"]),
        (["--ts", "-0.001"], ["--ts"]),
        (["--ts", "nan"], ["--ts"]),
        (["--ts", "inf"], ["--ts"]),
        (["--ts", "1.0"], ["ts", "1"]),
        (["--ts", "1e-9"], ["ts"]),
        (["--format", "xls"], ["--format"]),
    ],
)
def test_run_bad_options(tmp_path, capsys, extra, words):
    out = tmp_path / "r.nc"
    assert_bad_input(*run(run_args(out, *extra), capsys), *words)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_run_unknown_scenario(tmp_path, capsys):
    out = tmp_path / "r.nc"
    status, out_, err = run(["run", "--scenario", "sim7", "--path", "A", "--out", str(out)], capsys)
    assert_bad_input(status, out_, err, "unknown scenario 'sim7'", "sim1")
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("path, words", [("E", ["unknown path 'E'"]), ("missing.csv", ["missing.csv", "not found"])])
def test_run_bad_path(tmp_path, capsys, path, words):
    out = tmp_path / "r.nc"
    status, out_, err = run(["run", "--scenario", "sim1", "--path", str(tmp_path / path) if path.endswith(".csv") else path,
                             "--out", str(out)], capsys)
    assert_bad_input(status, out_, err, *words)
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "text, words",
    [
        ("[robot\nk_low = 1\n", ["not valid TOML"]),
        ("[robot]\nk_low = [-3e5, 1.5e5]\n", ["k_low", "must be > 0"]),
        ("[robot]\nk_low = [3e6, 1.5e5]\n", ["k_low", "k_high"]),
        ("[robot]\nbogus = 1\n", ["unknown key", "bogus"]),
        ("[controller]\nts = 0.5\n", ["ts"]),
        ("[controller]\nKp = \"high\"\n", ["Kp"]),
        ("[motor]\nx = 1\n", ["motor"]),
    ],
)
def test_run_bad_params(tmp_path, capsys, text, words):
    params = tmp_path / "p.toml"
    params.write_text(text)
    out = tmp_path / "r.nc"
    status, out_, err = run(run_args(out, "--params", str(params)), capsys)
    assert_bad_input(status, out_, err, *words)
    assert str(params) in err
    assert not out.exists()


def test_run_missing_params(tmp_path, capsys):
    status, out_, err = run(run_args(tmp_path / "r.nc", "--params", str(tmp_path / "none.toml")), capsys)
    assert_bad_input(status, out_, err, "none.toml", "not found")


@pytest.mark.parametrize("dest", ["nodir/r.nc", "file.txt/r.nc"])
def test_run_unwritable_destination(tmp_path, capsys, dest):
    (tmp_path / "file.txt").write_text("x")
    out = tmp_path / dest
    status, out_, err = run(run_args(out), capsys)
    assert_bad_input(status, out_, err, "cannot write")
    assert len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_run_unknown_extension(tmp_path, capsys):
    out = tmp_path / "r.xlsx"
    assert_bad_input(*run(run_args(out), capsys), "unknown run-file extension", ".xlsx")
    assert not out.exists()


def test_run_missing_required(tmp_path, capsys):
    status, _, err = run(["run", "--path", "A", "--out", str(tmp_path / "r.nc")], capsys)
    assert status == 2 and "--scenario" in err and "Traceback" not in err


def test_run_diverging(tmp_path, capsys):
    params = tmp_path / "p.toml"
    params.write_text("[controller]\nKd = [50.0, 50.0]\n")
    out = tmp_path / "r.nc"
    status, stdout, err = run(run_args(out, "--params", str(params)), capsys)
    assert status == 1
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flexarm run: error:")
    assert "diverged at t = 0.0" in lines[0]
    assert not out.exists() and "tcp error" not in stdout


def test_debug_shows_traceback(tmp_path):
    with pytest.raises(flexarm.errors.ScenarioError):
        cli.main(["--debug", "run", "--scenario", "nope", "--path", "A", "--out", str(tmp_path / "r.nc")])


# -- help and info --------------------------------------------------------------------------------------


def test_help(capsys):
    status, out, _ = run(["--help"], capsys)
    assert status == 0
    for word in ("--version", "--debug", "run", "info"):
        assert word in out, word
    status, out, _ = run(["run", "--help"], capsys)
    assert status == 0
    for opt in ("--scenario", "--path", "--out", "--seed", "--params", "--ts", "--format", "--plot"):
        assert opt in out, opt
    for fmt in ("nc", "mat", "csv"):
        assert fmt in out
    status, out, _ = run(["info", "--help"], capsys)
    assert status == 0 and "--params" in out


def test_parser_of_one_command_is_that_of_all(capsys):
    """main builds only the options of the command it runs (tests/test_imports.py): each
    command's parser, and the top-level help, are the same as in the full parser."""
    full = cli._parser()
    commands = next(a for a in full._actions if isinstance(a, cli.argparse._SubParsersAction)).choices
    for name, command in commands.items():
        alone = cli._parser(name)
        sub = next(a for a in alone._actions if isinstance(a, cli.argparse._SubParsersAction)).choices
        assert sub[name].format_help() == command.format_help(), name
        assert alone.format_help() == full.format_help()
    status, out, _ = run(["--debug", "score", "--help"], capsys)
    assert status == 0 and out == commands["score"].format_help()


def test_command_word():
    assert cli._command(["--debug", "batch", "--runs", "3"]) == "batch"
    assert cli._command(["run", "--out", "info"]) == "run"
    assert cli._command(["--", "ilc"]) == "ilc"
    assert cli._command(["--version"]) is None and cli._command([]) is None


def test_version(capsys):
    status, out, _ = run(["--version"], capsys)
    assert status == 0 and flexarm.__version__ in out


def test_info(capsys):
    status, out, err = run(["info"], capsys)
    assert status == 0 and err == ""
    assert "robot parameters:" in out and "controller parameters:" in out
    robot, controller = RobotParameters.nominal(), ControllerParameters.nominal()
    for params in (robot, controller):
        for name, unit, _ in params.describe():
            line = next((ln for ln in out.splitlines() if ln.split() and ln.split()[0] == name), None)
            assert line is not None, name
            v = getattr(params, name)
            first = v[0] if isinstance(v, tuple) else v
            assert math.isclose(float(line.split()[1].rstrip(",")), first, rel_tol=1e-5), (name, line)
    for spec in registered():
        assert spec.name in out and spec.description in out


def test_info_with_params(tmp_path, capsys):
    params = tmp_path / "p.toml"
    params.write_text("[robot]\nk_low = [3.3e5, 1.6e5]\n")
    status, out, _ = run(["info", "--params", str(params)], capsys)
    assert status == 0
    assert str(params) in out and "330000" in out
    params.write_text("[robot\n")
    status, _, err = run(["info", "--params", str(params)], capsys)
    assert status == 2 and err.startswith("flexarm info: error:") and "Traceback" not in err


# -- signals, the system refusing, seeds: no traceback, no partial output -----------------------------

_SLOW_WRITE = """
import sys, time
import flexarm.io as io
write = io._write_nc
def slow(ds, path):  # the file is being written when the signal comes
    write(ds, path)
    print("writing", flush=True)
    time.sleep(120)
io._write_nc = slow
from flexarm import cli
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("signum, status, word", [(signal.SIGTERM, 143, "terminated (SIGTERM)"),
                                                 (signal.SIGINT, 130, "interrupted")])
def test_signal_during_the_write_leaves_nothing(tmp_path, signum, status, word):
    """Issue 14.8: SIGTERM is handled like Ctrl-C: the temporary file is removed."""
    out = tmp_path / "r.nc"
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_WRITE, *run_args(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".part")]  # caught in the act
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status
    assert err.strip() == f"flexarm run: {word}"
    assert list(tmp_path.iterdir()) == []


def test_stale_part_files_of_dead_writers_are_removed(tmp_path, capsys):
    """Issue 14.8: a .part left by a killed writer goes at the next write of the same target."""
    out = tmp_path / "r.nc"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f".r.nc.{dead}-k1ll3d.part"
    older = tmp_path / ".r.nc.x7_yz3.part"  # named as by earlier versions (no process id)
    alive = tmp_path / f".r.nc.{os.getpid()}-busy.part"  # another writer, still running
    other = tmp_path / f".q.nc.{dead}-k1ll3d.part"  # another target's: not this write's business
    for p in (stale, older, alive, other):
        p.write_bytes(b"\x89HDF half")
    status, _, err = run(run_args(out), capsys)
    assert status == 0, err
    assert not stale.exists() and not older.exists() and alive.exists() and other.exists()


def test_disk_full_is_one_line_exit_1(tmp_path, capsys, monkeypatch):
    def full(ds, path):
        path.write_bytes(b"\x89HDF")
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(flexarm.io, "_write_nc", full)
    status, _, err = run(run_args(tmp_path / "r.nc"), capsys)
    assert status == 1 and "Traceback" not in err
    assert err.strip().splitlines() == [err.strip()] and "No space left on device" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("seed", [str(2**64), str(2**63)])
def test_seed_beyond_64_bits_refused_first(tmp_path, capsys, seed):
    """Issue 14.4: refused up front, not after the whole run when writing."""
    out = tmp_path / "r.mat"
    assert_bad_input(*run(run_args(out, "--seed", seed), capsys), "--seed", "more than")
    with pytest.raises(flexarm.errors.ScenarioError, match="seed"):
        scenario("sim1", "A", seed=int(seed))


@pytest.mark.parametrize("fmt", ["nc", "mat", "csv"])
def test_largest_seed_is_stored_exactly(tmp_path, capsys, fmt):
    seed = 2**63 - 1
    out = tmp_path / f"r.{fmt}"
    status, _, err = run(run_args(out, "--seed", str(seed), "--ts", "0.01"), capsys)
    assert status == 0, err
    assert int(flexarm.io.read_dataset(out).attrs["seed"]) == seed
    if fmt == "nc":
        with xr.open_dataset(out) as ds:
            assert int(ds.attrs["seed"]) == seed
    elif fmt == "mat":
        assert int(loadmat(out)["metadata"]["seed"][0, 0].ravel()[0]) == seed


def test_simulate_of_a_name_is_a_scenario_error():
    with pytest.raises(flexarm.errors.ScenarioError, match="needs a Scenario"):
        simulate("sim1")


def test_plot_and_animate_destinations_checked_before_reading(tmp_path, capsys):
    for argv in (["plot", str(tmp_path / "none.nc"), "--out", str(tmp_path / "no" / "x.png")],
                 ["animate", str(tmp_path / "none.nc"), "--out", str(tmp_path / "no" / "x.gif")],
                 ["paths", "--plot", str(tmp_path / "no" / "x.png")]):
        status, _, err = run(argv, capsys)
        assert status == 2 and "cannot write" in err and err.count("\n") == 1, argv


# -- score: destinations refused first, plugins under a guard ---------------------------------------


def test_score_bad_destinations_refused_before_scoring(tmp_path, capsys):
    """Issue 14.9: not after scoring (and after the CSV was written)."""
    table = tmp_path / "t.csv"
    for extra, words in ((["--plot", str(tmp_path / "s.xyz")], ["s.xyz", "extension"]),
                         (["--out", str(tmp_path / "t.xlsx")], ["t.xlsx", "CSV"])):
        status, stdout, err = run(["score", "--scenarios", "sim1", "--paths", "A", "--out", str(table), *extra],
                                  capsys)
        assert status == 2 and stdout == "" and err.count("\n") == 1, err
        assert all(w in err for w in words), err
        assert not table.exists()


def _flexarm_command() -> list[str]:
    """The installed console command (not python -m: its sys.path has the current directory)."""
    script = Path(sys.executable).with_name("flexarm")
    return [str(script)] if script.exists() else [sys.executable, "-m", "flexarm.cli"]


@pytest.mark.parametrize("body, words", [
    ("import sys\n\ndef est(inp):\n    sys.exit(0)\n", ["estimator 'mine:est' called sys.exit(0)"]),
    ("import sys\n\ndef est(inp):\n    sys.exit(3)\n", ["estimator 'mine:est' called sys.exit(3)"]),
    ("import sys\nsys.exit(4)\n", ["cannot import module 'mine'", "sys.exit(4)"]),
    ("def est(inp):\n    return 42\n", ["mine:est"]),
])
def test_score_user_estimator_exits_or_misbehaves_end_to_end(tmp_path, body, words):
    """Issue 14.6: a plugin's sys.exit is the named one-line error, exit 2 (not its own status)."""
    (tmp_path / "mine.py").write_text(body)
    out = subprocess.run([*_flexarm_command(), "score", "--estimators", "motor,mine:est", "--scenarios", "sim1",
                          "--paths", "A"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out
    assert out.stdout == "" and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert out.stderr.startswith("flexarm score: error:") and all(w in out.stderr for w in words), out.stderr


def test_score_ctrl_c_interrupts_a_user_estimator(tmp_path):
    (tmp_path / "slow.py").write_text("import time\n\ndef est(inp):\n    print('estimating', flush=True)\n"
                                      "    time.sleep(120)\n")
    proc = subprocess.Popen([*_flexarm_command(), "score", "--estimators", "slow:est", "--scenarios", "sim1",
                             "--paths", "A"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "estimating"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err.strip() == "flexarm score: interrupted"


# -- run files of every format as inputs of plot, animate and score ------------------------------------


@pytest.mark.parametrize("ext", [".nc", ".mat", ".csv"])
def test_score_a_run_file(tmp_path, capsys, ext):
    sc = scenario("sim3", "C", seed=4, tcp_force=flexarm.effects.TcpForce(A_F=80.0))
    run_file = flexarm.io.write_dataset(simulate(sc), tmp_path / f"r{ext}")
    table = tmp_path / "score.csv"
    status, out, err = run(["score", "--run", str(run_file), "--estimators", "motor,motor-deflection",
                            "--out", str(table)], capsys)
    assert status == 0, err
    expected = flexarm.estimators.score_dataset(["motor", "motor-deflection"], simulate(sc), sc)
    assert out.startswith(flexarm.estimators.format_table(expected)) and f"run file {run_file}" in out
    lines = table.read_text().splitlines()
    assert len(lines) == 3 and lines[1] == f"motor,sim3,C,4,{expected[0]['rmse_mm']!r},{expected[0]['max_mm']!r},,"
    status, _, err = run(["score", "--run", str(run_file), "--paths", "A"], capsys)
    assert status == 2 and "--paths does not apply" in err


def test_a_device_or_pipe_is_not_replaced_by_an_output(tmp_path, capsys):
    """Writing renames a finished temporary file onto the target: never onto a device or a pipe
    (as root, `--out /dev/null` would have replaced /dev/null)."""
    fifo = tmp_path / "pipe.nc"
    os.mkfifo(fifo)
    assert_bad_input(*run(run_args(fifo), capsys), "not a regular file")
    assert fifo.is_fifo() and [p.name for p in tmp_path.iterdir()] == ["pipe.nc"]


@pytest.mark.parametrize("argv", [
    ["run", "--path", "A", "--out", "o.nc", "--config", "x\0.toml"],
    ["run", "--scenario", "sim1", "--path", "A", "--out", "o.nc", "--params", "\0"],
    ["run", "--scenario", "sim1", "--path", "A", "--out", "o\0.nc"],
    ["batch", "--scenario", "sim1", "--path", "A", "--runs", "1", "--out", "s\0/t"],
    ["score", "--out", "t\0.csv"],
])
def test_a_null_character_in_a_file_name_is_one_line(tmp_path, monkeypatch, capsys, argv):
    """No file system takes a null in a name; Python raises ValueError, which once escaped as a traceback."""
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "null character" in err
    assert list(tmp_path.iterdir()) == []


def test_a_file_name_the_terminal_cannot_encode_is_printed_escaped(tmp_path, monkeypatch):
    """PYTHONIOENCODING=ascii and a non-ASCII --out: the run is written and reported (the name with a
    backslash escape), exit 0, not a UnicodeEncodeError after the file is written; errors too."""
    import io

    out, err = (io.TextIOWrapper(io.BytesIO(), encoding="ascii") for _ in range(2))
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", err)
    dest = tmp_path / "r\u00e9sultat.nc"
    assert cli.main(["run", "--scenario", "ideal", "--path", "A", "--out", str(dest)]) == 0
    assert cli.main(["plot", str(tmp_path / "n\u00e9ant.nc"), "--out", str(tmp_path / "x.png")]) == 2
    assert out.errors == err.errors == "strict"  # as they were, after the command
    out.flush()
    err.flush()
    printed, errors = out.buffer.getvalue().decode("ascii"), err.buffer.getvalue().decode("ascii")
    assert dest.exists() and f"-> {tmp_path}/r\\xe9sultat.nc" in printed
    assert errors.startswith("flexarm plot: error: ") and "n\\xe9ant.nc" in errors and len(errors.splitlines()) == 1


def test_every_error_and_warning_is_printed_on_one_line(monkeypatch, capsys):
    """A message that quotes a multi-line one (a library's, a plugin's) still gives one line on stderr."""
    import warnings

    def info(args):
        warnings.warn("a record\nwas damaged", flexarm.errors.FlexarmWarning, stacklevel=1)
        raise flexarm.errors.StudyError("cannot read it (OSError: first\n  second\n)")

    monkeypatch.setattr(cli, "_cmd_info", info)
    assert cli.main(["info"]) == 2
    assert capsys.readouterr().err == ("flexarm info: warning: a record | was damaged\n"
                                       "flexarm info: error: cannot read it (OSError: first | second | )\n")


def test_an_option_value_is_echoed_abbreviated(capsys):
    """A refused option value of a megabyte is shown abbreviated, on one short line."""
    assert cli.main(["run", "--scenario", "sim1", "--path", "A", "--out", "x.nc", "--ts", "x" * 1_000_000]) == 2
    err = capsys.readouterr().err
    assert err.startswith("flexarm run: error: argument --ts: 'xxx") and "..." in err and len(err) < 400

"""The command line of controllers in the loop: ``flexarm run --controller`` and ``flexarm ilc``."""

from __future__ import annotations

import csv
import sys

import numpy as np
import pytest
import xarray as xr

import flexarm
from flexarm import cli, learning

CONTROLLER_FILE = '''
import numpy as np
from flexarm.controllers import Pid


class Soft(Pid):
    """The built-in PID with half the proportional gain."""

    def reset(self, ctx):
        self.gains = ctx.gains.replace(Kp=tuple(0.5 * k for k in ctx.gains.Kp))
        super().reset(ctx)


class Interrupts(Pid):
    def step(self, k, obs):
        if k == 5:
            raise KeyboardInterrupt
        return super().step(k, obs)


class Broken(Pid):
    def step(self, k, obs):
        if k == 5:
            return np.array([np.nan, 0.0])
        return super().step(k, obs)
'''


def run(argv, capsys):
    status = cli.main(argv)
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture
def in_controller_dir(tmp_path, monkeypatch):
    (tmp_path / "my_ctrl_cli.py").write_text(CONTROLLER_FILE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    yield tmp_path
    sys.modules.pop("my_ctrl_cli", None)


def test_run_with_a_controller_from_the_current_directory(in_controller_dir, capsys):
    out = in_controller_dir / "r.nc"
    status, stdout, err = run(["run", "--scenario", "sim1", "--path", "A", "--out", str(out),
                               "--controller", "my_ctrl_cli:Soft"], capsys)
    assert status == 0, err
    assert "controller my_ctrl_cli:Soft" in stdout
    with xr.open_dataset(out) as ds:
        assert ds.attrs["controller"] == "my_ctrl_cli:Soft"
        soft = flexarm.ControllerParameters.nominal().replace(Kp=(5.5, 2.85))
        ref = flexarm.simulate(flexarm.scenario("sim1", "A", controller=soft))
        np.testing.assert_allclose(ds["P"].values, ref["P"].values, rtol=0, atol=1e-12)


@pytest.mark.parametrize("spec, words", [
    ("my_ctrl_cli:Broken", ["controller 'my_ctrl_cli:Broken' at sample 5", "non-finite torque"]),
    ("my_ctrl_cli:Nope", ["has no attribute 'Nope'"]),
    ("nope_module_xyz:make", ["cannot import module 'nope_module_xyz'"]),
])
def test_run_with_a_bad_controller(in_controller_dir, capsys, spec, words):
    out = in_controller_dir / "r.nc"
    status, stdout, err = run(["run", "--scenario", "sim1", "--path", "A", "--out", str(out), "--controller", spec],
                              capsys)
    assert status == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flexarm run: error:"), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out.exists()


def test_a_controller_raising_ctrl_c_interrupts_the_run(in_controller_dir, capsys):
    """A KeyboardInterrupt in step is an interruption (exit 130)."""
    out = in_controller_dir / "r.nc"
    status, stdout, err = run(["run", "--scenario", "sim1", "--path", "A", "--out", str(out),
                               "--controller", "my_ctrl_cli:Interrupts"], capsys)
    assert (status, err) == (130, "flexarm run: interrupted\n")
    assert not out.exists()


def test_ilc_command(tmp_path, capsys):
    table, plot = tmp_path / "t.csv", tmp_path / "ilc.png"
    status, stdout, err = run(["ilc", "--scenario", "sim1", "--path", "D", "--iterations", "1",
                               "--out", str(table), "--plot", str(plot)], capsys)
    assert status == 0, err
    assert "ILC on scenario sim1, path D; learnt from: ekf" in stdout and "reduced" in stdout
    rows = list(csv.DictReader(table.open()))
    assert list(rows[0]) == list(learning.COLUMNS) and [r["iteration"] for r in rows] == ["0", "1"]
    assert float(rows[1]["true_rms_mm"]) < float(rows[0]["true_rms_mm"])
    assert plot.stat().st_size > 10_000


def test_ilc_truth_is_labelled(tmp_path, capsys):
    status, stdout, err = run(["ilc", "--scenario", "sim1", "--path", "A", "--iterations", "1",
                               "--estimator", "truth"], capsys)
    assert status == 0, err
    assert "learnt from: truth (the simulated true tcp: a comparison, not available to a real controller)" in stdout


#: An estimator that stops the learning in iteration 3 (its 4th call): it raises, or signals
#: the process; each call records the --out table as it was then.
STOPPING_ESTIMATOR = '''
import os
import signal
from pathlib import Path

from flexarm.estimators.baselines import motor

tables = []


def make(how):
    def estimate(inp):
        tables.append(Path("t.csv").read_text() if Path("t.csv").exists() else None)
        if len(tables) == 4:
            if how == "raise":
                raise ValueError("a bug in iteration 3")
            os.kill(os.getpid(), getattr(signal, how))
        return motor(inp)
    return estimate


stops = {how: make(how) for how in ("raise", "SIGINT", "SIGTERM")}
raise_ = stops["raise"]
SIGINT = stops["SIGINT"]
SIGTERM = stops["SIGTERM"]
'''


@pytest.mark.parametrize("how, status, last", [
    ("raise_", 2, ("flexarm ilc: error: ILC iteration 3: estimator 'stop_ilc_cli:raise_' raised ValueError: "
                   "a bug in iteration 3")),
    ("SIGINT", 130, "flexarm ilc: interrupted"),
    ("SIGTERM", 143, "flexarm ilc: terminated (SIGTERM)"),
])
def test_ilc_keeps_the_iterations_done(tmp_path, monkeypatch, capsys, how, status, last):
    """Stopped in iteration 3 of 6, the runs 0-2 are printed, in --out and in --plot; the table
    was rewritten after every run (so a kill -9 too leaves the runs done), and one line says why."""
    (tmp_path / "stop_ilc_cli.py").write_text(STOPPING_ESTIMATOR)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    try:
        got, stdout, err = run(["ilc", "--scenario", "sim1", "--path", "D", "--iterations", "6", "--estimator",
                                f"stop_ilc_cli:{how}", "--out", "t.csv", "--plot", "ilc.png"], capsys)
        tables = sys.modules["stop_ilc_cli"].tables
    finally:
        sys.modules.pop("stop_ilc_cli", None)
    assert got == status and err.splitlines() == [last]
    lines = stdout.splitlines()
    assert [line.split()[0] for line in lines[3:6]] == ["0", "1", "2"]  # each run printed
    assert lines[6:] == ["stopped after iteration 2 of 6: kept iterations 0-2", lines[7], "table -> t.csv",
                         "plot -> ilc.png"] and lines[7].startswith("true rms error reduced")
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    assert [r["iteration"] for r in rows] == ["0", "1", "2"]
    assert (tmp_path / "ilc.png").stat().st_size > 10_000
    # before run j the table held the runs 0..j-1
    assert tables[0] is None
    assert [[r["iteration"] for r in csv.DictReader(t.splitlines())] for t in tables[1:]] == [["0"], ["0", "1"],
                                                                                               ["0", "1", "2"]]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ilc.png", "stop_ilc_cli.py", "t.csv"]


def test_ilc_iterations_have_a_limit(capsys):
    status, stdout, err = run(["ilc", "--scenario", "sim1", "--path", "A", "--iterations",
                               str(learning.MAX_ITERATIONS + 1)], capsys)
    assert status == 2 and f"is more than {learning.MAX_ITERATIONS}" in err and stdout == ""


@pytest.mark.parametrize("extra, words", [
    (["--estimator", "oracle"], ["unknown estimator 'oracle'"]),
    (["--gain", "2"], ["gain = 2.0: must be in (0, 1]"]),
    (["--cutoff", "800"], ["Nyquist"]),
    (["--cutoff", "1e-300"], ["LearningLaw.cutoff = 1e-300 Hz: too low for a Q filter of order 2"]),
    (["--iterations", "-1"], ["--iterations"]),
])
def test_ilc_bad_input(tmp_path, capsys, extra, words):
    table = tmp_path / "t.csv"
    status, stdout, err = run(["ilc", "--scenario", "sim1", "--path", "A", "--out", str(table), *extra], capsys)
    assert status == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    for w in words:
        assert w in err, (w, err)
    assert not table.exists()

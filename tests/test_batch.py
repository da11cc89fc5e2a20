"""Batch studies: scheduler independence, seeds by (path, run), growth, durability under kills,
damaged records, changed inputs, dead clusters, failures recorded."""

from __future__ import annotations

import csv
import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flexarm
from flexarm import cli
from flexarm.batch import SUMMARY_COLUMNS, Study, batch, error_distribution, map_runs, read_summary
from flexarm.errors import ClusterError, FlexarmWarning, ParameterError, PathError, ScenarioError, StudyError

STUDY = Study("sim2", ("A", "C"), runs=3, seed=7)


def rows_of(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def serial(study: Study, out: Path) -> str:
    return batch(study, out, scheduler="serial", progress=False).read_text()


@pytest.fixture(scope="module")
def serial_summary(tmp_path_factory):
    return serial(STUDY, tmp_path_factory.mktemp("serial") / "study")


def test_summary_layout(serial_summary):
    rows = rows_of(serial_summary)
    assert [(r["path"], int(r["run"])) for r in rows] == [("A", 0), ("A", 1), ("A", 2), ("C", 0), ("C", 1), ("C", 2)]
    assert list(rows[0]) == list(SUMMARY_COLUMNS)
    assert all(r["status"] == "ok" for r in rows)
    # sim2 draws its model errors per run within +/-20 % stiffness, +/-50 % friction
    k = np.array([float(r["err_k_low"]) for r in rows])
    f = np.array([float(r["err_f_c"]) for r in rows])
    assert np.all(np.abs(k) <= 0.2) and np.all(np.abs(f) <= 0.5) and len(set(k)) == 6
    assert all(float(r["err_psi"]) == 0.0 for r in rows)
    assert len({r["seed"] for r in rows}) == 6
    assert all(0 <= int(r["seed"]) < 2**63 for r in rows)


def test_local_cluster_equals_serial(serial_summary, tmp_path):
    local = batch(STUDY, tmp_path / "study", scheduler="local", workers=2, progress=False)
    assert local.read_text() == serial_summary


def test_a_run_depends_on_its_path_and_index_only(serial_summary, tmp_path):
    """Path C's run 1 is the same run alone, among other paths, and in a larger study."""
    rows = {(r["path"], r["run"]): r for r in rows_of(serial_summary)}
    alone = rows_of(serial(Study("sim2", ("C",), runs=2, seed=7), tmp_path / "c"))
    assert [rows["C", r["run"]] for r in alone] == alone
    other_order = rows_of(serial(Study("sim2", ("D", "C", "A"), runs=1, seed=7), tmp_path / "dca"))
    assert other_order[1] == rows["C", "0"] and other_order[2] == rows["A", "0"]
    # the seeds follow from (seed, path, run) alone, as documented
    sc, drawn = STUDY.scenario_for(2, "C")
    assert sc.seed == int(rows["C", "2"]["seed"]) and drawn.k_low == float(rows["C", "2"]["err_k_low"])


def test_a_runs_seeds_follow_the_paths_identity_not_its_place(tmp_path):
    """Study.seeds without running anything: a path's seeds are the same wherever it stands in
    --path; a CSV path's follow its content (a copy under another name has the same seeds, an
    edited file others), and two paths never share a run's seed."""
    def seeds(study: Study, path: str, runs: int = 3) -> list[int]:
        return [study.seeds(r, path)[0] for r in range(runs)]

    c = seeds(Study("sim2", ("C",), runs=3, seed=7), "C")
    assert seeds(Study("sim2", ("A", "C"), runs=3, seed=7), "C") == c
    assert seeds(Study("sim2", ("D", "B", "C"), runs=3, seed=7), "C") == c
    assert seeds(Study("sim2", ("C", "A"), runs=3, seed=7), "A") == seeds(Study("sim2", ("A",), runs=3, seed=7), "A")
    assert not set(c) & set(seeds(Study("sim2", ("A", "C"), runs=3, seed=7), "A"))
    assert seeds(Study("sim2", ("C",), runs=3, seed=8), "C") != c
    # the draws of the model errors likewise
    assert Study("sim2", ("A", "C"), runs=3, seed=7).draw(1, "C") == Study("sim2", ("C",), runs=3, seed=7).draw(1, "C")
    first, copy, edited = tmp_path / "first.csv", tmp_path / "copy.csv", tmp_path / "edited.csv"
    first.write_text(PATH_CSV)
    copy.write_text(PATH_CSV)
    edited.write_text(EDITED_CSV)
    mine = seeds(Study("sim1", (str(first), "A"), runs=2), str(first), 2)
    assert seeds(Study("sim1", ("B", str(copy)), runs=2), str(copy), 2) == mine
    assert not set(seeds(Study("sim1", (str(edited),), runs=2), str(edited), 2)) & set(mine)


def test_grown_study_equals_a_fresh_one(serial_summary, tmp_path):
    out = tmp_path / "grown"
    serial(Study("sim2", ("A", "C"), runs=1, seed=7), out)
    stamp = (out / "records" / "0" / "0.json").stat().st_mtime_ns
    assert serial(STUDY, out) == serial_summary
    assert (out / "records" / "0" / "0.json").stat().st_mtime_ns == stamp  # not computed again
    meta = json.loads((out / "study.json").read_text())
    assert meta["study"]["runs"] == 3 and len(meta["commands"]) == 2
    with pytest.raises(StudyError, match="can grow a study but not shrink"):
        serial(Study("sim2", ("A", "C"), runs=2, seed=7), out)


def test_same_study_again_skips_and_different_settings_refused(tmp_path):
    study = Study("sim1", ("B",), runs=2, seed=1)
    out = tmp_path / "s"
    first = serial(study, out)
    stamp = (out / "records" / "0" / "0.json").stat().st_mtime_ns
    assert serial(study, out) == first
    assert (out / "records" / "0" / "0.json").stat().st_mtime_ns == stamp  # not run again
    for other, what in [(Study("sim1", ("B",), runs=2, seed=2), "seed"),
                        (Study("sim3", ("B",), runs=2, seed=1), "scenario"),
                        (Study("sim1", ("B", "A"), runs=2, seed=1), "paths"),
                        (Study("sim1", ("B",), runs=2, seed=1, ts=2e-3), "ts")]:
        with pytest.raises(StudyError, match=f"different study.*{what}"):
            serial(other, out)
    meta = json.loads((out / "study.json").read_text())
    assert meta["study"]["seed"] == 1 and "flexarm_version" in meta and "versions" in meta


def test_older_study_layout_refused(tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "study.json").write_text(json.dumps({"study": STUDY.to_json(), "flexarm_version": "0.1.0"}))
    with pytest.raises(StudyError, match="older layout"):
        serial(STUDY, out)


def _line_csv() -> str:
    """A CSV path 10 cm along a diagonal in 1.6 s, from rest to rest (minimum-jerk waypoints)."""
    t = np.round(np.arange(0.0, 1.61, 0.1), 3)
    s = 10 * (t / 1.6) ** 3 - 15 * (t / 1.6) ** 4 + 6 * (t / 1.6) ** 5
    return "t,x,z\n" + "".join(f"{a:g},{1.5 + 0.1 * b:.6f},{0.6 + 0.1 * b:.6f}\n" for a, b in zip(t, s))


PATH_CSV = _line_csv()
EDITED_CSV = PATH_CSV.replace("0.8,1.550000", "0.8,1.550100")  # one waypoint 0.1 mm away


def test_edited_csv_path_is_a_different_study(tmp_path):
    """Issue 14.1: a resumed (or rerun) study must not mix runs of the old and the new path."""
    path = tmp_path / "mod.csv"
    path.write_text(PATH_CSV)
    study = Study("sim1", (str(path),), runs=2)
    out = tmp_path / "s"
    serial(study, out)
    assert json.loads((out / "study.json").read_text())["study"]["path_sha256"][0] is not None
    assert EDITED_CSV != PATH_CSV
    path.write_text(EDITED_CSV)
    with pytest.raises(StudyError, match="mod.csv.*changed"):
        serial(Study("sim1", (str(path),), runs=2), out)
    (out / "records" / "0" / "1.json").unlink()  # an interrupted study: the same refusal
    with pytest.raises(StudyError, match="changed"):
        serial(Study("sim1", (str(path),), runs=2), out)
    path.write_text(PATH_CSV)  # restored: the study completes
    assert len(read_summary(batch(study, out, scheduler="serial", progress=False))) == 2


def test_edited_parameter_file_is_a_different_study(tmp_path, capsys):
    params = tmp_path / "p.toml"
    params.write_text("[controller]\nKp = [12.0, 6.0]\n")
    argv = ["batch", "--scenario", "sim1", "--path", "A", "--runs", "1", "--out", str(tmp_path / "s"),
            "--params", str(params), "--scheduler", "serial"]
    assert cli.main(argv) == 0
    params.write_text("[controller]\nKp = [12.5, 6.0]\n")
    assert cli.main(argv) == 2
    assert "different study (differs in: controller.Kp)" in capsys.readouterr().err


def test_a_scenario_file_study_is_the_named_study_and_compared_by_content(tmp_path, serial_summary, capsys):
    """--config: the runs of sim2 from its scenario file equal those of --scenario sim2; an edit
    that changes a setting is a different study, one that does not (the file's seed) is not."""
    config = tmp_path / "sim2.toml"
    config.write_text(flexarm.scenario("sim2", "A").to_toml())
    out = tmp_path / "s"
    argv = ["batch", "--config", str(config), "--path", "A,C", "--runs", "3", "--seed", "7", "--out", str(out),
            "--scheduler", "serial"]
    assert cli.main(argv) == 0
    assert (out / "summary.csv").read_text() == serial_summary
    text = config.read_text()
    config.write_text(re.sub(r"\nseed = 0\b", "\nseed = 5", text))  # each run has its own seed anyway
    assert cli.main(argv) == 0
    config.write_text(re.sub(r"(\[noise\][^\[]*?\non = )true", r"\g<1>false", text))
    assert cli.main(argv) == 2
    assert "different study (differs in: noise.on)" in capsys.readouterr().err
    assert cli.main([*argv, "--scenario", "sim2"]) == 2
    assert "--scenario or --config" in capsys.readouterr().err


def test_a_csv_path_is_read_once_in_the_client(tmp_path):
    """The workers need not see the file: the study carries the path."""
    path = tmp_path / "mod.csv"
    path.write_text(PATH_CSV)
    study = Study("sim1", (str(path),), runs=2)
    path.unlink()
    sc, _ = study.scenario_for(1)
    assert sc.path.name == "mod"


def test_keep_signals(tmp_path):
    import xarray as xr

    import flexarm

    study = Study("sim1", ("A",), runs=1, seed=4, keep_signals=True)
    serial(study, tmp_path / "s")
    with xr.open_dataset(tmp_path / "s" / "runs" / "0" / "0.nc") as ds:
        sc, _ = study.scenario_for(0, "A")
        ref = flexarm.simulate(sc)
        np.testing.assert_array_equal(ds["P"].values, ref["P"].values)


def test_failing_run_recorded_with_its_draw(tmp_path):
    # k_high drawn within +/-95 % falls below k_low in some runs: an invalid model, recorded.
    study = Study("sim2", ("A",), runs=6, seed=3, model_error={"k_high": 0.95})
    rows = read_summary(batch(study, tmp_path / "s", scheduler="serial", progress=False))
    status = [r["status"] for r in rows]
    assert "failed" in status and "ok" in status
    bad = rows[status.index("failed")]
    assert "ParameterError" in bad["error"] and "k_low" in bad["error"]
    assert bad["tcp_err_max_mm"] == ""
    # what was drawn is recorded: the failure can be reproduced
    assert float(bad["err_k_high"]) < 0 and int(bad["seed"]) == study.seeds(int(bad["run"]))[0]
    # a failed run is done: not computed again (nor warned about) when the study is run again
    record = tmp_path / "s" / "records" / "0" / f"{bad['run']}.json"
    stamp = record.stat().st_mtime_ns
    with warnings.catch_warnings():
        warnings.simplefilter("error", FlexarmWarning)
        batch(study, tmp_path / "s", scheduler="serial", progress=False)
    assert record.stat().st_mtime_ns == stamp


def test_a_directory_that_is_not_a_study_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(StudyError, match="holds other files and no study.json"):
        serial(STUDY, tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_damaged_records_are_computed_again(tmp_path, recwarn):
    """Issue 14.7: an empty or truncated record must not make the study impossible to finish."""
    study = Study("sim1", ("C",), runs=3, seed=2)
    reference = serial(study, tmp_path / "ref")
    out = tmp_path / "s"
    serial(study, out)
    (out / "summary.csv").unlink()
    (out / "records" / "0" / "0.json").write_text("")
    (out / "records" / "0" / "1.json").write_text('{"run": 1, "scen')
    (out / "records" / "0" / "2.json").write_text('{"run": 7}')
    other = json.loads((tmp_path / "ref" / "records" / "0" / "1.json").read_text())
    (tmp_path / "other").mkdir()
    serial(Study("sim1", ("C",), runs=4, seed=3), tmp_path / "other")  # another study's run 3
    (out / "records" / "0" / "3.json").write_text((tmp_path / "other" / "records" / "0" / "3.json").read_text())
    study = Study("sim1", ("C",), runs=4, seed=2)  # grown: run 3 must not be taken from the other study
    reference = serial(study, tmp_path / "ref4")
    assert serial(study, out) == reference
    messages = [str(w.message) for w in recwarn if issubclass(w.category, FlexarmWarning)]
    assert len(messages) == 4 and all("computed again" in m for m in messages)
    assert other["seed"] == study.seeds(1)[0]
    assert "unreadable record" in messages[0] or "unreadable record" in messages[1]


def test_damaged_signals_are_computed_again(tmp_path):
    study = Study("sim1", ("C",), runs=1, seed=2, keep_signals=True)
    out = tmp_path / "s"
    serial(study, out)
    nc = out / "runs" / "0" / "0.nc"
    whole = nc.read_bytes()
    nc.write_bytes(whole[: len(whole) // 2])
    with pytest.warns(FlexarmWarning, match="signals.*damaged"):
        serial(study, out)
    assert nc.read_bytes() == whole


@pytest.mark.parametrize("kwargs, error, match", [
    ({"paths": ("far.csv",)}, PathError, "far: at t = .* out of reach"),
    ({"paths": ("A", "a")}, StudyError, "same path"),
    ({"paths": "AB"}, PathError, "unknown path 'AB'"),
    ({"paths": ()}, StudyError, "at least one path"),
    ({"paths": (3,)}, StudyError, "not a path name"),
    ({"runs": 0}, StudyError, "runs"),
    ({"runs": 2.0}, StudyError, "runs"),
    ({"runs": 10**9}, StudyError, "runs"),
    ({"seed": 2**64}, StudyError, "seed"),
    ({"seed": -1}, StudyError, "seed"),
    ({"params": {"robots": {"m": [1.0, 1.0]}}}, StudyError, "unknown table.*robots"),
    ({"params": {"robot": {"bogus": 1.0}}}, ParameterError, "bogus"),
    ({"params": {"robot": []}}, StudyError, "must be a table"),
    ({"model_error": {"k_high": 1.5}}, StudyError, r"range.*\[0, 1\)"),
    ({"model_error": {"k_high": -0.2}}, StudyError, "range"),
    ({"model_error": {"stiffness": 0.2}}, StudyError, "unknown parameter"),
    ({"model_error": {"k_low": float("nan")}}, StudyError, "plain numbers"),
    ({"keep_signals": "yes"}, StudyError, "keep_signals"),
    ({"ts": "0.001"}, StudyError, "ts"),
    ({"scenario": "sim9"}, ScenarioError, "unknown scenario"),
])
def test_bad_studies_refused_before_any_run(tmp_path, monkeypatch, kwargs, error, match):
    """Issue 14.2 and 14.9: whatever does not depend on a run's draw is checked up front."""
    (tmp_path / "far.csv").write_text("t,x,z\n0,1.5,0.6\n1.0,3.5,0.6\n")  # beyond l1 + l2
    monkeypatch.chdir(tmp_path)
    settings = {"scenario": "sim1", "paths": ("A",), "runs": 2} | kwargs
    with pytest.raises(error, match=match):
        Study(**settings)


def test_a_single_path_name_is_one_path():
    assert Study("sim1", "b", runs=1).paths == ("B",)


def test_cli_path_outside_the_workspace_exit_2_no_directory(tmp_path, capsys):
    (tmp_path / "far.csv").write_text("t,x,z\n0,1.5,0.6\n1.0,3.5,0.6\n")
    out = tmp_path / "s"
    status = cli.main(["batch", "--scenario", "sim1", "--path", str(tmp_path / "far.csv"), "--runs", "3",
                       "--out", str(out), "--scheduler", "serial"])
    err = capsys.readouterr().err
    assert status == 2 and len(err.strip().splitlines()) == 1 and "path far: at t =" in err
    assert not out.exists()


def test_all_runs_failed_exit_1(tmp_path, capsys):
    params = tmp_path / "p.toml"
    params.write_text("[controller]\nKd = [50.0, 50.0]\n")  # the loop diverges at once
    status = cli.main(["batch", "--scenario", "sim1", "--path", "A", "--runs", "2", "--params", str(params),
                       "--out", str(tmp_path / "s"), "--scheduler", "serial"])
    out, err = capsys.readouterr()
    assert status == 1 and "all 2 runs failed" in err and "diverged" in err
    assert len(read_summary(tmp_path / "s")) == 2  # recorded all the same


@pytest.mark.parametrize("how", ["mkdir refused", "read-only directory"])
def test_unwritable_out_is_refused_first(tmp_path, capsys, monkeypatch, how):
    """Issue 14.5: a one-line error, not a PermissionError traceback."""
    parent = tmp_path / "ro"
    parent.mkdir()
    if how == "read-only directory":
        parent.chmod(0o500)
        if os.access(parent, os.W_OK):
            pytest.skip("running as root: permissions do not stop writing")
    else:
        def refuse(self, *a, **k):
            raise PermissionError(13, "Permission denied", str(self))
        monkeypatch.setattr(Path, "mkdir", refuse)
    status = cli.main(["batch", "--scenario", "sim1", "--path", "A", "--runs", "1", "--out", str(parent / "s"),
                       "--scheduler", "serial"])
    err = capsys.readouterr().err
    parent.chmod(0o700)
    assert status == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and str(parent / "s") in err
    assert not (parent / "s").exists()


def test_unreachable_scheduler_leaves_no_directory(tmp_path, capsys):
    out = tmp_path / "s"
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    status = cli.main(["batch", "--scenario", "sim1", "--path", "A", "--runs", "1", "--out", str(out),
                       "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert status == 2 and "cannot reach the Dask scheduler" in capsys.readouterr().err
    assert not out.exists()


def _forked_workers():
    """Dask worker processes forked from the (warm) test process: seconds faster to start."""
    import dask

    return dask.config.set({"distributed.worker.multiprocessing-method": "fork"})


def _wait_for_records(directory: Path, count: int, timeout: float = 120.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        if len(list((directory / "records").glob("*/*.json"))) >= count:
            return
        time.sleep(0.01)
    raise AssertionError("the study made no progress")


def test_client_killed_and_restarted_equals_uninterrupted(tmp_path):
    study = Study("sim1", ("D",), runs=40, seed=9)
    reference = serial(study, tmp_path / "ref")
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "flexarm.cli", "batch", "--scenario", "sim1", "--path", "D",
           "--runs", "40", "--seed", "9", "--out", str(out), "--scheduler", "serial"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for_records(out, 5)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode != 0
    done = len(list((out / "records" / "0").glob("*.json")))
    assert 5 <= done < 40, "killed too late to test anything"
    assert not (out / "summary.csv").exists()
    for f in (out / "records" / "0").glob("*.json"):
        json.loads(f.read_text())  # every record present is complete (a kill leaves at most a .part)
    dead = proc.pid  # a kill mid-write leaves a .part named after the dead writer
    (out / "records" / "0" / f".39.json.{dead}-abc.part").write_text('{"run": 39, "tru')
    assert cli.main(cmd[3:]) == 0
    assert (out / "summary.csv").read_text() == reference
    assert not list(out.rglob("*.part"))


@pytest.fixture(scope="module")
def b30_reference(tmp_path_factory):
    return serial(Study("sim1", ("B",), runs=30, seed=3), tmp_path_factory.mktemp("b30") / "ref")


@pytest.mark.parametrize("scheduler, signum, status, word", [
    ("serial", signal.SIGTERM, 143, "terminated (SIGTERM)"),  # to the process, as a job manager would
    ("local", signal.SIGINT, 130, "interrupted"),  # Ctrl-C in a terminal: to the whole process group
])
def test_signal_stops_a_batch_cleanly_and_it_resumes(tmp_path, b30_reference, scheduler, signum, status, word):
    reference = b30_reference
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "flexarm.cli", "batch", "--scenario", "sim1", "--path", "B",
           "--runs", "30", "--seed", "3", "--out", str(out), "--scheduler", scheduler, "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    _wait_for_records(out, 2)
    os.killpg(proc.pid, signum) if signum == signal.SIGINT else proc.send_signal(signum)
    err = proc.communicate(timeout=60)[1]
    assert (proc.returncode, err.strip()) == (status, f"flexarm batch: {word}")
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):  # no worker process left behind
        os.killpg(proc.pid, 0)
    assert not list(out.rglob("*.part"))
    assert cli.main(cmd[3:]) == 0
    assert (out / "summary.csv").read_text() == reference


def test_worker_killed_study_completes(tmp_path):
    from distributed import Client, LocalCluster

    study = Study("sim1", ("B",), runs=24, seed=5)
    reference = serial(study, tmp_path / "ref")
    out = tmp_path / "s"
    with _forked_workers(), LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                         dashboard_address=None, host="127.0.0.1") as cluster:
        # the workers' pids from a client closed before the batch opens its own: two live
        # clients in one process are a known source of cross-loop errors in distributed
        # (dask/distributed#4357); this test failed once in CI with "bound to a different event loop"
        with Client(cluster) as client:
            pids = list(client.run(os.getpid).values())

        def kill_one():
            _wait_for_records(out, 5)
            os.kill(pids[0], signal.SIGKILL)

        killer = threading.Thread(target=kill_one)
        killer.start()
        summary = batch(study, out, scheduler=cluster.scheduler_address, progress=False)
        killer.join()
    assert summary.read_text() == reference


def _slow_pid(item: int) -> tuple[int, int]:
    time.sleep(0.02)
    return item, os.getpid()


def test_local_worker_killed_all_items_done_once():
    """A local worker process that dies is replaced; its chunks are computed again."""
    seen, killed = [], None
    for item, pid in map_runs(_slow_pid, range(60), scheduler="local", workers=2):
        seen.append(item)
        if killed is None and pid != os.getpid():
            killed = pid
            os.kill(pid, signal.SIGKILL)
    assert killed is not None and sorted(seen) == list(range(60))


def _die_on_a_worker(item: int) -> int:
    import multiprocessing

    if multiprocessing.parent_process() is not None:
        os._exit(3)
    return item


def test_local_workers_that_keep_dying_stop_with_an_error():
    with pytest.raises(ClusterError, match="local worker processes died 4 times"):
        list(map_runs(_die_on_a_worker, range(40), scheduler="local", workers=2))


def _dask_worker(address: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--no-nanny",
                             "--nthreads", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_cluster_without_workers_stops_with_an_error(tmp_path):
    """Issue 14.3: every worker gone, the batch must stop (not hang), keeping finished runs."""
    from distributed import LocalCluster

    study = Study("sim1", ("A",), runs=16, seed=1)
    out = tmp_path / "s"
    with LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        worker = _dask_worker(cluster.scheduler_address)
        try:
            def kill_worker():
                _wait_for_records(out, 3)
                worker.send_signal(signal.SIGKILL)

            killer = threading.Thread(target=kill_worker)
            killer.start()
            t0 = time.monotonic()
            with pytest.raises(ClusterError, match="no worker for 2 s"):
                batch(study, out, scheduler=cluster.scheduler_address, worker_timeout=2.0, progress=False)
            assert time.monotonic() - t0 < 90
            killer.join()
        finally:
            worker.kill()
            worker.wait()
    assert 3 <= len(list((out / "records" / "0").glob("*.json"))) < 16
    rows = read_summary(batch(study, out, scheduler="serial", progress=False))  # and it completes
    assert len(rows) == 16 and all(r["status"] == "ok" for r in rows)


def test_cli_cluster_without_workers_exit_1(tmp_path, capsys):
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        status = cli.main(["batch", "--scenario", "sim1", "--path", "A", "--runs", "3", "--out",
                           str(tmp_path / "s"), "--scheduler", cluster.scheduler_address,
                           "--worker-timeout", "1"])
    err = capsys.readouterr().err
    assert status == 1 and err.count("\n") == 1 and "no worker for 1 s" in err


def test_local_cluster_starts_no_dashboard(tmp_path, capfd):
    """Issue 14.9: no HTTP dashboard (nor a 'port 8787 in use' warning) for a local batch."""
    with socket.socket() as busy:
        try:
            busy.bind(("127.0.0.1", 8787))
            busy.listen()
        except OSError:
            pass  # already taken by someone else: just as good a test
        list(map_runs(abs, [-1, -2, -3, -4], scheduler="local", workers=2))
    err = capfd.readouterr().err
    assert "8787" not in err and "dashboard" not in err.lower()


def test_error_distribution():
    rows = [{"path": "A", "status": "ok", "tcp_err_max_mm": "2.0", "tcp_err_rms_mm": "1.0"},
            {"path": "A", "status": "ok", "tcp_err_max_mm": "1.0", "tcp_err_rms_mm": "0.5"},
            {"path": "B", "status": "failed", "tcp_err_max_mm": "", "tcp_err_rms_mm": ""}]
    d = error_distribution(rows)
    np.testing.assert_allclose(d["A"]["max_mm"], [1.0, 2.0])
    np.testing.assert_allclose(d["A"]["rms_mm"], [0.5, 1.0])
    assert d["A"]["failed"] == 0 and d["B"]["failed"] == 1 and d["B"]["max_mm"].size == 0


def test_cli_batch(tmp_path, capsys):
    out = tmp_path / "s"
    base = ["batch", "--scenario", "sim3", "--path", "A", "--out", str(out), "--scheduler", "serial"]
    assert cli.main([*base, "--runs", "2", "--plot", str(tmp_path / "d.png")]) == 0
    stdout = capsys.readouterr().out
    assert "2 runs of sim3" in stdout and "path A: tcp error max over runs" in stdout
    assert (tmp_path / "d.png").stat().st_size > 0
    assert len(read_summary(out / "summary.csv")) == 2
    assert cli.main([*base, "--runs", "3"]) == 0  # grown
    assert "3 runs of sim3" in capsys.readouterr().out
    assert cli.main([*base, "--runs", "3", "--seed", "1"]) == 2
    assert "different study" in capsys.readouterr().err
    assert cli.main(["plot", str(out), "--out", str(tmp_path / "e.png")]) == 0
    assert (tmp_path / "e.png").stat().st_size > 0
    assert cli.main(["batch", "--scenario", "sim3", "--path", "A", "--runs", "1", "--out", str(tmp_path / "x"),
                     "--model-error", "stiffness=0.2", "--scheduler", "serial"]) == 2
    assert "unknown parameter" in capsys.readouterr().err
    assert cli.main([*base, "--runs", "3", "--plot", str(tmp_path / "d.xyz")]) == 2  # refused first
    assert "d.xyz" in capsys.readouterr().err
    (out / "summary.csv").unlink()  # as an interrupted study leaves it
    assert cli.main(["plot", str(out), "--out", str(tmp_path / "f.png")]) == 2
    assert "not complete" in capsys.readouterr().err and not (tmp_path / "f.png").exists()


def _sys_path_head(i: int) -> tuple[int, str]:
    return os.getpid(), sys.path[0]


def test_local_cluster_workers_import_from_the_client_directory(tmp_path, monkeypatch):
    """Issue 13.7: a local cluster's workers find modules of the client's current directory."""
    monkeypatch.chdir(tmp_path)
    results = list(map_runs(_sys_path_head, range(6), scheduler="local", workers=2))
    on_workers = [head for pid, head in results if pid != os.getpid()]
    assert len(results) == 6 and on_workers and set(on_workers) == {str(tmp_path)}


ESTIMATOR_MODULE = "from flexarm.estimators import motor\n\n\ndef f(inp):\n    return motor(inp)\n"


def test_import_failure_on_a_worker_says_where_and_what_to_do(tmp_path, monkeypatch):
    """Issue 13.7: a module the client imports but a (remote) worker cannot."""
    from distributed import LocalCluster

    from flexarm.errors import EstimatorError
    from flexarm.estimators import score

    with _forked_workers(), LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                         dashboard_address=None) as cluster:  # started elsewhere: not in tmp_path
        (tmp_path / "flexarm_worker_probe.py").write_text(ESTIMATOR_MODULE)
        monkeypatch.chdir(tmp_path)
        pairs = {"scenarios": ["ideal"], "paths": ["A", "B"], "scheduler": cluster.scheduler_address}
        with pytest.raises(EstimatorError, match=r"cannot import module 'flexarm_worker_probe'.*"
                                                 r"on Dask worker tcp://.*install it on the workers.*upload_file"):
            score(["flexarm_worker_probe:f"], **pairs)
        monkeypatch.syspath_prepend(str(tmp_path))
        import flexarm_worker_probe

        with pytest.raises(EstimatorError, match=r"on Dask worker tcp://.*cannot load the function to run "
                                                 r"\(ModuleNotFoundError.*flexarm_worker_probe.*upload_file"):
            score([flexarm_worker_probe.f], **pairs)


def test_study_plot_draws_each_paths_empirical_cdf(serial_summary):
    from flexarm.plotting import study_plot

    rows = rows_of(serial_summary)
    fig = study_plot(rows)
    dist = error_distribution(rows)
    for ax, key in zip(fig.axes, ("max_mm", "rms_mm")):
        curves = [line for line in ax.get_lines() if line.get_drawstyle().startswith("steps")]
        assert len(curves) == 2
        for line, d in zip(curves, dist.values()):
            x, y = (np.asarray(v, float) for v in line.get_data())
            # the steps are at the runs' errors [mm], rising by 1/n to 1
            assert set(np.round(x[np.isfinite(x)], 12)) == set(np.round(d[key], 12))
            assert y.max() == 1.0 and set(np.round(np.diff(np.unique(y)), 12)) == {round(1 / 3, 12)}


@settings(max_examples=50, deadline=None)
@given(n=st.integers(0, 400), slots=st.integers(1, 16))
def test_chunks_cover_every_item_once_and_shrink(n, slots):
    from flexarm.schedulers import RUNS_PER_TASK, _chunks

    chunks = _chunks(list(range(n)), slots)
    assert [i for c in chunks for i in c] == list(range(n))
    sizes = [len(c) for c in chunks]
    assert all(1 <= k <= RUNS_PER_TASK for k in sizes) and sizes == sorted(sizes, reverse=True)
    if n >= 8 * slots * RUNS_PER_TASK:
        assert sizes[0] == RUNS_PER_TASK and sizes[-1] == 1  # large tasks first, single runs last


def _item_pid(item: int) -> tuple[int, int]:
    time.sleep(0.005)
    return item, os.getpid()


@settings(max_examples=3, deadline=None)
@given(n=st.integers(20, 80))
def test_local_pool_takes_items_from_both_ends(n):
    """The workers take chunks from the front, this process single items from the back (and
    the first item, before the workers start): each set is one contiguous block, every item done once."""
    done = list(map_runs(_item_pid, range(n), scheduler="local", workers=2))
    assert sorted(item for item, _ in done) == list(range(n))
    here = sorted(item for item, pid in done if pid == os.getpid())
    assert here[0] == 0 and len(here) > 1 and here[1:] == list(range(here[1], n))


def test_a_study_is_held_by_one_command_at_a_time(tmp_path, monkeypatch):
    """Issue 25.1: a second batch into a directory in use is refused, naming the holder, before
    it writes anything, whatever its settings; the holder's study is the undisturbed one."""
    import flexarm.batch as batch_module

    study = Study("sim2", ("A",), runs=3, seed=7)
    reference = serial(study, tmp_path / "ref")
    started, go_on = threading.Event(), threading.Event()
    run_one = batch_module.run_one

    def held_at_its_first_run(s, key):
        started.set()
        assert go_on.wait(60)
        return run_one(s, key)

    monkeypatch.setattr(batch_module, "run_one", held_at_its_first_run)
    out, result = tmp_path / "s", {}
    holder = threading.Thread(target=lambda: result.update(summary=batch(
        study, out, scheduler="serial", progress=False, command="flexarm batch --seed 7")))
    holder.start()
    try:
        assert started.wait(60)
        before = sorted(p.name for p in out.rglob("*"))
        for other in (Study("sim2", ("A",), runs=3, seed=8), study):  # another study, or the same
            with pytest.raises(StudyError) as refused:
                batch(other, out, scheduler="serial", progress=False)
            message = str(refused.value)
            assert f"{out} is in use by another command (pid {os.getpid()} on host {socket.gethostname()}: " \
                   "flexarm batch --seed 7)" in message and "\n" not in message
        assert sorted(p.name for p in out.rglob("*")) == before
    finally:
        go_on.set()
        holder.join()
    assert result["summary"].read_text() == reference
    assert json.loads((out / "study.json").read_text())["study"]["seed"] == 7
    assert (out / "study.lock").read_text() == ""  # released: nobody named
    monkeypatch.undo()
    assert serial(study, out) == reference  # and the study is free again


@pytest.mark.slow  # two interpreters started together; the lock itself: the test above
def test_two_batch_commands_racing_on_one_directory(tmp_path):
    """Issue 25.1 as reported: two commands started together into one directory, seeds 7 and 8:
    one completes its study, the other is refused with one line, no record of it is left."""
    cmds = [[sys.executable, "-m", "flexarm.cli", "batch", "--scenario", "sim2", "--path", "A,B", "--runs", "5",
             "--seed", str(seed), "--out", str(tmp_path / "mix"), "--scheduler", "serial"] for seed in (7, 8)]
    procs = [subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for c in cmds]
    errs = [p.communicate(timeout=120)[1] for p in procs]
    status = [p.returncode for p in procs]
    assert sorted(status) == [0, 2], errs
    winner = status.index(0)
    err = errs[1 - winner].strip()
    assert len(err.splitlines()) == 1 and ("is in use by another command" in err or "different study" in err), err
    reference = serial(Study("sim2", ("A", "B"), runs=5, seed=(7, 8)[winner]), tmp_path / "ref")
    assert (tmp_path / "mix" / "summary.csv").read_text() == reference


def test_an_edited_or_foreign_record_is_computed_again(tmp_path):
    """Issue 25.1: a record carries a checksum of its content and of the study: a hand-edited
    record, or one of another seed's study in its place, is recomputed with a warning."""
    study = Study("sim1", ("C",), runs=3, seed=2)
    out = tmp_path / "s"
    reference = serial(study, out)
    (out / "summary.csv").unlink()
    edited = out / "records" / "0" / "1.json"
    record = json.loads(edited.read_text())
    assert len(record["checksum"]) == 64
    record["tcp_err_max_mm"] *= 0.5  # a better result by hand
    edited.write_text(json.dumps(record))
    serial(Study("sim1", ("C",), runs=3, seed=3), tmp_path / "other")
    foreign = json.loads((tmp_path / "other" / "records" / "0" / "2.json").read_text())
    foreign["seed"] = study.seeds(2)[0]  # passes for this study's run but for its checksum
    (out / "records" / "0" / "2.json").write_text(json.dumps(foreign))
    with pytest.warns(FlexarmWarning) as caught:
        assert serial(study, out) == reference
    messages = sorted(str(w.message) for w in caught if issubclass(w.category, FlexarmWarning))
    assert len(messages) == 2 and all("checksum does not match" in m and "computed again" in m for m in messages)
    assert "1.json" in messages[0] and "2.json" in messages[1]


def _children(pid: int) -> list[int]:
    """The live (not zombie) processes whose parent is ``pid``."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers end with their parent on Linux")
def test_local_workers_end_with_a_killed_batch(tmp_path):
    """Issue 25.9: after kill -9 of `flexarm batch`, no forked worker stays behind (blocked on
    its queue for ever, holding the study), and the study is free again."""
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "flexarm.cli", "batch", "--scenario", "sim1", "--path", "D", "--runs", "400",
           "--seed", "9", "--out", str(out), "--scheduler", "local", "--workers", "3"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for_records(out, 20)
        workers = _children(proc.pid)
    finally:
        proc.kill()
        proc.wait()
    try:
        assert len(workers) == 2
        deadline = time.monotonic() + 5
        while any(map(_alive, workers)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(map(_alive, workers))
    finally:
        for pid in filter(_alive, workers):  # not to leave them behind when this test fails
            os.kill(pid, signal.SIGKILL)
    with pytest.raises(StudyError, match="different study"):  # not "in use": nobody holds it
        serial(Study("sim1", ("D",), runs=400, seed=10), out)


@pytest.mark.parametrize("address, hint", [("tls://127.0.0.1:1", "TLS certificates"),
                                           ("ucx://127.0.0.1:1", "distributed-ucxx")])
def test_a_scheduler_address_dask_cannot_connect_to_is_one_line(tmp_path, capsys, address, hint):
    """Issue 25.7: tls:// without certificates, ucx:// without its package: not a TypeError."""
    status = cli.main(["batch", "--scenario", "sim1", "--path", "A", "--runs", "1", "--out", str(tmp_path / "s"),
                       "--scheduler", address])
    err = capsys.readouterr().err
    assert status == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"flexarm batch: error: cannot connect to the Dask scheduler at '{address}': ") and hint in err
    assert not (tmp_path / "s").exists()


def test_a_scheduler_killed_mid_batch_is_one_line(tmp_path, capfd):
    """Issue 25.7: a lost scheduler: the ClusterError, and none of Dask's ERROR log with tracebacks
    (distributed.client has its own level and logs as the client closes)."""
    import logging

    import distributed  # noqa: F401 (its loggers configured)

    class Records(logging.Handler):
        def __init__(self) -> None:
            super().__init__()
            self.records: list[logging.LogRecord] = []

        def emit(self, record: logging.LogRecord) -> None:
            self.records.append(record)

    logged = Records()  # what reaches Dask's handlers (this process's stderr is not the test's)
    logging.getLogger("distributed").addHandler(logged)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    cluster = ("import time; from distributed import LocalCluster; "  # scheduler and a worker thread: one process
               f"c = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, host='127.0.0.1', "
               f"scheduler_port={port}, dashboard_address=None); time.sleep(600)")
    scheduler = subprocess.Popen([sys.executable, "-c", cluster], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out = tmp_path / "s"
    try:
        def kill_scheduler():
            _wait_for_records(out, 5)
            scheduler.kill()

        killer = threading.Thread(target=kill_scheduler)
        killer.start()
        capfd.readouterr()
        status = cli.main(["batch", "--scenario", "sim1", "--path", "D", "--runs", "300", "--out", str(out),
                           "--scheduler", address, "--worker-timeout", "30"])
        killer.join()
        err = capfd.readouterr().err
    finally:
        logging.getLogger("distributed").removeHandler(logged)
        scheduler.kill()
        scheduler.wait()
    assert status == 1 and err == f"flexarm batch: error: lost the connection to the Dask scheduler " \
                                  f"'{address}'; the finished runs are recorded: run the same command again\n"
    assert [r.getMessage() for r in logged.records if r.levelno >= logging.WARNING] == []


def test_a_scheduler_lost_before_the_work_is_sent_is_the_same_error():
    """A scheduler killed while the first run computes here (before the tasks are sent) said
    "ConnectionPool closing." (distributed's CommClosedError) instead of the lost scheduler."""
    from distributed.comm.core import CommClosedError

    from flexarm.schedulers import Runner

    class Gone:
        def nthreads(self):
            raise CommClosedError("ConnectionPool closing.")

    runner = Runner("tcp://127.0.0.1:1", None, 60.0)
    runner.client = Gone()
    with pytest.raises(ClusterError, match="lost the connection to the Dask scheduler 'tcp://127.0.0.1:1'"):
        list(runner.map(abs, [-1, -2, -3]))

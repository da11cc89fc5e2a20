"""Outputs and input sizes under faults (issue 25.9, 25.10): a signal between a temporary file's
creation and its rename, a CSV's metadata file that cannot be written, a symbolic link as the
output, path files and seed lists too large to hold."""

from __future__ import annotations

import os
import signal
import time

import pytest

from flexarm import cli, parameters, paths
from flexarm.batch import Study
from flexarm.errors import EstimatorError, InputFileError
from flexarm.estimators import MAX_SEEDS, parse_seeds
from flexarm.io import PART_SUFFIX, atomic_path, check_destination


def test_a_signal_right_after_the_temporary_file_is_created_leaves_none(tmp_path, monkeypatch):
    """Issue 25.10: test_signal_stops_a_batch_cleanly_and_it_resumes[serial SIGTERM] once left
    records/0/.3.json.*.part: SIGTERM (raised as an exception, as the command line has it)
    arriving just after the temporary file exists, before the writer could know its name."""
    real_open = os.open

    def open_then_signal(path, *args, **kwargs):
        fd = real_open(path, *args, **kwargs)
        if os.fspath(path).endswith(PART_SUFFIX):
            signal.raise_signal(signal.SIGTERM)
        return fd

    old = signal.signal(signal.SIGTERM, cli._terminate)
    try:
        monkeypatch.setattr(os, "open", open_then_signal)
        with pytest.raises(cli._Terminated):
            with atomic_path(tmp_path / "3.json") as tmp:
                tmp.write_text("{}")
    finally:
        monkeypatch.undo()
        signal.signal(signal.SIGTERM, old)
    assert list(tmp_path.iterdir()) == []


def test_a_csv_whose_metadata_file_cannot_be_written_is_refused_before_the_run(tmp_path, monkeypatch, capsys):
    """Issue 25.9: `--out x.csv` with a directory x.csv.json: refused before anything is computed."""
    (tmp_path / "x.csv.json").mkdir()
    with pytest.raises(InputFileError, match=r"x\.csv\.json: is a directory"):
        check_destination(tmp_path / "x.csv")

    def computed(*args, **kwargs):
        raise AssertionError("the run was computed")

    monkeypatch.setattr("flexarm.simulation.record", computed)
    status = cli.main(["run", "--scenario", "sim1", "--path", "A", "--out", str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert status == 2 and len(err.splitlines()) == 1 and "x.csv.json: is a directory" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv.json"]


@pytest.mark.parametrize("existing", [True, False])
def test_an_output_given_as_a_symbolic_link_writes_its_target(tmp_path, existing):
    """Issue 25.9: the link is kept, the file it points to written (also when it does not exist yet)."""
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "run.nc"
    if existing:
        target.write_text("previous")
    link = tmp_path / "run.nc"
    link.symlink_to(target)
    with atomic_path(link) as tmp:
        assert tmp.parent == target.parent  # beside the target: the rename stays on its file system
        tmp.write_text("new")
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new" and sorted(p.name for p in tmp_path.rglob("*")) == ["real", "run.nc", "run.nc"]


def test_a_path_file_larger_than_the_limit_is_refused(tmp_path, monkeypatch):
    """Issue 25.9: a path file's size is bounded before it is read whole."""
    path = tmp_path / "long.csv"
    path.write_text("t,x,z\n" + "".join(f"{i},1.5,0.6\n" for i in range(100)))
    monkeypatch.setattr(parameters, "MAX_INPUT_FILE_CHARS", path.stat().st_size - 1)
    with pytest.raises(InputFileError, match=rf"long\.csv: path file has more than {path.stat().st_size - 1} characters"):
        paths.csv_path(path)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_dev_zero_as_a_path_file_is_refused_at_once(tmp_path):
    """Issue 25.9: /dev/zero (through a .csv link) grew the memory without bound, in the path
    reader and in a study's sha256 of its path files."""
    zero = tmp_path / "zero.csv"
    zero.symlink_to("/dev/zero")
    t0 = time.monotonic()
    for make in (lambda: paths.csv_path(zero), lambda: Study("sim1", (str(zero),), runs=1)):
        with pytest.raises(InputFileError, match=f"zero.csv: path file has more than {parameters.MAX_INPUT_FILE_CHARS} characters"):
            make()
    assert time.monotonic() - t0 < 5


@pytest.mark.parametrize("option", ["--params", "--config"])
def test_dev_zero_as_a_toml_input_file_is_refused_at_once(tmp_path, capsys, option):
    """The sibling of the path file's: a parameter or scenario file of /dev/zero was read whole."""
    zero = tmp_path / "zero.toml"
    zero.symlink_to("/dev/zero")
    t0 = time.monotonic()
    argv = ["run", option, str(zero), "--out", str(tmp_path / "r.nc")]
    assert cli.main(argv + (["--scenario", "sim1", "--path", "A"] if option == "--params" else [])) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and f"more than {parameters.MAX_INPUT_FILE_CHARS} characters" in err
    assert time.monotonic() - t0 < 5


def test_too_many_seeds_are_refused_in_one_line(capsys):
    """Issue 25.9: `score --seeds 0-100000000000` said "out of memory"."""
    assert cli.main(["score", "--seeds", "0-100000000000"]) == 2
    err = capsys.readouterr().err
    assert err == f"flexarm score: error: seeds '0-100000000000': more than {MAX_SEEDS} seeds, the most of one score\n"
    with pytest.raises(EstimatorError, match=f"more than {MAX_SEEDS}"):
        parse_seeds(range(10**11))
    with pytest.raises(EstimatorError, match=f"more than {MAX_SEEDS}"):
        parse_seeds(f"0-{MAX_SEEDS - 1},{MAX_SEEDS}")
    assert parse_seeds(f"0-{MAX_SEEDS - 1}") == list(range(MAX_SEEDS))


def test_a_study_and_a_scheduler_echo_refused_values_abbreviated():
    """The siblings of issue 25.7's million masses in the study and the schedulers: a megabyte
    scenario name or scheduler address is refused on a short line."""
    from flexarm.errors import FlexarmError
    from flexarm.schedulers import Runner

    huge = "x" * 1_000_000
    for make in (lambda: Study(huge, ("A",), runs=1), lambda: Study("sim1", ("A",), runs=1, ts=[1.0] * 1_000_000),
                 lambda: Runner(huge, None, 60.0)):
        with pytest.raises(FlexarmError) as info:
            make()
        assert len(str(info.value)) < 400 and "..." in str(info.value), str(info.value)[:100]

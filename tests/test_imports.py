"""What importing flexarm and running a command load: only what they use.

Every command pays its imports before any work (a second ``flexarm run`` is mostly imports),
and a batch's start-up bounds how much its worker processes can gain. So ``import flexarm``
and ``flexarm run`` must not load the estimators, the learning code, the batch machinery,
scipy.optimize, Dask or matplotlib; every public name of ``flexarm.__all__`` stays reachable,
loaded on first use. Each check runs in a fresh interpreter: this one has imported everything.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import flexarm

#: Modules that neither ``import flexarm`` nor ``flexarm run`` may load.
HEAVY = ("scipy.optimize", "scipy.signal", "dask", "distributed", "matplotlib",
         "flexarm.estimators", "flexarm.learning", "flexarm.batch", "flexarm.schedulers")


def fresh(code: str, *argv: str) -> object:
    """What ``code`` prints last, as JSON, run in a fresh interpreter with ``argv``."""
    out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=300,
                         check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def heavy_loaded(code: str, *argv: str) -> list[str]:
    """The modules of :data:`HEAVY` in ``sys.modules`` after ``code``."""
    return fresh(f"{code}\nimport json, sys; print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))", *argv)


def test_import_flexarm_loads_nothing_heavy():
    assert heavy_loaded("import flexarm") == []


@pytest.mark.parametrize("argv", [
    ["run", "--scenario", "sim1", "--path", "A", "--out", "{tmp}/r.nc"],
    ["run", "--scenario", "sim2", "--path", "B", "--seed", "3", "--out", "{tmp}/r.mat"],
    ["run", "--scenario", "ideal", "--path", "A", "--out", "{tmp}/r.csv"],
    ["info"],
], ids=["run-nc", "run-mat", "run-csv", "info"])
def test_command_loads_nothing_heavy(tmp_path, argv):
    """The command's whole process: its parser, the run, the write, the summary printed."""
    argv = [a.format(tmp=tmp_path) for a in argv]
    code = "import sys; from flexarm.cli import main; assert main(sys.argv[1:]) == 0"
    assert heavy_loaded(code, *argv) == []
    if argv[0] == "run":
        assert (tmp_path / argv[-1].rsplit("/", 1)[1]).is_file()


def test_every_public_name_is_reachable_in_a_fresh_process():
    """Each name of __all__ resolves (lazy ones to the object of the module that holds it),
    is listed by dir(), comes with ``from flexarm import *``, and help(flexarm) shows them."""
    code = """
import json, pydoc, sys
import flexarm
names = {n: type(getattr(flexarm, n)).__name__ for n in flexarm.__all__}
import flexarm.batch, flexarm.estimators, flexarm.learning, flexarm.schedulers
same = [flexarm.score is flexarm.estimators.score, flexarm.ilc is flexarm.learning.ilc,
        flexarm.LearningLaw is flexarm.learning.LearningLaw, flexarm.batch is sys.modules["flexarm.batch"],
        flexarm.schedulers is sys.modules["flexarm.schedulers"]]
star = {}
exec("from flexarm import *", star)
text = pydoc.render_doc(flexarm, renderer=pydoc.plaintext)
print(json.dumps({"names": names, "same": same, "dir": sorted(set(flexarm.__all__) - set(dir(flexarm))),
                  "star": sorted(set(flexarm.__all__) - set(star)),
                  "help": [n for n in ("score(", "ilc(", "class LearningLaw", "simulate(") if n not in text]}))
"""
    got = fresh(code)
    assert set(got["names"]) == set(flexarm.__all__)
    kinds = {"batch": "module", "estimators": "module", "learning": "module", "schedulers": "module",
             "score": "function", "ilc": "function", "LearningLaw": "type", "linearize": "function"}
    assert {n: got["names"][n] for n in kinds} == kinds
    assert all(got["same"]) and got["dir"] == [] and got["star"] == [] and got["help"] == []


#: The output stack, which only a dataset needs (half a second to import).
DATASET_STACK = ("xarray", "pandas")


def test_import_flexarm_and_a_simulation_record_load_no_xarray():
    """``import flexarm``, a run up to its record (the compiled kernels run) and a batch's
    summary row need neither xarray nor pandas; the dataset is what imports them. Nothing
    imports numba (the kernels are C, compiled at install time)."""
    code = f"""
import json, sys
import flexarm
from flexarm.batch import Study, run_one
from flexarm.simulation import record
rec = record(flexarm.scenario("sim1", "A"))
row, _ = run_one(Study("sim2", ("A",), 2, seed=1), (0, 1))
before = [m for m in {DATASET_STACK!r} if m in sys.modules]
ds = flexarm.simulate(flexarm.scenario("sim1", "A"))
print(json.dumps({{"before": before, "status": row["status"], "after": [m for m in {DATASET_STACK!r} if m in sys.modules],
                  "accessor": ds.flexarm.summary() == flexarm.metrics.summary(rec), "numba": "numba" in sys.modules}}))
"""
    got = fresh(code)
    assert got == {"before": [], "status": "ok", "after": list(DATASET_STACK), "accessor": True, "numba": False}


@pytest.mark.parametrize("first", ["flexarm", "xarray"])
def test_accessor_registered_whenever_xarray_is_imported(first):
    """``ds.flexarm`` on a dataset xarray itself made, whichever of flexarm and xarray came
    first, also after a probe of xarray's spec that imports nothing; xarray keeps its own loader."""
    code = f"""
import importlib.util, json
if {first!r} == "flexarm":
    import flexarm
    probe = importlib.util.find_spec("xarray") is not None
import xarray as xr
import flexarm
ds = xr.Dataset({{"P": (("t", "axis"), [[0.0, 0.0]]), "P_ref": (("t", "axis"), [[3e-3, 4e-3]])}}, coords={{"t": [0.0]}})
print(json.dumps([float(ds.flexarm.tcp_error()[0]), type(xr.__spec__.loader).__name__]))
"""
    assert fresh(code) == [pytest.approx(5e-3), "SourceFileLoader"]


def test_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError, match="flexarm.*no attribute 'simulate_fast'"):
        flexarm.simulate_fast  # noqa: B018
    assert not hasattr(flexarm, "Study")  # a name of flexarm.batch, not of the package


def test_local_workers_import_nothing_the_client_did_not():
    """The local pool's workers are forked from the client after its first run: they find
    flexarm and the compiled kernels in memory (loaded before their first run)
    and import nothing of their own."""
    code = """
import json, os, sys
from flexarm import _kernel
from flexarm.batch import Study, run_one
from flexarm.schedulers import map_runs
study = Study("sim2", ("A",), 12, seed=1)
def probe(key):
    loaded = _kernel._native is not None  # checked and loaded by a kernel call
    run_one(study, key)
    return os.getpid(), loaded, sorted(sys.modules)
done = list(map_runs(probe, study.keys(), scheduler="local", workers=2))
theirs = [(loaded, mods) for pid, loaded, mods in done if pid != os.getpid()]
print(json.dumps({"kernels": all(loaded for loaded, _ in theirs),
                  "imported": sorted({m for _, mods in theirs for m in mods} - set(sys.modules))}))
"""
    got = fresh(code)
    assert got["kernels"] is True and got["imported"] == []

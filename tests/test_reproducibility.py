"""Reproducibility: bit-identical reruns, in one process and across processes; golden values."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import flexarm

sys.path.insert(0, str(Path(__file__).resolve().parent / "golden"))
import regenerate  # noqa: E402  (tests/golden/regenerate.py)

#: Golden values are compared to this relative tolerance, not bit for bit: a different CPU or
#: libm may change the last bits of sin/cos, which a closed loop carries on at round-off level.
GOLDEN_RTOL = 1e-9


def digest(ds) -> str:
    h = hashlib.sha256()
    for name in sorted(ds.data_vars):
        h.update(name.encode())
        h.update(np.ascontiguousarray(ds[name].values).tobytes())
    return h.hexdigest()


_DIGEST_SNIPPET = """
import hashlib, numpy as np, flexarm
ds = flexarm.simulate(flexarm.scenario("sim2", "C", seed=11))
h = hashlib.sha256()
for name in sorted(ds.data_vars):
    h.update(name.encode()); h.update(np.ascontiguousarray(ds[name].values).tobytes())
print(h.hexdigest())
"""


def test_same_seed_same_numbers_in_process():
    sc = flexarm.scenario("sim2", "C", seed=11)
    assert digest(flexarm.simulate(sc)) == digest(flexarm.simulate(sc))


def test_same_seed_same_numbers_across_processes():
    here = digest(flexarm.simulate(flexarm.scenario("sim2", "C", seed=11)))
    out = subprocess.run([sys.executable, "-c", _DIGEST_SNIPPET], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == here


def test_different_seed_different_noise():
    a = flexarm.simulate(flexarm.scenario("sim1", "A", seed=1))
    b = flexarm.simulate(flexarm.scenario("sim1", "A", seed=2))
    assert not np.array_equal(a["qm_meas"].values, b["qm_meas"].values)


def test_outputs_record_version_parameters_and_seed():
    ds = flexarm.simulate(flexarm.scenario("sim3", "A", seed=5))
    assert ds.attrs["seed"] == 5 and ds.attrs["flexarm_version"] == flexarm.__version__
    settings = json.loads(ds.attrs["settings"])
    assert settings["robot"]["k_low"] == list(flexarm.RobotParameters.nominal().k_low)
    assert settings["seed"] == 5


@pytest.mark.parametrize("key", [f"{s}/{p}/{seed}" for s, p, seed in regenerate.GOLDEN_RUNS])
def test_golden_values(key):
    """Guards against unnoticed changes of the numbers; see tests/golden/regenerate.py."""
    golden = json.loads(regenerate.VALUES.read_text())["runs"][key]
    sc, path, seed = key.split("/")
    now = regenerate.golden_samples(flexarm.simulate(flexarm.scenario(sc, path, seed=int(seed))))
    for name, values in golden.items():
        np.testing.assert_allclose(now[name], values, rtol=GOLDEN_RTOL, atol=1e-15, err_msg=name)

"""Regenerate the golden values of tests/test_reproducibility.py.

Run only when a change of the numbers is intended (and say why in the commit message):

    python tests/golden/regenerate.py

It rewrites tests/golden/values.json from the fixed runs defined in GOLDEN_RUNS.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import flexarm

HERE = Path(__file__).resolve().parent
VALUES = HERE / "values.json"
#: The fixed runs: (scenario, path, seed).
GOLDEN_RUNS = (("sim1", "A", 0), ("sim2", "D", 3), ("ideal", "B", 0))
#: Samples recorded per run (times in s).
GOLDEN_TIMES = (0.0, 0.5, 1.0, 1.7, 2.5)
SIGNALS = ("P", "qa", "qm_meas", "tau_m", "u_m", "acc_meas")


def golden_samples(ds) -> dict[str, list]:
    """The recorded values of a run at the golden times."""
    sel = ds.sel(t=list(GOLDEN_TIMES), method="nearest")
    return {name: np.asarray(sel[name].values).tolist() for name in SIGNALS}


def compute() -> dict[str, dict]:
    return {
        f"{sc}/{path}/{seed}": golden_samples(flexarm.simulate(flexarm.scenario(sc, path, seed=seed)))
        for sc, path, seed in GOLDEN_RUNS
    }


if __name__ == "__main__":
    VALUES.write_text(json.dumps({"flexarm_version": flexarm.__version__, "runs": compute()}, indent=1) + "\n")
    print(f"wrote {VALUES}")

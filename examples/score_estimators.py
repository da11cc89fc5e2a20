"""Score tool-position estimators: the built-ins and one of your own, on sim1 and sim3.

    python examples/score_estimators.py [OUTPUT_DIR]

An estimator is any function ``f(inp: EstimatorInput) -> Estimate``; ``inp`` holds only what
the controller knows (measured motor angles and accelerometer, commanded torques, the reference
and the feed-forward's model), never the true motion. From the command line the same is::

    flexarm score --estimators motor,motor-deflection,ekf,mymodule:my_estimator --out score.csv
"""

import sys
from pathlib import Path

import numpy as np

import flexarm
from flexarm.estimators import Estimate, EstimatorInput, format_table, write_csv
from flexarm.plotting import score_plot

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(".")
out.mkdir(parents=True, exist_ok=True)


def smoothed_motor_deflection(inp: EstimatorInput) -> Estimate:
    """Motor angles plus the feed-forward's deflection, averaged over 5 samples (a toy)."""
    eta = np.asarray(inp.model.eta)
    qa = inp.qm_meas / eta + inp.qa_ref - inp.qm_ref / eta
    kernel = np.ones(5) / 5
    qa = np.column_stack([np.convolve(np.pad(qa[:, j], 2, mode="edge"), kernel, "valid") for j in range(2)])
    return Estimate(P=flexarm.kinematics.forward(qa, inp.model), qa=qa)


rows = flexarm.score(estimators=("motor", "motor-deflection", "ekf", smoothed_motor_deflection),
                     scenarios=("sim1", "sim3"), paths=("A", "B"), seed=0)
print(format_table(rows))
print("wrote", write_csv(rows, out / "score.csv"))
score_plot(rows, out=out / "score.png")
print("wrote", out / "score.png")

"""Quickstart: simulate sim1 on path A, look at the tcp error, write the run in three formats.

    python examples/quickstart.py [OUTPUT_DIR]
"""

import sys
from pathlib import Path

import numpy as np

import flexarm
from flexarm.io import write_dataset
from flexarm.metrics import summary, tcp_error

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(".")
out.mkdir(parents=True, exist_ok=True)

sc = flexarm.scenario("sim1", "A", seed=0)
ds = flexarm.simulate(sc)
err = tcp_error(ds)
print(f"{ds.sizes['t']} samples; tcp error max {float(err.max()) * 1e3:.3f} mm at t = {float(err.idxmax()):.3f} s")
print({k: round(v, 6) for k, v in summary(ds).items()})

# The measured signals a real controller sees, beside the truth:
noise = (ds["qm_meas"] - ds["qm"]).std("t").values
print(f"motor-angle measurement error std: {noise} rad (noise 5e-5 plus resolver ripple)")
print(f"accelerometer mean error: {(ds['acc_meas'] - ds['acc']).mean('t').values} m/s^2")

# A variant: the same scenario with a downward tcp force between 1.0 and 1.5 s.
pushed = flexarm.simulate(sc.replace(tcp_force=flexarm.effects.TcpForce()))
print(f"with a 200 N tcp force: max tcp error {float(tcp_error(pushed).max()) * 1e3:.3f} mm")

for ext in ("nc", "mat", "csv"):
    print("wrote", write_dataset(ds, out / f"sim1_A.{ext}"))
assert np.isfinite(ds["P"].values).all()

"""The compiled kernel: nothing compiles at import; a second process loads it from the disk cache."""

from __future__ import annotations

import subprocess
import sys

_IMPORT_ONLY = """
import flexarm, flexarm.estimators
from flexarm import _kernel, estimators
from numba.core.registry import CPUDispatcher
dispatchers = [v for m in (_kernel, estimators) for v in vars(m).values() if isinstance(v, CPUDispatcher)]
assert len(dispatchers) >= 8, dispatchers
assert all(not d.signatures for d in dispatchers), [d.__name__ for d in dispatchers if d.signatures]
print("ok")
"""

_SECOND_RUN = """
import flexarm
from flexarm import _kernel
flexarm.simulate(flexarm.scenario("sim1", "A"))
for d in (_kernel.closed_loop, _kernel.deflection_ode):
    assert sum(d.stats.cache_misses.values()) == 0, (d.__name__, d.stats)
    assert sum(d.stats.cache_hits.values()) >= 1, (d.__name__, d.stats)
print("ok")
"""


def run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout


def test_import_compiles_nothing():
    assert run(_IMPORT_ONLY).strip() == "ok"


def test_second_process_loads_the_cache():
    import flexarm

    flexarm.simulate(flexarm.scenario("sim1", "A"))  # compiled (or loaded) and cached here
    assert run(_SECOND_RUN).strip() == "ok"

"""Round-off bounds for tests that compare two implementations of one formula.

The compiled kernels and the readable reference code do the same operations, but their
elementary functions come from different libraries: the kernels call the C library's ``sin``,
``cos``, ``atan2``, ``exp``, ``tanh``, ``sinh``, ``asinh``; the reference code calls NumPy's
ufuncs, which dispatch by CPU (on CPUs with AVX-512, Intel's SVML routines, within 4 ulp:
numpy/numpy#19478; elsewhere the C library's, within 1 ulp). So two implementations agree to
the bit on one machine type and differ in the last bits on another. A comparison between them
is a number of ulps (:data:`EPS`, relative) times the scale of what is compared, with the count
argued where it is used, never bit equality. Bit equality stays for the same code on the same
machine: seeds, schedulers, resume, file round trips.

``.ci/run`` runs the tests marked ``crosscheck`` (the comparisons of two implementations) a
second time with NumPy's CPU dispatch lowered and numba compiling for a generic CPU, so that a
bound too tight for some machine fails in CI rather than on a user's machine.
"""

from __future__ import annotations

import numpy as np

#: The unit round-off of float64 (one ulp of 1.0).
EPS = float(np.finfo(float).eps)

#: How many ulps two libraries' results of one elementary function may differ by: SVML's 4 ulp
#: plus the C library's 1 (each against the exact value).
LIBRARY_ULPS = 5


def assert_within(actual: np.ndarray, desired: np.ndarray, ulps: float, scale: float | np.ndarray | None = None,
                  err_msg: str = "") -> None:
    """``|actual - desired| <= ulps * EPS * scale`` elementwise (``scale``: the largest ``|desired|`` by default).

    Raises AssertionError naming the largest difference in ulps of the scale.
    """
    actual, desired = np.asarray(actual, dtype=float), np.asarray(desired, dtype=float)
    if scale is None:
        scale = float(np.abs(desired).max(initial=0.0))
    bound = ulps * EPS * np.asarray(scale, dtype=float)
    np.testing.assert_array_equal(np.isnan(actual), np.isnan(desired), err_msg=f"{err_msg}: NaN where the other is not")
    diff = np.abs(np.where(np.isnan(desired), 0.0, actual - desired))
    if not np.all(diff <= bound):
        worst = np.unravel_index(np.argmax(diff - bound), diff.shape) if diff.ndim else ()
        raise AssertionError(f"{err_msg}: differ by {float(diff[worst]):.3g} at {worst}, bound {ulps} ulp x "
                             f"{float(np.broadcast_to(np.asarray(scale, dtype=float), diff.shape)[worst]):.3g} "
                             f"= {float(np.broadcast_to(bound, diff.shape)[worst]):.3g}")

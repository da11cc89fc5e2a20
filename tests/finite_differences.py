"""Test helper: central finite-difference weights (Fornberg), shared by the physics tests."""

import numpy as np


def fd_weights(m: int, n: int) -> np.ndarray:
    """Central finite-difference weights on the nodes -n..n for derivatives 0..m (Fornberg)."""
    x = np.arange(-n, n + 1, dtype=float)
    c = np.zeros((m + 1, x.size))
    c[0, 0] = 1.0
    c1, c4 = 1.0, x[0]
    for i in range(1, x.size):
        mn, c2, c5, c4 = min(i, m), 1.0, c4, x[i]
        for j in range(i):
            c3 = x[i] - x[j]
            c2 *= c3
            if j == i - 1:
                for k in range(mn, 0, -1):
                    c[k, i] = c1 * (k * c[k - 1, i - 1] - c5 * c[k, i - 1]) / c2
                c[0, i] = -c1 * c5 * c[0, i - 1] / c2
            for k in range(mn, 0, -1):
                c[k, j] = (c4 * c[k, j] - k * c[k - 1, j]) / c3
            c[0, j] = c4 * c[0, j] / c3
        c1 = c2
    return c

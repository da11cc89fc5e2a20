"""Truncated Taylor series in time ("jets"): exact time derivatives through the model's formulas.

A :class:`Jet` holds the normalised Taylor coefficients ``c_k = f^(k)(t) / k!``, ``k = 0..K``,
of an array-valued function of time, in a trailing axis. It supports the few operations the
kinematics and dynamics formulas use (``+ - *``, division by a constant, ``np.sin``,
``np.cos``, indexing with ``[..., i]`` and ``np.stack``), so that :func:`flexarm.kinematics.forward`
and :func:`flexarm.dynamics.arm_torque` applied to jets return the time derivatives of their
results. This is how the path generator gets the 4 derivatives of the inverse kinematics and the
feed-forward the derivatives of the arm torque, exactly and without finite differences.
"""

from __future__ import annotations

import functools
import math
from math import factorial

import numpy as np
from numba import njit

from . import _compiled  # noqa: F401 (numba's cache place, before the decorators below)

__all__ = ["Jet"]


class Jet:
    """Taylor coefficients of an array function of time; coefficient axis last."""

    __slots__ = ("c",)
    __array_priority__ = 1000

    def __init__(self, c: np.ndarray) -> None:
        self.c = np.asarray(c, dtype=float)

    # -- construction and read-out ------------------------------------------------------------
    @classmethod
    def from_derivatives(cls, derivs: np.ndarray) -> Jet:
        """From ``derivs[k] = f^(k)`` (leading axis k) to a jet."""
        derivs = np.asarray(derivs, dtype=float)
        scale = np.array([1.0 / factorial(k) for k in range(derivs.shape[0])])
        return cls(np.moveaxis(derivs, 0, -1) * scale)

    def derivatives(self) -> np.ndarray:
        """``f^(k)`` for ``k = 0..K``, leading axis k (a new C-contiguous array).

        The products ``c_k k!``, compiled (the same products): one NumPy product per order over
        the strided slab ``c[..., k]`` took 35 us for a jet of 3301 x 2 samples, this 25 us.
        """
        order = self.order
        c = np.ascontiguousarray(self.c).reshape(-1, order + 1)
        return _derivatives(c, _factorials(order)).reshape((order + 1,) + self.shape)

    @property
    def order(self) -> int:
        return self.c.shape[-1] - 1

    def diff(self) -> Jet:
        """The time derivative (one order less)."""
        k = np.arange(1, self.order + 1, dtype=float)
        return Jet(self.c[..., 1:] * k)

    def truncate(self, order: int) -> Jet:
        return Jet(self.c[..., : order + 1])

    # -- algebra --------------------------------------------------------------------------------
    @staticmethod
    def _coef(x: object, order: int) -> np.ndarray:
        if isinstance(x, Jet):
            return x.c[..., : order + 1]
        c = np.zeros(np.shape(x) + (order + 1,))
        c[..., 0] = x
        return c

    def _order_with(self, other: object) -> int:
        return min(self.order, other.order) if isinstance(other, Jet) else self.order

    def __add__(self, other: object) -> Jet:
        n = self._order_with(other)
        return Jet(self._coef(self, n) + self._coef(other, n))

    __radd__ = __add__

    def __sub__(self, other: object) -> Jet:
        n = self._order_with(other)
        return Jet(self._coef(self, n) - self._coef(other, n))

    def __rsub__(self, other: object) -> Jet:
        n = self._order_with(other)
        return Jet(self._coef(other, n) - self._coef(self, n))

    def __neg__(self) -> Jet:
        return Jet(-self.c)

    def __mul__(self, other: object) -> Jet:
        if not isinstance(other, Jet):
            return Jet(self.c * np.asarray(other, dtype=float)[..., None])
        n = self._order_with(other)
        a, b = self._coef(self, n), self._coef(other, n)
        out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
        for k in range(n + 1):
            out[..., k] = np.einsum("...i,...i->...", a[..., : k + 1], b[..., k::-1])
        return Jet(out)

    __rmul__ = __mul__

    def __truediv__(self, other: object) -> Jet:
        if isinstance(other, Jet):
            raise TypeError("division by a Jet is not needed by the model and not supported")
        return Jet(self.c / np.asarray(other, dtype=float)[..., None])

    def sin_cos(self) -> tuple[Jet, Jet]:
        """``sin`` and ``cos`` of the jet, by the standard coupled recurrence (:func:`_sin_cos`)."""
        u = np.ascontiguousarray(self.c).reshape(-1, self.order + 1)
        s, c = _sin_cos(u)
        return Jet(s.reshape(self.c.shape)), Jet(c.reshape(self.c.shape))

    # -- numpy protocol ---------------------------------------------------------------------------
    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):  # noqa: ANN001
        if method != "__call__" or kwargs:
            return NotImplemented
        if ufunc is np.sin:
            return inputs[0].sin_cos()[0]
        if ufunc is np.cos:
            return inputs[0].sin_cos()[1]
        binary = {
            np.add: lambda a, b: a + b if isinstance(a, Jet) else b + a,
            np.subtract: lambda a, b: a - b if isinstance(a, Jet) else b.__rsub__(a),
            np.multiply: lambda a, b: a * b if isinstance(a, Jet) else b * a,
            np.true_divide: lambda a, b: a / b,
        }
        if ufunc in binary:
            return binary[ufunc](*inputs)
        if ufunc is np.negative:
            return -inputs[0]
        return NotImplemented

    def __array_function__(self, func, types, args, kwargs):  # noqa: ANN001
        if func is np.stack:
            arrays = args[0]
            axis = kwargs.get("axis", args[1] if len(args) > 1 else 0)
            n = min(a.order for a in arrays if isinstance(a, Jet))
            coefs = [self._coef(a, n) for a in arrays]
            return Jet(np.stack(coefs, axis=axis - 1 if axis < 0 else axis))
        return NotImplemented

    def __getitem__(self, index: object) -> Jet:
        if not isinstance(index, tuple):
            index = (index,)
        if Ellipsis not in index:
            index = index + (Ellipsis,)
        return Jet(self.c[index + (slice(None),)])

    @property
    def shape(self) -> tuple[int, ...]:
        return self.c.shape[:-1]

    @property
    def value(self) -> np.ndarray:
        return self.c[..., 0]


@functools.lru_cache(maxsize=None)
def _factorials(order: int) -> np.ndarray:
    """``k!`` for ``k = 0..order`` as floats (read-only: cached)."""
    f = np.array([float(factorial(k)) for k in range(order + 1)])
    f.flags.writeable = False
    return f


@njit(cache=True, nogil=True)
def _derivatives(c: np.ndarray, factorials: np.ndarray) -> np.ndarray:
    """``out[k, e] = c[e, k] * k!``: derivatives (m rows, order first) from Taylor coefficients (m, K + 1)."""
    m, n = c.shape
    out = np.empty((n, m))
    for e in range(m):
        for k in range(n):
            out[k, e] = c[e, k] * factorials[k]
    return out


@njit(cache=True, nogil=True)
def _sin_cos(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Taylor coefficients of ``sin u`` and ``cos u`` from those of ``u`` (m, K + 1), per row.

    ``s_0 = sin u_0``, ``c_0 = cos u_0`` and, for ``k >= 1``,
    ``s_k = (1/k) sum_{j=1..k} j u_j c_{k-j}``, ``c_k = -(1/k) sum_{j=1..k} j u_j s_{k-j}``
    (from ``s' = u' c``, ``c' = -u' s``); the sums in increasing ``j``.
    """
    s, c = np.empty_like(u), np.empty_like(u)
    for e in range(u.shape[0]):
        s[e, 0], c[e, 0] = math.sin(u[e, 0]), math.cos(u[e, 0])
        for k in range(1, u.shape[1]):
            sum_s = sum_c = 0.0
            for j in range(1, k + 1):
                ju = u[e, j] * float(j)
                sum_s += ju * c[e, k - j]
                sum_c += ju * s[e, k - j]
            s[e, k], c[e, k] = sum_s / k, -sum_c / k
    return s, c

"""Taylor jets (flexarm._jet): exact time derivatives through the model formulas.

References: exact polynomial algebra (numpy.polynomial), closed-form derivatives of sinusoids,
Taylor coefficients by the Cauchy integral (a discrete Fourier transform of the function on a
circle in the complex plane, exact to round-off for entire functions), and high-order central
differences of the package's ordinary (array) functions.
"""

from __future__ import annotations

from math import factorial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import Polynomial

from flexarm import dynamics, kinematics
from flexarm._jet import Jet
from flexarm.parameters import RobotParameters
from finite_differences import fd_weights

P0 = RobotParameters.nominal()
SETTINGS = settings(max_examples=50, deadline=None)
#: Polynomial coefficients; no subnormals, whose round-off floor ``eps * max|f|`` underflows to
#: zero, so that one unit of the last place (5e-324) would exceed it.
coef = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)


def poly_jet(polys, t0: float, order: int) -> Jet:
    """Jet of the vector function t -> (p(t) for p in polys) at t0 (exact Taylor coefficients)."""
    derivs = np.array([[p.deriv(k)(t0) if k else p(t0) for p in polys] for k in range(order + 1)])
    return Jet.from_derivatives(derivs)


def taylor_coefficients(f, t0: float, order: int, radius: float = 0.2, n: int = 128):
    """c_k = f^(k)(t0)/k! by the Cauchy integral over |z - t0| = radius (f takes complex t).

    Returns the coefficients and their round-off floor, ``eps * max|f| / radius^k`` (the
    aliasing error, ``~ c_{k+n} radius^n``, is far below it for these functions).
    """
    theta = 2.0 * np.pi * np.arange(n) / n
    z = radius * np.exp(1j * theta)
    values = np.array([f(t0 + zi) for zi in z])  # (n, ...)
    k = np.arange(order + 1)
    c = np.tensordot(np.exp(-1j * np.outer(k, theta)), values, axes=(1, 0)) / n
    shape = (-1,) + (1,) * (c.ndim - 1)
    c = c / (radius**k).reshape(shape)
    floor = 1e-14 * np.max(np.abs(values)) / (radius**k).reshape(shape) * np.ones(c.shape)
    return np.moveaxis(c.real, 0, -1), np.moveaxis(floor, 0, -1)


def assert_coefficients_close(got, exact_and_floor, factor: float = 10.0):
    exact, floor = exact_and_floor
    err = np.abs(got - exact)
    bound = factor * floor + 1e-12 * np.abs(exact)
    assert np.all(err <= bound), f"errors {err} exceed {bound}"


FD_N = 7
FD_W = fd_weights(4, FD_N)


def fd_derivatives(f, t0: float, h: float = 0.04) -> np.ndarray:
    """f, f', ..., f'''' at t0 by 15-point central differences; leading axis the order."""
    samples = np.stack([np.asarray(f(t0 + k * h)) for k in range(-FD_N, FD_N + 1)])
    return np.stack([np.tensordot(FD_W[k], samples, axes=(0, 0)) / h**k for k in range(5)])


def assert_derivatives_close(got, expected, rtol):
    """Compare order by order, each against the size of that order's derivatives and of the
    function (the round-off floor of the differences is proportional to it)."""
    for k, (g, e) in enumerate(zip(got, expected)):
        scale = 1.0 + np.max(np.abs(e)) + np.max(np.abs(expected[0]))
        np.testing.assert_allclose(g, e, rtol=0, atol=rtol * scale, err_msg=f"derivative {k}")


# -- construction and read-out ------------------------------------------------------------------


def test_from_derivatives_round_trip():
    d = np.random.default_rng(0).normal(size=(6, 3, 2))
    jet = Jet.from_derivatives(d)
    assert jet.order == 5 and jet.shape == (3, 2) and jet.c.shape == (3, 2, 6)
    np.testing.assert_allclose(jet.derivatives(), d, rtol=1e-15)
    np.testing.assert_array_equal(jet.value, d[0])
    np.testing.assert_allclose(jet.c[..., 3], d[3] / 6.0, rtol=1e-15)


def test_diff_and_truncate():
    p = Polynomial([0.3, -1.0, 0.5, 2.0, -0.7, 0.2])
    jet = poly_jet([p], 0.4, 5)
    d = jet.diff()
    assert d.order == 4
    expected = [p.deriv(k + 1)(0.4) for k in range(5)]
    np.testing.assert_allclose(d.derivatives()[:, 0], expected, rtol=1e-13)
    t = jet.truncate(2)
    assert t.order == 2
    np.testing.assert_array_equal(t.c, jet.c[..., :3])


# -- algebra against exact polynomials ----------------------------------------------------------

poly5 = st.lists(coef, min_size=6, max_size=6).map(Polynomial)


@SETTINGS
@given(poly5, poly5, st.floats(-1.0, 1.0), st.integers(1, 8))
def test_polynomial_algebra(p, q, t0, order):
    jp, jq = poly_jet([p], t0, order), poly_jet([q], t0, order)

    def exact(r):
        return poly_jet([r], t0, order).c

    tol = dict(rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose((jp * jq).c, exact(p * q), **tol)
    np.testing.assert_allclose((jp + jq).c, exact(p + q), **tol)
    np.testing.assert_allclose((jp - jq).c, exact(p - q), **tol)
    np.testing.assert_allclose((-jp).c, exact(-p), **tol)
    np.testing.assert_allclose((2.5 * jp).c, exact(2.5 * p), **tol)
    np.testing.assert_allclose((jp * 2.5).c, exact(2.5 * p), **tol)
    np.testing.assert_allclose((jp / 4.0).c, exact(p / 4.0), **tol)
    np.testing.assert_allclose((jp + 1.5).c, exact(p + 1.5), **tol)
    np.testing.assert_allclose((1.5 + jp).c, exact(p + 1.5), **tol)
    np.testing.assert_allclose((1.5 - jp).c, exact(1.5 - p), **tol)
    np.testing.assert_allclose((jp - 1.5).c, exact(p - 1.5), **tol)
    np.testing.assert_allclose((jp * jq * jp - jq).c, exact(p * q * p - q), **tol)


def test_mixed_orders_truncate_to_the_lower():
    p, q = Polynomial([1.0, 2.0, 3.0, 4.0]), Polynomial([0.5, -1.0, 0.25])
    a, b = poly_jet([p], 0.2, 6), poly_jet([q], 0.2, 3)
    for r in (a * b, b * a, a + b, a - b, b - a):
        assert r.order == 3
    np.testing.assert_allclose((a * b).c, poly_jet([p * q], 0.2, 3).c, rtol=1e-13)


def test_array_valued_jets_and_broadcasting():
    rng = np.random.default_rng(1)
    polys = [Polynomial(rng.normal(size=4)) for _ in range(3)]
    jet = poly_jet(polys, 0.1, 4)  # shape (3,)
    w = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose((jet * w).c, poly_jet([wi * p for wi, p in zip(w, polys)], 0.1, 4).c, rtol=1e-13)
    np.testing.assert_allclose((w * jet).c, (jet * w).c, rtol=0)
    np.testing.assert_allclose((w - jet).c, poly_jet([wi - p for wi, p in zip(w, polys)], 0.1, 4).c, rtol=1e-13)


def test_numpy_protocol():
    rng = np.random.default_rng(2)
    polys = [Polynomial(rng.normal(size=5)) for _ in range(2)]
    jet = poly_jet(polys, -0.3, 5)
    arr = np.array([0.7, -1.1])
    for result, expected in [
        (np.add(arr, jet), [a + p for a, p in zip(arr, polys)]),
        (np.subtract(arr, jet), [a - p for a, p in zip(arr, polys)]),
        (np.subtract(jet, arr), [p - a for a, p in zip(arr, polys)]),
        (np.multiply(arr, jet), [a * p for a, p in zip(arr, polys)]),
        (np.true_divide(jet, 2.0), [p / 2.0 for p in polys]),
        (np.negative(jet), [-p for p in polys]),
        (arr + jet, [a + p for a, p in zip(arr, polys)]),
        (arr * jet, [a * p for a, p in zip(arr, polys)]),
        (arr - jet, [a - p for a, p in zip(arr, polys)]),
    ]:
        assert isinstance(result, Jet)
        np.testing.assert_allclose(result.c, poly_jet(expected, -0.3, 5).c, rtol=1e-13, atol=1e-14)
    # indexing takes components, the coefficient axis stays last
    np.testing.assert_array_equal(jet[..., 1].c, poly_jet([polys[1]], -0.3, 5).c[0])
    np.testing.assert_array_equal(jet[0].c, poly_jet([polys[0]], -0.3, 5).c[0])
    # stacking
    s = np.stack((jet[..., 1], jet[..., 0]), axis=-1)
    np.testing.assert_array_equal(s.c, poly_jet([polys[1], polys[0]], -0.3, 5).c)
    s0 = np.stack((jet[..., 1], jet[..., 0]))
    np.testing.assert_array_equal(s0.c, s.c)
    mixed = np.stack((jet[..., 0], np.float64(3.0)), axis=-1)
    np.testing.assert_array_equal(mixed.c, poly_jet([polys[0], Polynomial([3.0])], -0.3, 5).c)
    big = Jet(np.zeros((4, 3, 2)))  # stacking along the middle of a batch
    assert np.stack((big, big), axis=1).shape == (4, 2, 3)
    assert np.stack((big, big), axis=-2).shape == (4, 2, 3)


def test_unsupported_operations_are_refused():
    jet = Jet(np.ones((2, 3)))
    with pytest.raises(TypeError):
        jet / jet
    with pytest.raises(TypeError):
        jet**3
    with pytest.raises(TypeError):
        np.exp(jet)


# -- sin and cos --------------------------------------------------------------------------------


@SETTINGS
@given(st.floats(-5.0, 5.0), st.floats(-np.pi, np.pi), st.floats(-2.0, 2.0), st.integers(0, 10))
def test_sin_cos_of_linear_function(w, phase, t0, order):
    jet = poly_jet([Polynomial([phase, w])], t0, order)
    u = w * t0 + phase
    k = np.arange(order + 1)
    sin_d = w**k * np.sin(u + k * np.pi / 2)
    cos_d = w**k * np.cos(u + k * np.pi / 2)
    scale = 1.0 + np.abs(w) ** k  # compare each order relative to w^k
    np.testing.assert_allclose(np.sin(jet).derivatives()[:, 0] / scale, sin_d / scale, rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.cos(jet).derivatives()[:, 0] / scale, cos_d / scale, rtol=0, atol=1e-13)
    s, c = jet.sin_cos()
    np.testing.assert_allclose((s * s + c * c).c, poly_jet([Polynomial([1.0])], t0, order).c, atol=1e-12 * scale.max())


@SETTINGS
@given(st.lists(coef, min_size=2, max_size=6).map(Polynomial), st.floats(-1.0, 1.0), st.integers(0, 8))
def test_sin_cos_of_polynomial_by_cauchy_integral(p, t0, order):
    jet = poly_jet([p], t0, order)
    assert_coefficients_close(np.sin(jet).c[0], taylor_coefficients(lambda t: np.sin(p(t)), t0, order))
    assert_coefficients_close(np.cos(jet).c[0], taylor_coefficients(lambda t: np.cos(p(t)), t0, order))


@SETTINGS
@given(
    st.lists(coef, min_size=2, max_size=5).map(Polynomial),
    st.lists(coef, min_size=2, max_size=5).map(Polynomial),
    st.floats(-1.0, 1.0),
)
def test_compositions_by_cauchy_integral(p, q, t0):
    order = 6
    jp, jq = poly_jet([p], t0, order), poly_jet([q], t0, order)

    def f(t):
        return np.sin(np.cos(p(t)) + 2.0 * q(t)) * p(t) - np.cos(q(t)) ** 2

    cq = np.cos(jq)
    got = np.sin(np.cos(jp) + 2.0 * jq) * jp - cq * cq
    assert_coefficients_close(got.c[0], taylor_coefficients(f, t0, order))


# -- model formulas on jets ---------------------------------------------------------------------


def angle_path(c):
    """qa(t): a degree-5 polynomial per joint from 12 coefficients in [-1, 1] (scaled)."""
    c = np.asarray(c).reshape(2, 6) * np.array([1.0, 1.0, 0.8, 0.6, 0.4, 0.3])
    return [Polynomial(ci) for ci in c]


paths = st.lists(coef, min_size=12, max_size=12).map(angle_path)


@SETTINGS
@given(paths, st.floats(-0.5, 0.5))
def test_forward_kinematics_on_jets(polys, t0):
    jet = poly_jet(polys, t0, 6)
    P = kinematics.forward(jet, P0)
    assert isinstance(P, Jet) and P.shape == (2,) and P.order == 6
    d = P.derivatives()  # (7, 2)

    def qa(t):
        return np.array([p(t) for p in polys])

    np.testing.assert_allclose(d[0], kinematics.forward(qa(t0), P0), rtol=1e-14, atol=1e-14)
    assert_derivatives_close(d[:5], fd_derivatives(lambda t: kinematics.forward(qa(t), P0), t0), rtol=1e-7)
    # velocity and acceleration as the kinematics module writes them
    qd = np.array([p.deriv()(t0) for p in polys])
    qdd = np.array([p.deriv(2)(t0) for p in polys])
    J = kinematics.jacobian(qa(t0), P0)
    np.testing.assert_allclose(d[1], J @ qd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d[2], J @ qdd + kinematics.jdot_qadot(qa(t0), qd, P0), rtol=1e-12, atol=1e-11)


def test_forward_kinematics_on_batched_jets():
    rng = np.random.default_rng(3)
    derivs = rng.normal(size=(5, 3, 4, 2))
    P = kinematics.forward(Jet.from_derivatives(derivs), P0)
    assert P.shape == (3, 4, 2)
    single = kinematics.forward(Jet.from_derivatives(derivs[:, 1, 2]), P0)
    np.testing.assert_allclose(P.c[1, 2], single.c, rtol=1e-14)


@SETTINGS
@given(paths, st.floats(-0.5, 0.5))
def test_arm_torque_on_jets(polys, t0):
    jet = poly_jet(polys, t0, 6)
    tau = dynamics.arm_torque(jet, jet.diff(), jet.diff().diff(), P0)
    assert isinstance(tau, Jet) and tau.shape == (2,) and tau.order == 4
    d = tau.derivatives()

    def torque(t):
        qa = np.array([p(t) for p in polys])
        qd = np.array([p.deriv()(t) for p in polys])
        qdd = np.array([p.deriv(2)(t) for p in polys])
        return dynamics.arm_torque(qa, qd, qdd, P0)

    np.testing.assert_allclose(d[0], torque(t0), rtol=1e-13, atol=1e-10)
    assert_derivatives_close(d, fd_derivatives(torque, t0), rtol=1e-7)


def test_arm_torque_on_jets_without_gravity_and_batched():
    p = P0.replace(g=0.0)
    rng = np.random.default_rng(4)
    derivs = rng.normal(size=(7, 5, 2))
    jet = Jet.from_derivatives(derivs)
    tau = dynamics.arm_torque(jet, jet.diff(), jet.diff().diff(), p)
    assert tau.shape == (5, 2) and tau.order == 4
    plain = dynamics.arm_torque(derivs[0], derivs[1], derivs[2], p)
    np.testing.assert_allclose(tau.value, plain, rtol=1e-13, atol=1e-10)
    # at rest without gravity the torque is zero, and so are all its derivatives if nothing moves
    still = Jet.from_derivatives(np.concatenate((derivs[:1], np.zeros((6, 5, 2)))))
    zero = dynamics.arm_torque(still, still.diff(), still.diff().diff(), p)
    np.testing.assert_allclose(zero.c, 0.0, atol=1e-12)


def test_derivative_scaling_convention():
    # c_k = f^(k) / k!: t^5 at 0 has c_5 = 1 and fifth derivative 5!
    jet = poly_jet([Polynomial([0, 0, 0, 0, 0, 1.0])], 0.0, 5)
    np.testing.assert_allclose(jet.c[0], [0, 0, 0, 0, 0, 1.0], atol=0)
    np.testing.assert_allclose(jet.derivatives()[:, 0], [0, 0, 0, 0, 0, factorial(5)], atol=0)

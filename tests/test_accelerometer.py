"""The accelerometer (docs/model.md section 4): specific force of a point on link 2, in the sensor frame.

The reference reading is built here from geometry alone: the sensor axes are the unit vectors
along link 2 and perpendicular to it, the measured point's acceleration comes from high-order
central differences of its position along a smooth trajectory, and gravity enters as specific
force (an accelerometer at rest reads +g upwards).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm import kinematics
from flexarm.accelerometer import Mounting, rotation, specific_force
from flexarm.errors import ParameterError
from flexarm.parameters import RobotParameters
from finite_differences import fd_weights

P0 = RobotParameters.nominal()
G = P0.g
SETTINGS = settings(max_examples=60, deadline=None)
angle = st.floats(-np.pi, np.pi, allow_nan=False)


def sensor_axes(qa):
    """Rows: x_s (along link 2) and z_s (x_s turned +90 deg, 'up' at qa = 0), in {b}."""
    phi = qa[..., 0] + qa[..., 1]
    x_s = np.stack((np.cos(phi), -np.sin(phi)), -1)  # link 2 direction, docs/model.md section 1
    z_s = np.stack((np.sin(phi), np.cos(phi)), -1)
    return np.stack((x_s, z_s), -2)


W2 = fd_weights(2, 5)[2]  # 11-point second derivative


def second_derivative(f, t0: float, h: float = 2e-3) -> np.ndarray:
    samples = np.stack([f(t0 + k * h) for k in range(-5, 6)])
    return np.tensordot(W2, samples, axes=(0, 0)) / h**2


class Sinusoids:
    """qa(t) = c + a sin(w t + p), with exact rates and accelerations."""

    def __init__(self, c, a, w, p):
        self.c, self.a, self.w, self.p = (np.asarray(v, float) for v in (c, a, w, p))

    def __call__(self, t):
        return self.c + self.a * np.sin(self.w * t + self.p)

    def rate(self, t):
        return self.a * self.w * np.cos(self.w * t + self.p)

    def accel(self, t):
        return -self.a * self.w**2 * np.sin(self.w * t + self.p)


trajectories = st.builds(
    Sinusoids,
    st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5)),
    st.tuples(st.floats(0.0, 0.8), st.floats(0.0, 0.8)),
    st.tuples(st.floats(0.5, 12.0), st.floats(0.5, 12.0)),
    st.tuples(angle, angle),
)


def test_rotation_matrix_sense():
    np.testing.assert_allclose(rotation(0.0), np.eye(2), atol=0)
    # a positive phi turns link 2 downwards (clockwise with x right, z up); {s} turns with it
    R = rotation(np.pi / 2)
    np.testing.assert_allclose(R @ np.array([0.0, -1.0]), [1.0, 0.0], atol=1e-15)
    assert rotation(np.zeros((3, 4))).shape == (3, 4, 2, 2)


@SETTINGS
@given(angle, angle)
def test_rotation_projects_on_sensor_axes(a1, a2):
    qa = np.array([a1, a2])
    np.testing.assert_allclose(rotation(qa.sum()), sensor_axes(qa), atol=1e-15)


def test_reads_plus_g_at_rest_at_zero():
    acc = specific_force([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], P0)
    np.testing.assert_allclose(acc, [0.0, G], rtol=0, atol=1e-15)


@SETTINGS
@given(angle, angle)
def test_at_rest_reads_gravity_in_sensor_frame(a1, a2):
    qa = np.array([a1, a2])
    acc = specific_force(qa, np.zeros(2), np.zeros(2), P0)
    np.testing.assert_allclose(acc, sensor_axes(qa) @ np.array([0.0, G]), rtol=0, atol=1e-14)
    assert np.hypot(*acc) == pytest.approx(G, rel=1e-14)


def test_at_rest_link_2_vertical_down():
    # phi = pi/2: link 2 points straight down, so x_s points down and reads -g
    acc = specific_force([0.4, np.pi / 2 - 0.4], [0.0, 0.0], [0.0, 0.0], P0)
    np.testing.assert_allclose(acc, [-G, 0.0], atol=1e-14)


def test_no_gravity():
    acc = specific_force([0.7, -0.3], [0.0, 0.0], [0.0, 0.0], P0.replace(g=0.0))
    np.testing.assert_array_equal(acc, 0.0)


@SETTINGS
@given(trajectories, st.floats(0.0, 2.0))
def test_moving_reading_is_specific_force_of_tcp(traj, t0):
    qa, qd, qdd = traj(t0), traj.rate(t0), traj.accel(t0)
    Pdd = second_derivative(lambda t: kinematics.forward(traj(t), P0), t0)
    expected = sensor_axes(qa) @ (Pdd + np.array([0.0, G]))
    acc = specific_force(qa, qd, qdd, P0)
    scale = G + np.max(np.abs(Pdd))
    np.testing.assert_allclose(acc, expected, rtol=0, atol=1e-8 * scale)
    # the nominal mounting is the same as no mounting
    np.testing.assert_allclose(specific_force(qa, qd, qdd, P0, Mounting()), acc, rtol=0, atol=1e-14 * scale)


@SETTINGS
@given(
    trajectories,
    st.floats(0.0, 2.0),
    st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)),
)
def test_offset_mounting_reads_the_offset_point(traj, t0, r):
    r = np.array(r)

    def sensor_point(t):
        q = traj(t)
        return kinematics.forward(q, P0) + sensor_axes(q).T @ r  # P + R^T r

    qa, qd, qdd = traj(t0), traj.rate(t0), traj.accel(t0)
    Sdd = second_derivative(sensor_point, t0)
    expected = sensor_axes(qa) @ (Sdd + np.array([0.0, G]))
    acc = specific_force(qa, qd, qdd, P0, Mounting(r=tuple(r)))
    scale = G + np.max(np.abs(Sdd))
    np.testing.assert_allclose(acc, expected, rtol=0, atol=1e-8 * scale)


def test_offset_along_link_adds_centripetal_term():
    # spinning steadily about joint 2 only (qa1 fixed), a sensor r further out along link 2 feels
    # an extra centripetal acceleration w^2 r towards the elbow: -w^2 r along x_s
    w, rx = 3.0, 0.02
    qa, qd, qdd = np.array([0.2, 0.5]), np.array([0.0, w]), np.zeros(2)
    base = specific_force(qa, qd, qdd, P0)
    off = specific_force(qa, qd, qdd, P0, Mounting(r=(rx, 0.0)))
    np.testing.assert_allclose(off - base, [-(w**2) * rx, 0.0], atol=1e-13)


@SETTINGS
@given(
    trajectories,
    st.floats(0.0, 2.0),
    st.floats(-0.2, 0.2),
    st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)),
)
def test_dphi_rotates_the_reading(traj, t0, dphi, r):
    qa, qd, qdd = traj(t0), traj.rate(t0), traj.accel(t0)
    aligned = specific_force(qa, qd, qdd, P0, Mounting(r=r))
    turned = specific_force(qa, qd, qdd, P0, Mounting(r=r, dphi=dphi))
    # the sensor axes turned by dphi in the sense of phi: axes of the pose with phi + dphi
    axes_turned = sensor_axes(qa + np.array([dphi, 0.0]))
    specific = np.linalg.solve(sensor_axes(qa), aligned)  # back to {b}
    np.testing.assert_allclose(turned, axes_turned @ specific, rtol=0, atol=1e-12 * (1 + np.abs(aligned).max()))
    assert np.hypot(*turned) == pytest.approx(np.hypot(*aligned), rel=1e-12)


def test_dphi_at_rest():
    dphi = np.deg2rad(2.0)
    acc = specific_force([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], P0, Mounting(dphi=dphi))
    np.testing.assert_allclose(acc, [-G * np.sin(dphi), G * np.cos(dphi)], atol=1e-14)


def test_batch_shapes():
    rng = np.random.default_rng(1)
    qa, qd, qdd = rng.uniform(-1, 1, (3, 3, 4, 2))
    m = Mounting(r=(0.004, -0.005), dphi=0.03)
    acc = specific_force(qa, qd, qdd, P0, m)
    assert acc.shape == (3, 4, 2)
    for i in range(3):
        for k in range(4):
            np.testing.assert_allclose(acc[i, k], specific_force(qa[i, k], qd[i, k], qdd[i, k], P0, m), rtol=1e-14)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"r": (np.nan, 0.0)},
        {"r": (0.0, np.inf)},
        {"dphi": np.nan},
        {"r": (1.0, 2.0, 3.0)},
        {"r": (1.0,)},
        {"r": 5.0},
        {"r": ("a", "b")},
    ],
)
def test_mounting_validation(kwargs):
    with pytest.raises(ParameterError, match="Mounting"):
        Mounting(**kwargs)


def test_mounting_coerces():
    m = Mounting(r=[1, 2], dphi=1)
    assert m.r == (1.0, 2.0) and m.dphi == 1.0


def test_mounting_given_as_pair_or_dict():
    qa, qd, qdd = np.array([0.1, 0.2]), np.array([0.3, -0.2]), np.array([1.0, 2.0])
    m = Mounting(r=(0.004, -0.005), dphi=0.03)
    expected = specific_force(qa, qd, qdd, P0, m)
    np.testing.assert_array_equal(specific_force(qa, qd, qdd, P0, ((0.004, -0.005), 0.03)), expected)
    np.testing.assert_array_equal(specific_force(qa, qd, qdd, P0, {"r": (0.004, -0.005), "dphi": 0.03}), expected)
    for bad in (5, {"rx": 1.0}, (1.0, 2.0, 3.0)):
        with pytest.raises(ParameterError, match="mounting"):
            specific_force(qa, qd, qdd, P0, bad)


# -- the compiled record (the dataset's) against the readable functions ---------------------------------


def _libm_trig(x: np.ndarray) -> bool:
    """Whether NumPy's sine and cosine of x are the C library's, which the compiled code calls."""
    import math

    return all(np.sin(v) == math.sin(v) and np.cos(v) == math.cos(v) for v in x.ravel())


@pytest.mark.crosscheck
@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    r=st.sampled_from([(0.0, 0.0), (0.004, -0.005), (-0.02, 0.0), (0.0, 0.01)]),
    dphi=st.sampled_from([0.0, 0.0349, -0.2]),
)
def test_sensor_record_equals_the_reference(seed, r, dphi):
    """_kernel.sensor_record (what simulate records) against kinematics.forward and specific_force: the
    same operations in the same order, so equal to the bit where the trigonometric functions agree."""
    from flexarm import _kernel

    rng = np.random.default_rng(seed)
    n = 50
    qa = rng.uniform(-np.pi, np.pi, (n, 2))
    qa_dot, qa_ddot = rng.normal(0.0, 3.0, (n, 2)), rng.normal(0.0, 50.0, (n, 2))
    mounting = Mounting(r, dphi)
    P, acc, acc_mount = _kernel.sensor_record(qa, qa_dot, qa_ddot, _kernel.pack_robot(P0),
                                              _kernel.pack_sensor(mounting, G))
    expected = (kinematics.forward(qa, P0), specific_force(qa, qa_dot, qa_ddot, P0),
                specific_force(qa, qa_dot, qa_ddot, P0, mounting))
    phi = qa[:, 0] + qa[:, 1]
    exact = _libm_trig(np.concatenate((qa[:, 0], phi, phi + dphi)))
    for got, want in zip((P, acc, acc_mount), expected):
        if exact:
            np.testing.assert_array_equal(got, want)
        else:
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-12)

"""Reference paths (docs/model.md section 6): the predefined paths A-D, the constructors, CSV paths.

The checks are geometric (start and end points, direction, straightness, the points a path
must pass through), kinematic (the tcp derivatives follow from the arm-angle derivatives through
the forward kinematics and its Jacobian) and numerical (each derivative is the finite
difference of the one below it, sampled finely away from the segment joints).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm import _kernel, kinematics, paths
from flexarm.errors import InputFileError, PathError
from flexarm.parameters import RobotParameters
from flexarm.paths import PathLimits, cartesian_path, csv_path, get_path, joint_path, predefined
from roundoff import LIBRARY_ULPS, assert_within

P0 = RobotParameters.nominal()
TS = 1e-3
FINE = 1e-4  # sample period of the finite-difference checks

#: docs/model.md section 6: start point, total duration (0.2 s + motion + 0.5 s), peak tcp speed.
PATHS = {
    "A": ((1.25, 0.70), 3.3, 1.2),
    "B": ((1.20, 0.85), 3.2, 0.9),
    "C": ((1.22, 0.65), 2.9, 1.5),
    "D": ((1.21, 0.85), 2.7, 1.6),
}
#: Corner points of the polygonal paths with the times the tcp is there (at rest).
CORNERS = {
    "A": ([(1.25, 0.70), (1.25, 1.00), (1.45, 1.00), (1.45, 0.70), (1.25, 0.70)], [0.6, 0.7, 0.6, 0.7]),
    "C": ([(1.22, 0.65), (1.35, 1.05), (1.48, 0.65), (1.22, 0.65)], [0.7, 0.7, 0.8]),
}


@pytest.fixture(scope="module")
def samples() -> dict[str, paths.PathSample]:
    return {name: predefined(name).sample(P0, TS) for name in PATHS}


@pytest.fixture(scope="module")
def fine_samples() -> dict[str, paths.PathSample]:
    return {name: predefined(name).sample(P0, FINE) for name in PATHS}


def speed(sample: paths.PathSample) -> np.ndarray:
    return np.hypot(sample.P[1, :, 0], sample.P[1, :, 1])


def signed_area(P: np.ndarray) -> float:
    """Shoelace area of the closed polygon through the points (positive counter-clockwise)."""
    x, z = P[:, 0], P[:, 1]
    return 0.5 * float(np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z))


def joint_times(path: paths.Path) -> np.ndarray:
    """Start and end times of the path's segments."""
    return np.concatenate(([0.0], np.cumsum([seg.duration for seg in path.segments])))


def away_from(t: np.ndarray, times: np.ndarray, margin: float) -> np.ndarray:
    return np.all(np.abs(t[:, None] - times[None, :]) > margin, axis=1)


def assert_fd_consistent(t: np.ndarray, d: np.ndarray, mask: np.ndarray, rtol: float = 2e-5) -> None:
    """d[k + 1] equals the central difference of d[k] (interior samples where mask)."""
    h = t[1] - t[0]
    m = mask[1:-1]
    for k in range(d.shape[0] - 1):
        fd = (d[k][2:] - d[k][:-2]) / (2 * h)
        scale = np.abs(d[k + 1]).max()
        err = np.abs(fd - d[k + 1][1:-1])[m].max()
        assert err <= rtol * scale, f"derivative {k + 1}: error {err:.3g}, scale {scale:.3g}"


def assert_kinematics_consistent(sample: paths.PathSample, atol: float = 1e-12) -> None:
    """P = fk(qa), P' = J qa', P'' = J qa'' + J' qa' at every sample."""
    qa, P = sample.qa, sample.P
    np.testing.assert_allclose(kinematics.forward(qa[0], P0), P[0], rtol=0, atol=atol)
    J = kinematics.jacobian(qa[0], P0)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", J, qa[1]), P[1], rtol=0, atol=atol * 10)
    acc = np.einsum("nij,nj->ni", J, qa[2]) + kinematics.jdot_qadot(qa[0], qa[1], P0)
    np.testing.assert_allclose(acc, P[2], rtol=0, atol=atol * 100)


# -- predefined paths A-D ------------------------------------------------------------------------


@pytest.mark.parametrize("name", PATHS)
def test_predefined_start_end_duration(name, samples):
    start, duration, _ = PATHS[name]
    path, s = predefined(name), samples[name]
    assert path.name == name
    assert path.space == "tcp" and path.elbow == "up"
    assert path.duration == pytest.approx(duration, abs=1e-12)
    assert s.t.size == round(duration / TS) + 1
    np.testing.assert_allclose(s.t, np.arange(s.t.size) * TS, rtol=0, atol=1e-15)
    np.testing.assert_allclose(s.P[0, 0], start, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.P[0, -1], start, rtol=0, atol=1e-12)  # closed curves
    assert s.qa.shape == s.P.shape == (5, s.t.size, 2)


@pytest.mark.parametrize("name", PATHS)
def test_predefined_holds(name, samples):
    """Held still 0.2 s before and 0.5 s after the motion, moving in between."""
    s = samples[name]
    before, after = s.t <= 0.2 + 1e-9, s.t >= s.t[-1] - 0.5 - 1e-9
    for m in (before, after):
        np.testing.assert_allclose(s.P[0, m], s.P[0, 0][None].repeat(m.sum(), 0), rtol=0, atol=1e-12)
        assert np.abs(s.P[1:, m]).max() < 1e-9
        assert np.abs(s.qa[1:, m]).max() < 1e-9
    moving = ~before & ~after
    assert speed(s)[moving].min() >= 0.0
    assert speed(s)[(s.t > 0.25) & (s.t < s.t[-1] - 0.55)].max() > 0.1


@pytest.mark.parametrize("name", PATHS)
def test_predefined_peak_speed(name, samples):
    assert speed(samples[name]).max() == pytest.approx(PATHS[name][2], abs=0.05)


@pytest.mark.parametrize("name", PATHS)
def test_predefined_clockwise(name, samples):
    """Clockwise with x to the right and z up: negative signed area."""
    area = signed_area(samples[name].P[0])
    assert area < -0.01


def test_predefined_shapes(samples):
    # A and C pass through their corners at rest, at the ends of their sides.
    for name, (corners, durations) in CORNERS.items():
        s = samples[name]
        times = 0.2 + np.concatenate(([0.0], np.cumsum(durations)))
        for p, t in zip(corners, times):
            k = round(t / TS)
            np.testing.assert_allclose(s.P[0, k], p, rtol=0, atol=1e-12)
            assert np.abs(s.P[1:, k]).max() < 1e-9
        # between corners the tcp moves on the straight side
        for a, b, t0, t1 in zip(corners[:-1], corners[1:], times[:-1], times[1:]):
            m = (s.t >= t0) & (s.t <= t1)
            d = np.subtract(b, a)
            rel = s.P[0, m] - a
            cross = rel[:, 0] * d[1] - rel[:, 1] * d[0]
            assert np.abs(cross).max() < 1e-12
    # B is a circle of radius 0.15 about (1.35, 0.85)
    r = np.hypot(*(samples["B"].P[0] - (1.35, 0.85)).T)
    np.testing.assert_allclose(r, 0.15, rtol=0, atol=1e-12)
    # D stays within its box c +- s
    P = samples["D"].P[0]
    assert np.all(np.abs(P[:, 0] - 1.35) <= 0.14 + 1e-12)
    assert np.all(np.abs(P[:, 1] - 0.85) <= 0.22 + 1e-12)


@pytest.mark.parametrize("name", PATHS)
def test_predefined_derivatives_finite_differences(name, fine_samples):
    """qa_ref derivative k+1 is the finite difference of derivative k (and the same for P)."""
    s = fine_samples[name]
    mask = away_from(s.t, joint_times(predefined(name)), 3 * FINE)
    assert_fd_consistent(s.t, s.qa, mask)
    assert_fd_consistent(s.t, s.P, mask)


@pytest.mark.parametrize("name", PATHS)
def test_predefined_kinematics_consistent(name, samples):
    assert_kinematics_consistent(samples[name])


@pytest.mark.parametrize("name", PATHS)
def test_derivatives_vanish_at_ends(name, samples):
    s = samples[name]
    for k in range(1, 5):
        for arr in (s.qa, s.P):
            assert np.abs(arr[k, 0]).max() < 1e-9
            assert np.abs(arr[k, -1]).max() < 1e-9


def test_time_law():
    tau = np.linspace(0.0, 1.0, 1001)
    s = paths.time_law(tau, 2.0)
    assert s.shape == (5, tau.size)
    assert s[0, 0] == 0.0 and s[0, -1] == pytest.approx(1.0, abs=1e-14)
    assert np.all(np.diff(s[0]) >= 0)
    np.testing.assert_allclose(s[1:, [0, -1]], 0.0, atol=1e-12)
    # the time derivatives of a segment of duration 2 s: d/dt = (1/2) d/dtau
    fd = np.gradient(s[0], tau * 2.0)
    np.testing.assert_allclose(fd[1:-1], s[1, 1:-1], atol=1e-5)


def test_unknown_predefined():
    with pytest.raises(PathError, match="unknown path 'E'"):
        predefined("E")


# -- constructors ---------------------------------------------------------------------------------


def test_joint_path():
    pts = [(-0.2, 0.3), (0.1, 0.2), (0.0, 0.5)]
    durs = [0.5, 0.4]
    p = joint_path(pts, durs, hold=(0.1, 0.2), name="j")
    assert p.name == "j" and p.space == "joint"
    assert p.duration == pytest.approx(0.1 + 0.9 + 0.2)
    s = p.sample(P0, TS)
    for q, t in zip(pts, [0.1, 0.6, 1.0]):
        k = round(t / TS)
        np.testing.assert_allclose(s.qa[0, k], q, rtol=0, atol=1e-14)
        assert np.abs(s.qa[1:, k]).max() < 1e-9  # rest-to-rest per segment
    np.testing.assert_allclose(s.qa[0, -1], pts[-1], atol=1e-14)
    # straight lines in joint space
    for a, b, t0, t1 in ((pts[0], pts[1], 0.1, 0.6), (pts[1], pts[2], 0.6, 1.0)):
        m = (s.t >= t0) & (s.t <= t1)
        d = np.subtract(b, a)
        rel = s.qa[0, m] - a
        assert np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]).max() < 1e-14
    assert_kinematics_consistent(s)
    fine = p.sample(P0, FINE)
    assert_fd_consistent(fine.t, fine.qa, away_from(fine.t, joint_times(p), 3 * FINE))
    assert_fd_consistent(fine.t, fine.P, away_from(fine.t, joint_times(p), 3 * FINE))


def test_cartesian_path():
    pts = [(1.30, 0.80), (1.40, 0.95), (1.20, 0.90)]
    p = cartesian_path(pts, [0.5, 0.6], hold=(0.0, 0.1), name="c")
    assert p.name == "c" and p.space == "tcp" and p.elbow == "up"
    assert p.duration == pytest.approx(1.2)
    s = p.sample(P0, TS)
    for q, t in zip(pts, [0.0, 0.5, 1.1]):
        k = round(t / TS)
        np.testing.assert_allclose(s.P[0, k], q, rtol=0, atol=1e-12)
        assert np.abs(s.P[1:, k]).max() < 1e-9
        assert np.abs(s.qa[1:, k]).max() < 1e-9
    np.testing.assert_allclose(kinematics.forward(s.qa[0], P0), s.P[0], atol=1e-12)
    assert_kinematics_consistent(s)
    fine = p.sample(P0, FINE)
    mask = away_from(fine.t, joint_times(p), 3 * FINE)
    assert_fd_consistent(fine.t, fine.qa, mask)
    assert_fd_consistent(fine.t, fine.P, mask)


def test_cartesian_path_elbow_down():
    pts = [(1.30, 0.80), (1.40, 0.95)]
    up = cartesian_path(pts, [0.5], hold=(0, 0)).sample(P0, TS)
    down = cartesian_path(pts, [0.5], hold=(0, 0), elbow="down").sample(P0, TS)
    np.testing.assert_allclose(up.P, down.P)
    # elbow-up: |qa2| < pi/2; elbow-down: the other solution, |qa2| > pi/2
    assert np.all(np.cos(up.qa[0, :, 1]) > 0)
    assert np.all(np.cos(down.qa[0, :, 1]) < 0)
    np.testing.assert_allclose(kinematics.forward(down.qa[0], P0), down.P[0], atol=1e-12)
    assert_kinematics_consistent(down)


def test_arm_angle_reference_is_continuous():
    """qa_ref is continuous: its steps per sample are bounded by its rate, on either elbow."""
    cases = [
        # crosses |P|^2 = l1^2 + l2^2, where the elbow-down qa2 = pi
        ([(1.30, 0.80), (1.40, 0.95)], "up"),
        ([(1.30, 0.80), (1.40, 0.95)], "down"),
        # behind the base, across the negative x axis, where atan2(z, x) wraps
        ([(-1.0, 0.3), (-1.0, -0.3)], "up"),
        ([(-1.0, 0.3), (-1.0, -0.3)], "down"),
    ]
    for pts, elbow in cases:
        s = cartesian_path(pts, [0.5], hold=(0.1, 0.1), elbow=elbow).sample(P0, TS)
        np.testing.assert_allclose(kinematics.forward(s.qa[0], P0), s.P[0], atol=1e-12)
        steps = np.abs(np.diff(s.qa[0], axis=0))
        assert steps.max() <= 1.01 * np.abs(s.qa[1]).max() * TS


def test_unwrap_is_numpys_to_the_bit():
    """paths._unwrap (np.unwrap's work skipped when no step reaches pi) gives np.unwrap's bits:
    on angles without a wrap (a -0.0 below the first sample made 0.0, as np.unwrap does), with
    wraps either way, with a step of exactly pi, and with a NaN."""
    t = np.linspace(0.0, 1.0, 201)
    smooth = np.stack((0.3 * np.sin(5 * t), -0.2 + 0.1 * t), axis=-1)
    smooth[[0, 7], 1] = -0.0
    wrapped = np.stack((np.angle(np.exp(12j * t)), np.angle(np.exp(-9j * t))), axis=-1)
    half_turn = np.array([[0.0, 0.0], [np.pi, 0.1], [0.2, 0.2]])
    with_nan = smooth.copy()
    with_nan[50, 0] = np.nan
    for qa in (smooth, wrapped, half_turn, with_nan):
        expected = np.unwrap(qa, axis=0)
        got = paths._unwrap(qa.copy())
        assert got.tobytes() == expected.tobytes()
    assert np.abs(np.diff(paths._unwrap(wrapped.copy()), axis=0)).max() < 0.1  # the wraps were undone


@pytest.mark.crosscheck
@settings(max_examples=30, deadline=None)
@given(radius=st.floats(0.55, 2.25), angle=st.floats(-4.0, 4.0), turns=st.floats(-3.0, 3.0),
       n=st.integers(1, 400), elbow=st.sampled_from(["up", "down"]))
def test_compiled_inverse_kinematics_is_the_readable_one(radius, angle, turns, n, elbow):
    """_kernel.inverse_kinematics_taylor against kinematics.inverse and paths._unwrap, on arcs that may
    circle the base (atan2 wraps) and cross ``|P|^2 = l1^2 + l2^2`` (the elbow-down qa2 wraps);
    where it says that nothing wraps, np.unwrap changes nothing.

    The same operations, with atan2 from the C library against NumPy's: ``q1 = pi/2 - atan2 -
    atan2`` carries two libraries' differences (LIBRARY_ULPS each, of angles up to pi) and three
    roundings (two subtractions and the unwrap's addition of 2 pi k) of the unwrapped angle."""
    phi = angle + turns * np.linspace(0.0, 2.0 * np.pi, n)
    r = radius * (1.0 + 0.1 * np.sin(np.linspace(0.0, 3.0, n)))
    r = np.clip(r, 0.501, 2.299)  # inside the annulus [0.5, 2.3] m of the nominal links
    P = np.stack((r * np.cos(phi), r * np.sin(phi)), axis=-1)
    coefficients = np.zeros((n, 2, paths.ORDER + 1))
    coefficients[..., 0] = P
    qa, unreachable, singular, wraps = _kernel.inverse_kinematics_taylor(
        coefficients, *P0.l, 1.0 if elbow == "up" else -1.0, 0.0)
    assert unreachable == singular == -1
    expected = kinematics.inverse(P, P0, elbow)
    assert wraps == (not np.all(np.abs(np.diff(expected, axis=0)) < np.pi))
    qa = qa[..., 0]
    want = paths._unwrap(expected)
    assert_within(np.unwrap(qa, axis=0) if wraps else qa, want, 2 * LIBRARY_ULPS + 3, np.maximum(np.abs(want), np.pi))


def test_compiled_inverse_kinematics_stops_at_the_first_point_refused():
    """The same points as paths._in_annulus refuses (too far, too near, at the base, not finite)
    and as the readable engine's |cos qa2| below the limit (near the annulus' outer rim)."""
    def first_refused(points, min_manipulability=paths._MIN_MANIPULABILITY):
        c = np.zeros((len(points), 2, paths.ORDER + 1))
        c[..., 0] = points
        return _kernel.inverse_kinematics_taylor(c, *P0.l, 1.0, min_manipulability)[1:3]

    for outside in ((2.31, 0.0), (0.0, 0.49), (0.0, 0.0), (np.nan, 1.0), (np.inf, 0.0)):
        P = np.array([[1.3, 0.8], [1.31, 0.81], outside, [1.3, 0.8]])
        assert first_refused(P) == (2, -1)
        assert np.flatnonzero(~paths._in_annulus(P, P0)).tolist() == [2]
    rims = np.array([[1.3, 0.8], [0.0, 2.3 - 1e-5], [0.0, 2.3 - 1e-6], [1.3, 0.8]])  # |cos qa2| 6.0e-3, 1.9e-3
    manipulability = np.abs(np.cos(kinematics.inverse(rims, P0)[:, 1]))
    for limit in (1e-3, 2e-3, 1e-2):
        expected = np.flatnonzero(manipulability < limit)
        assert first_refused(rims, limit) == (-1, int(expected[0]) if expected.size else -1)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: cartesian_path([(1.3, 0.8)], []), "at least two points"),
        (lambda: cartesian_path([(1.3, 0.8), (1.4, 0.9)], [0.5, 0.5]), "segment durations"),
        (lambda: cartesian_path([(1.3, 0.8), (1.4, 0.9)], [0.0]), "duration of segment 1"),
        (lambda: cartesian_path([(1.3, 0.8), (1.4, 0.9)], [-1.0]), "duration of segment 1"),
        (lambda: cartesian_path([(1.3, 0.8), (1.4, 0.9)], [0.5], hold=(-0.1, 0)), "hold"),
        (lambda: cartesian_path([(1.3, 0.8), (1.4, float("nan"))], [0.5]), "finite"),
        (lambda: cartesian_path([(1.3,), (1.4, 0.9)], [0.5]), "pair of numbers"),
        (lambda: joint_path([(0.0, 0.0), ("a", 0.1)], [0.5]), "pair of numbers"),
        (lambda: joint_path([(0.0, 0.0), (0.1, 0.1)], [float("inf")]), "duration of segment 1"),
        (lambda: cartesian_path([(1.3, 0.8), (1.4, 0.9)], [1e-300]), "1e-300 s; must be finite and at least MIN_DURATION"),
        (lambda: joint_path([(0.0, 0.0), (0.1, 0.1)], [0.5 * paths.MIN_DURATION]), "at least MIN_DURATION = 1e-05 s"),
        (lambda: cartesian_path([(1.3, 0.8), (1.4, 0.9)], [10**400]), "durations must be a list of numbers"),
    ],
)
def test_constructor_errors(make, match):
    with pytest.raises(PathError, match=match):
        make()


def test_cartesian_path_outside_workspace():
    p = cartesian_path([(1.3, 0.8), (2.4, 0.8)], [2.0], hold=(0.1, 0.1), name="far")
    with pytest.raises(PathError) as exc:
        p.sample(P0, TS, limits=PathLimits(max_speed=100, max_acceleration=1e4))
    msg = str(exc.value)
    assert "far" in msg and re.search("outside the workspace|out of reach", msg)
    # names the time and the point, and they agree: the first sample beyond l1 + l2
    t_bad = float(re.search(r"t = ([0-9.]+) s", msg).group(1))
    x, z = (float(v) for v in re.search(r"\(([0-9.]+), ([0-9.]+)\) m", msg).groups())
    assert np.hypot(x, z) > sum(P0.l)
    assert 0.1 < t_bad < 2.1
    assert z == pytest.approx(0.8, abs=1e-4)


def test_cartesian_path_singular():
    # through the folded pose (lP = l2 - l1 = 0.5 m) at the inner edge of the annulus
    inner = P0.l[1] - P0.l[0]
    p = cartesian_path([(1.0, 0.0), (inner, 0.0)], [1.0], hold=(0, 0), name="fold")
    with pytest.raises(PathError, match="fold.*(singular|outside)"):
        p.sample(P0, TS)


def test_limits():
    fast = cartesian_path([(1.25, 0.70), (1.45, 1.00)], [0.1], hold=(0.05, 0.05), name="fast")
    with pytest.raises(PathError) as exc:
        fast.sample(P0, TS)
    assert re.search(r"at t = 0\.\d+ s, point \(", str(exc.value))
    assert "speed" in str(exc.value) or "acceleration" in str(exc.value)
    s = fast.sample(P0, TS, limits=PathLimits(max_speed=10.0, max_acceleration=1e3))
    assert speed(s).max() > 3.0
    # acceleration alone
    with pytest.raises(PathError, match="acceleration"):
        fast.sample(P0, TS, limits=PathLimits(max_speed=10.0, max_acceleration=30.0))
    with pytest.raises(PathError, match="speed"):
        fast.sample(P0, TS, limits=PathLimits(max_speed=1.0, max_acceleration=1e3))


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf"), float("nan"), "3"])
def test_limits_validated(bad):
    with pytest.raises(PathError):
        PathLimits(max_speed=bad)
    with pytest.raises(PathError):
        PathLimits(max_acceleration=bad)


# -- CSV paths ------------------------------------------------------------------------------------


def write_csv(tmp_path, text: str, name: str = "p.csv"):
    f = tmp_path / name
    f.write_text(text)
    return f


CSV_POINTS = [(0.2, 1.30, 0.80), (0.8, 1.40, 0.90), (1.4, 1.30, 1.00), (2.0, 1.25, 0.85)]


def test_csv_path(tmp_path):
    text = "t,x,z\n" + "".join(f"{t},{x},{z}\n" for t, x, z in CSV_POINTS)
    f = write_csv(tmp_path, text, "mine.csv")
    p = csv_path(f)
    assert p.name == "mine" and p.space == "tcp"
    assert p.duration == pytest.approx(2.0)
    # four waypoints: the curve through them is far from the lines between them (checked below)
    loose = PathLimits(waypoint_tolerance=0.5)
    s = p.sample(P0, TS, limits=loose)
    assert s.t[-1] == pytest.approx(2.0)
    for t, x, z in CSV_POINTS:
        np.testing.assert_allclose(s.P[0, round(t / TS)], (x, z), rtol=0, atol=1e-9)
    # held at the first point until its time, at rest at both ends
    np.testing.assert_allclose(s.P[0, s.t <= 0.2], np.tile(CSV_POINTS[0][1:], (201, 1)), atol=1e-9)
    for k in range(1, 5):
        for arr in (s.P, s.qa):
            scale = np.abs(arr[k]).max()
            assert np.abs(arr[k, 0]).max() <= 1e-9 * max(scale, 1)
            assert np.abs(arr[k, round(0.2 / TS)]).max() <= 1e-7 * max(scale, 1)
            assert np.abs(arr[k, -1]).max() <= 1e-7 * max(scale, 1)
    assert speed(s).max() > 0.1
    assert_kinematics_consistent(s, atol=1e-11)
    fine = p.sample(P0, FINE, limits=loose)
    mask = away_from(fine.t, np.array([0.0, 0.2, 2.0]), 3 * FINE)
    assert_fd_consistent(fine.t, fine.qa, mask, rtol=1e-4)
    assert_fd_consistent(fine.t, fine.P, mask, rtol=1e-4)


def test_csv_path_whitespace_and_blank_lines(tmp_path):
    f = write_csv(tmp_path, " t , x , z \n\n0, 1.3, 0.8\n 1.0 ,1.35,0.85\n\n")
    s = csv_path(f).sample(P0, TS)
    np.testing.assert_allclose(s.P[0, [0, -1]], [(1.3, 0.8), (1.35, 0.85)], atol=1e-9)


def test_get_path_csv(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n0,1.3,0.8\n1.0,1.35,0.85\n", "q.csv")
    p = get_path(str(f))
    assert p.name == "q" and p.duration == pytest.approx(1.0)


def test_csv_missing(tmp_path):
    with pytest.raises(InputFileError, match="not found"):
        csv_path(tmp_path / "nope.csv")


@pytest.mark.parametrize("header", ["time,x,z", "t,x", "t,z,x", "1.0,1.3,0.8", ""])
def test_csv_bad_header(tmp_path, header):
    f = write_csv(tmp_path, header + "\n0,1.3,0.8\n1,1.35,0.85\n")
    with pytest.raises(InputFileError, match="line 1: header must be 't,x,z'"):
        csv_path(f)


def test_csv_non_numeric(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n0,1.3,0.8\n0.5,abc,0.85\n1,1.35,0.85\n")
    with pytest.raises(InputFileError, match=r"line 3: not a number"):
        csv_path(f)


def test_csv_wrong_column_count(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n0,1.3,0.8\n0.5,1.3\n")
    with pytest.raises(InputFileError, match=r"line 3: 3 values"):
        csv_path(f)


def test_csv_non_finite(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n0,1.3,0.8\n0.5,nan,0.85\n")
    with pytest.raises(InputFileError, match=r"line 3: .*finite"):
        csv_path(f)


@pytest.mark.parametrize("second", ["1.0", "0.5"])
def test_csv_non_increasing_time(tmp_path, second):
    f = write_csv(tmp_path, f"t,x,z\n0.5,1.3,0.8\n1.0,1.35,0.85\n{second},1.4,0.9\n")
    with pytest.raises(PathError, match=r"line 4: time .* does not increase"):
        csv_path(f)


def test_csv_negative_time(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n-0.5,1.3,0.8\n1.0,1.35,0.85\n")
    with pytest.raises(PathError, match=r"line 2: .*>= 0"):
        csv_path(f)


def test_csv_too_few_points(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n0,1.3,0.8\n")
    with pytest.raises(PathError, match="at least two points"):
        csv_path(f)


def test_csv_outside_workspace(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n0,1.3,0.8\n3.0,2.5,0.8\n6.0,1.3,0.8\n")
    p = csv_path(f)
    with pytest.raises(PathError) as exc:
        p.sample(P0, TS)
    msg = str(exc.value)
    assert re.search("outside the workspace|out of reach", msg)
    t_bad = float(re.search(r"at t = ([0-9.]+) s", msg).group(1))
    x, z = (float(v) for v in re.search(r"point \(([0-9.]+), ([0-9.]+)\) m", msg).groups())
    assert 0.0 < t_bad < 6.0 and np.hypot(x, z) > sum(P0.l)


def test_csv_over_limits(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n0,1.25,0.7\n0.15,1.45,1.0\n")
    p = csv_path(f)
    with pytest.raises(PathError) as exc:
        p.sample(P0, TS)
    assert re.search(r"at t = 0\.\d+ s", str(exc.value))
    assert "exceeds the limit" in str(exc.value)
    s = p.sample(P0, TS, limits=PathLimits(max_speed=50.0, max_acceleration=1e4))
    assert speed(s).max() > 3.0


# -- CSV paths checked against their waypoints ---------------------------------------------------------


def waypoint_file(tmp_path, t, P, name="w.csv", encoding="utf-8"):
    f = tmp_path / name
    f.write_text("t,x,z\n" + "".join(f"{ti!r},{x!r},{z!r}\n" for ti, (x, z) in zip(t.tolist(), P.tolist())), encoding=encoding)
    return f


def line_waypoints(n: int, rest: bool):
    """n waypoints along a 0.2 x 0.1 m line over 1 s from t = 0.2 s: at rest at the ends or not."""
    u = np.linspace(0.0, 1.0, n)
    s = paths.time_law(u, 1.0)[0] if rest else u
    return 0.2 + u, np.column_stack((1.25 + 0.2 * s, 0.70 + 0.1 * s))


def test_csv_curve_far_from_its_waypoints_refused(tmp_path):
    f = write_csv(tmp_path, "t,x,z\n" + "".join(f"{t},{x},{z}\n" for t, x, z in CSV_POINTS))
    with pytest.raises(PathError) as exc:
        csv_path(f).sample(P0, TS)
    msg = str(exc.value)
    assert str(f) in msg and "add waypoints" in msg and "waypoint_tolerance" in msg
    lines = [int(v) for v in re.search(r"lines (\d+) and (\d+)", msg).groups()]
    off_mm = float(re.search(r"is ([0-9.]+) mm off", msg).group(1))
    # independently: the spline between those two waypoints (file lines start at 2), sampled
    # finely, against its chord, by brute force over points of the chord
    from scipy.interpolate import make_interp_spline

    pts = np.array(CSV_POINTS)
    rest = [(k, np.zeros(2)) for k in range(1, 5)]
    spline = make_interp_spline(pts[:, 0], pts[:, 1:], k=9, bc_type=(rest, rest))
    dist = []
    for j in range(len(pts) - 1):
        curve = spline(np.linspace(pts[j, 0], pts[j + 1, 0], 2001))
        chord = pts[j, 1:] + np.linspace(0, 1, 4001)[:, None] * (pts[j + 1, 1:] - pts[j, 1:])
        dist.append(np.min(np.hypot(*(curve[:, None, :] - chord[None, :, :]).transpose(2, 0, 1)), axis=1).max())
    worst = int(np.argmax(dist))
    assert lines == [worst + 2, worst + 3]
    assert off_mm == pytest.approx(dist[worst] * 1e3, rel=5e-3)  # 3 significant digits
    # the tolerance is configurable: the same file within a loose one
    csv_path(f).sample(P0, TS, limits=PathLimits(waypoint_tolerance=1.1 * dist[worst]))
    with pytest.raises(PathError):
        csv_path(f).sample(P0, TS, limits=PathLimits(waypoint_tolerance=0.9 * dist[worst]))


def test_csv_dense_waypoints_of_a_smooth_path_accepted(tmp_path):
    # path B (circle) sampled every 10 ms during its motion: the fit stays within 0.1 mm
    s = predefined("B").sample(P0, 0.01)
    moving = slice(20, -49)
    f = waypoint_file(tmp_path, s.t[moving], s.P[0][moving])
    sample = csv_path(f).sample(P0, TS)
    assert sample.t[-1] == pytest.approx(s.t[moving][-1])


@pytest.mark.parametrize("n", [21, 41, 101])
def test_csv_waypoints_not_at_rest_refused(tmp_path, n):
    t, P = line_waypoints(n, rest=False)
    f = waypoint_file(tmp_path, t, P)
    with pytest.raises(PathError) as exc:
        csv_path(f).sample(P0, TS)
    msg = str(exc.value)
    assert "feed-forward torque of joint" in msg and "at rest" in msg and "waypoints" in msg
    assert re.search(r"near the (start|end) of the path", msg)
    t_peak = float(re.search(r"at t = ([0-9.]+) s near", msg).group(1))
    end = re.search(r"near the (start|end)", msg).group(1)
    assert (t_peak - t[0] if end == "start" else t[-1] - t_peak) <= paths.END_FRACTION * (t[-1] - t[0])
    # the same line, slowing to rest at both ends, is accepted
    t, P = line_waypoints(n, rest=True)
    csv_path(waypoint_file(tmp_path, t, P, "rest.csv")).sample(P0, TS)


def test_csv_byte_order_mark_accepted(tmp_path):
    t, P = line_waypoints(21, rest=True)
    plain = csv_path(waypoint_file(tmp_path, t, P, "plain.csv")).sample(P0, TS)
    bom = waypoint_file(tmp_path, t, P, "bom.csv", encoding="utf-8-sig")
    assert bom.read_bytes()[:3] == b"\xef\xbb\xbf"
    np.testing.assert_array_equal(csv_path(bom).sample(P0, TS).qa, plain.qa)


def test_path_specs_rebuild_the_path(tmp_path):
    t, P = line_waypoints(21, rest=True)
    f = waypoint_file(tmp_path, t, P)
    built = [
        predefined("C"),
        csv_path(f),
        csv_path(f, elbow="down"),
        cartesian_path([(1.3, 0.8), (1.35, 0.85), (1.3, 0.9)], [0.2, 0.3], hold=(0.1, 0.0), elbow="down", name="m"),
        joint_path([(0.1, 0.2), (0.2, 0.3)], [0.5], name="j"),
    ]
    for p in built:
        spec = paths.path_spec(p)
        again = get_path(spec)
        assert again == p and again.name == p.name and again.elbow == p.elbow
        np.testing.assert_array_equal(again.sample(P0, TS, limits=PathLimits(waypoint_tolerance=1.0)).qa,
                                      p.sample(P0, TS, limits=PathLimits(waypoint_tolerance=1.0)).qa)
    assert paths.path_spec(built[0]) == "C" and paths.path_spec(built[1]) == str(f.resolve())
    # a relative file name is taken relative to base_dir
    assert get_path(f.name, base_dir=tmp_path) == built[1]
    assert get_path({"kind": "csv", "file": f.name}, base_dir=tmp_path) == built[1]
    with pytest.raises(PathError, match="unknown key.*points.*keys: kind, qa_points"):
        get_path({"kind": "joint", "points": [[0, 0], [1, 1]], "durations": [1]})
    with pytest.raises(PathError, match="missing durations"):
        get_path({"kind": "cartesian", "points": [[1.3, 0.8], [1.35, 0.85]]})
    with pytest.raises(PathError, match="'kind' must be one of joint, cartesian, csv"):
        get_path({"kind": "spiral"})
    with pytest.raises(PathError, match="durations must be a list"):
        get_path({"kind": "cartesian", "points": [[1.3, 0.8], [1.35, 0.85]], "durations": 0.5})
    with pytest.raises(PathError, match="elbow"):
        get_path({"kind": "cartesian", "points": [[1.3, 0.8], [1.35, 0.85]], "durations": [0.5], "elbow": "left"})


# -- get_path ---------------------------------------------------------------------------------------


def test_get_path_names():
    for name in "ABCD":
        assert get_path(name).name == name
        assert get_path(name.lower()).name == name
    assert paths.PREDEFINED == ("A", "B", "C", "D")
    p = predefined("A")
    assert get_path(p) is p
    with pytest.raises(PathError, match="unknown path 'Z'.*A, B, C, D"):
        get_path("Z")
    with pytest.raises(PathError):
        get_path(3)  # type: ignore[arg-type]
    with pytest.raises(InputFileError, match="not found"):
        get_path("/nonexistent/dir/p.csv")


# -- property: small squares anywhere in the working area ----------------------------------------------


@settings(max_examples=15, deadline=None)
@given(
    cx=st.floats(1.0, 1.6),
    cz=st.floats(0.3, 1.2),
    side=st.floats(0.01, 0.2),
    steps=st.integers(150, 400),
)
def test_random_squares(cx, cz, side, steps):
    ts = 2e-3
    dur = steps * ts  # corners on the sample grid
    h = side / 2
    # clockwise with x right, z up: up the left side, right along the top, down, back
    corners = [(cx - h, cz - h), (cx - h, cz + h), (cx + h, cz + h), (cx + h, cz - h), (cx - h, cz - h)]
    p = cartesian_path(corners, [dur] * 4, hold=(0.05, 0.05), name="sq")
    s = p.sample(P0, ts)
    assert s.t.size == 4 * steps + 50 + 1
    for i, c in enumerate(corners):
        k = 25 + i * steps
        np.testing.assert_allclose(s.P[0, k], c, atol=1e-12)
        assert np.abs(s.P[1:, k]).max() < 1e-9
    assert signed_area(s.P[0]) == pytest.approx(-side * side, rel=1e-6)
    assert np.all(np.abs(s.P[0, :, 0] - cx) <= h + 1e-12)
    assert np.all(np.abs(s.P[0, :, 1] - cz) <= h + 1e-12)
    assert_kinematics_consistent(s, atol=1e-11)
    for k in range(1, 5):
        assert np.abs(s.qa[k, [0, -1]]).max() < 1e-9


# -- the compiled line segment against its readable jet ----------------------------------------------


@pytest.mark.crosscheck
@settings(max_examples=30, deadline=None)
@given(
    start=st.tuples(st.floats(0.5, 2.0), st.floats(-0.5, 1.5)),
    end=st.tuples(st.floats(0.5, 2.0), st.floats(-0.5, 1.5)),
    duration=st.floats(0.01, 20.0),
    t0=st.floats(0.0, 100.0),
    n=st.integers(1, 300),
)
def test_line_coefficients_equal_the_jet(start, end, duration, t0, n):
    """The compiled line (engine "compiled") does the jet's operations in its order: equal to the bit,
    before, inside and past the segment (the time law clips)."""
    line = paths._Line(start, end, duration)
    t = t0 + np.linspace(-0.1 * duration, 1.1 * duration, n)
    out = np.full((n, 2, paths.ORDER + 1), np.nan)
    line.coefficients(t, t0, out)
    np.testing.assert_array_equal(out, line.jet(t - t0).c)


@pytest.mark.crosscheck
def test_compiled_and_reference_path_jets_equal():
    """Path A (holds and lines) and path B (a loop) sampled by either engine: the same bits."""
    for name in ("A", "B"):
        p = predefined(name)
        t = np.arange(int(p.duration / TS) + 1) * TS
        np.testing.assert_array_equal(p._jet(t, "compiled").c, p._jet(t, "reference").c)


@settings(max_examples=20, deadline=None)
@given(duration=st.floats(0.01, 50.0), n=st.integers(1, 200))
def test_time_law_is_the_polynomial_and_its_derivatives(duration, n):
    """The compiled Horner of time_law against numpy.polynomial's evaluation of the law's derivatives,
    clipped outside [0, 1]."""
    tau = np.linspace(-0.2, 1.2, n)
    s = paths.time_law(tau, duration)
    law = paths._LAW
    for k in range(paths.ORDER + 1):
        expected = law.deriv(k)(np.clip(tau, 0.0, 1.0)) / duration**k if k else law(np.clip(tau, 0.0, 1.0))
        np.testing.assert_allclose(s[k], expected, rtol=1e-12, atol=1e-12 * 3000.0 / duration**k)

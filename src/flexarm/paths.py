"""Reference paths (docs/model.md section 6): the arm-angle reference and its four time derivatives.

A :class:`Path` is a sequence of segments in joint space or in tcp (Cartesian) space, each
smooth to the fourth derivative at its ends; :meth:`Path.sample` evaluates it at the controller
period and returns a :class:`PathSample`: ``qa_ref`` and its derivatives up to order 4, exact
(time laws differentiated analytically, the inverse kinematics differentiated through Taylor
jets, CSV paths through spline derivatives), never finite differences.

Constructors: :func:`joint_path` (interpolation between sets of arm angles),
:func:`cartesian_path` (linear interpolation between tcp points), :func:`predefined` (paths
A-D of docs/model.md section 6), :func:`csv_path` (a tcp path through the points of a CSV file ``t,x,z``),
and :func:`get_path`, which takes a name or a file.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import inspect
import io
import math
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any, Callable, Literal, Sequence

import numpy as np
from numpy.polynomial import Polynomial

from . import _kernel, kinematics
from ._jet import Jet
from .errors import InputFileError, PathError, shown
from .parameters import TS_RANGE, RobotParameters, read_text_file, real_number

__all__ = [
    "Path",
    "PathLimits",
    "PathSample",
    "joint_path",
    "cartesian_path",
    "csv_path",
    "predefined",
    "get_path",
    "path_spec",
    "check_waypoint_fit",
    "PREDEFINED",
    "time_law",
]

#: Derivatives of qa_ref that the feed-forward needs (docs/model.md section 7: dq'' needs qa'''').
ORDER = 4

#: The 9th-order rest-to-rest time law of docs/model.md section 6; derivatives 1-4 vanish at both ends.
_LAW = Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
#: Coefficients of the law's derivatives 0..ORDER, one row each, in increasing powers.
_LAW_COEF = np.array([np.pad(c, (0, _LAW.degree() + 1 - c.size)) for c in (_LAW.deriv(k).coef for k in range(ORDER + 1))])

#: ``1 / k!``, k = 0..ORDER: a jet's coefficients from derivatives (:meth:`flexarm._jet.Jet.from_derivatives`).
_INV_FACTORIAL = np.array([1.0 / math.factorial(k) for k in range(ORDER + 1)])

#: Hold still before and after the motion of the predefined paths [s] (docs/model.md section 6).
HOLD_BEFORE, HOLD_AFTER = 0.2, 0.5

#: Most samples a path may have: at 1 ms, 2000 s of motion, whose signals and intermediate
#: arrays take about 1.3 GB; a longer path is almost surely a unit mistake in a file.
MAX_SAMPLES = 2_000_000

#: Shortest segment of a path [s]: the shortest sample period accepted (parameters.TS_RANGE). A
#: shorter segment has no sample inside it, and the powers of its duration in the time law
#: underflow (1e-300 s gave a ZeroDivisionError).
MIN_DURATION = TS_RANGE[0]

#: Smallest |det J| / (l1 l2) accepted on a tcp path: closer to a stretched or folded arm the
#: inverse kinematics and its derivatives blow up.
_MIN_MANIPULABILITY = 1e-3


@dataclass(frozen=True)
class PathLimits:
    """Limits a tcp path must respect.

    Attributes
    ----------
    max_speed : float
        Peak tcp speed [m/s].
    max_acceleration : float
        Peak tcp acceleration [m/s^2].
    waypoint_tolerance : float
        Largest distance of a CSV path's fitted curve from the straight lines between its
        waypoints [m].
    """

    max_speed: float = 3.0
    max_acceleration: float = 30.0
    waypoint_tolerance: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_acceleration", "waypoint_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(real_number(v, f"PathLimits.{name}", PathError))
                    and v > 0):
                raise PathError(f"PathLimits.{name} = {shown(v)}: must be a finite number > 0")


def time_law(tau: np.ndarray, duration: float) -> np.ndarray:
    """The 9th-order law ``s(tau)`` and its time derivatives for a segment of ``duration``.

    Parameters
    ----------
    tau : ndarray, shape (n,)
        Normalised time in the segment, clipped to [0, 1].
    duration : float
        Segment duration [s].

    Returns
    -------
    ndarray, shape (ORDER + 1, n)
        ``d^k s / dt^k`` for ``k = 0..4``.
    """
    tau = np.ascontiguousarray(tau, dtype=float).reshape(-1)
    out = np.empty((ORDER + 1, tau.size))
    _kernel.time_law(tau, _LAW_COEF, duration ** np.arange(ORDER + 1), out)
    return out


# -- segments ---------------------------------------------------------------------------------
# A segment maps sample times (inside it) to a Jet of shape (n, 2) in its path's space.


@dataclass(frozen=True)
class _Hold:
    point: tuple[float, float]
    duration: float

    def jet(self, t: np.ndarray) -> Jet:
        c = np.empty((t.size, 2, ORDER + 1))
        self.coefficients(t, 0.0, c)
        return Jet(c)

    def coefficients(self, t: np.ndarray, t0: float, out: np.ndarray) -> None:
        """The coefficients of :meth:`jet` written into ``out`` (n, 2, ORDER + 1): the point, then zeros."""
        out[...] = 0.0
        out[..., 0] = self.point


@dataclass(frozen=True)
class _Line:
    start: tuple[float, float]
    end: tuple[float, float]
    duration: float

    def jet(self, t: np.ndarray) -> Jet:
        s = time_law(t / self.duration, self.duration)
        a, b = np.asarray(self.start), np.asarray(self.end)
        d = s[..., None] * (b - a)
        d[0] += a
        return Jet.from_derivatives(d)

    def coefficients(self, t: np.ndarray, t0: float, out: np.ndarray) -> None:
        """The coefficients of :meth:`jet` at ``t - t0``, equal to the bit, compiled into ``out`` (n, 2, ORDER + 1)."""
        _kernel.line_coefficients(t, t0, self.duration, np.asarray(self.start), np.asarray(self.end), _LAW_COEF,
                                  self.duration ** np.arange(ORDER + 1), _INV_FACTORIAL, out)


@dataclass(frozen=True)
class _Loop:
    """A closed tcp curve ``curve(angle)``, the angle following the time law from 0 to 2 pi."""

    curve: Callable[[Jet], Jet] = field(compare=False)
    duration: float

    def jet(self, t: np.ndarray) -> Jet:
        angle = Jet.from_derivatives(2.0 * np.pi * time_law(t / self.duration, self.duration))
        return self.curve(angle)


@dataclass(frozen=True)
class _Spline:
    """The spline through the waypoints of a CSV file, from the first waypoint's time ``t0``."""

    spline: object = field(compare=False)  # scipy.interpolate.BSpline
    duration: float
    t0: float
    file: str
    #: The waypoints: times [s], points (x, z) [m] and their line numbers in the file.
    waypoint_t: tuple[float, ...] = field(compare=False)
    waypoint_P: tuple[tuple[float, float], ...] = field(compare=False)
    waypoint_lines: tuple[int, ...] = field(compare=False)

    def jet(self, t: np.ndarray) -> Jet:
        tt = t + self.t0
        return Jet.from_derivatives(np.stack([self.spline(tt, nu=k) for k in range(ORDER + 1)]))


@dataclass(frozen=True)
class PathSample:
    """A path sampled at the controller period.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times ``0, ts, 2 ts, ...`` [s].
    qa : ndarray, shape (5, n, 2)
        ``qa[k]`` is the k-th time derivative of the arm-angle reference [rad/s^k].
    P : ndarray, shape (5, n, 2)
        The same for the tcp reference in {b} [m/s^k].
    """

    t: np.ndarray
    qa: np.ndarray
    P: np.ndarray


@dataclass(frozen=True)
class Path:
    """A reference path: segments in joint space (``"joint"``) or tcp space (``"tcp"``).

    Build one with :func:`joint_path`, :func:`cartesian_path`, :func:`csv_path` or
    :func:`predefined`; evaluate it with :meth:`sample`. ``spec`` is what :func:`get_path`
    rebuilds the path from (see :func:`path_spec`); ``None`` for a path assembled from segments.
    """

    name: str
    space: Literal["joint", "tcp"]
    segments: tuple[object, ...]
    elbow: Literal["up", "down"] = "up"
    description: str = ""
    spec: str | dict[str, Any] | None = field(default=None, compare=False)

    @property
    def duration(self) -> float:
        """Total duration [s]."""
        return float(sum(s.duration for s in self.segments))

    def sample(
        self,
        params: RobotParameters,
        ts: float,
        *,
        limits: PathLimits = PathLimits(),
        engine: Literal["compiled", "reference"] = "compiled",
    ) -> PathSample:
        """Evaluate the path at ``t = 0, ts, 2 ts, ...`` up to its duration.

        Parameters
        ----------
        params : RobotParameters
            The controller's model (its link lengths map tcp points to arm angles).
        ts : float
            Sample period [s].
        limits : PathLimits
            Speed and acceleration limits of the tcp.
        engine : {"compiled", "reference"}
            How a tcp path's arm-angle derivatives are computed: order by order in compiled
            code (:func:`flexarm._kernel.inverse_kinematics_taylor`), or through Taylor jets of
            :func:`flexarm.kinematics.forward` (the readable reference; equal to round-off).

        Raises
        ------
        PathError
            The path leaves the workspace, passes a singular pose, or exceeds the limits
            (the message names the time and the point); a CSV path whose fitted curve leaves
            the lines between its waypoints by more than ``limits.waypoint_tolerance``, or whose
            feed-forward torque peaks at its ends (see :func:`check_waypoint_fit`).
        """
        n = int(math.floor(self.duration / ts + 1e-9)) + 1
        if n > MAX_SAMPLES:
            raise PathError(
                f"path {self.name}: {self.duration:g} s at Ts = {ts:g} s gives {n} samples, "
                f"more than the {MAX_SAMPLES} accepted"
            )
        t = np.arange(n) * ts
        jet = self._jet(t, engine)
        if self.space == "joint":
            qa = jet
            P = kinematics.forward(qa, params)
        else:
            P = jet
            qa = self._inverse(P, t, params, engine)
        sample = PathSample(t=t, qa=qa.derivatives(), P=P.derivatives())
        for seg in self.segments:  # first: it says why a CSV path would exceed the limits
            if isinstance(seg, _Spline):
                check_waypoint_fit(seg, sample, params, ts, limits.waypoint_tolerance)
        self._check_limits(sample, limits)
        return sample

    def _jet(self, t: np.ndarray, engine: str = "compiled") -> Jet:
        """The segments' jets at the sample times ``t`` (a hold's and a line's written in place, the line's
        compiled, unless ``engine == "reference"``)."""
        c = np.empty((t.size, 2, ORDER + 1))
        start = 0.0
        for i, seg in enumerate(self.segments):
            end = start + seg.duration
            last = i == len(self.segments) - 1
            # t is increasing: the segment's samples t >= start and t < end (<= end for the last)
            lo = np.searchsorted(t, start, "left")
            hi = np.searchsorted(t, end + 1e-12, "right") if last else np.searchsorted(t, end, "left")
            if hi > lo and engine == "compiled" and isinstance(seg, (_Hold, _Line)):
                seg.coefficients(t[lo:hi], start, c[lo:hi])
            elif hi > lo:
                c[lo:hi] = seg.jet(t[lo:hi] - start).c
            start = end
        return Jet(c)

    def _inverse(self, P: Jet, t: np.ndarray, params: RobotParameters, engine: str) -> Jet:
        """Arm-angle jet of a tcp jet: closed-form IK, then order by order ``J qa_k = P_k - ...``.

        Compiled: both in one pass that checks the reach, the manipulability and the wrapping of
        the angles on the way (:func:`flexarm._kernel.inverse_kinematics_taylor`; the angles
        have kinematics.inverse's bits, their derivatives agree to round-off).
        """
        if engine == "compiled":
            c, unreachable, singular, wraps = _kernel.inverse_kinematics_taylor(
                np.ascontiguousarray(P.c), *params.l, 1.0 if self.elbow == "up" else -1.0, _MIN_MANIPULABILITY)
            self._check_reach(unreachable, P.value, t, params)
            self._check_manipulability(singular, P.value, t)
            if wraps:
                c[..., 0] = np.unwrap(c[..., 0], axis=0)
            return Jet(c)
        reachable = _in_annulus(P.value, params)
        self._check_reach(-1 if reachable.all() else int(np.argmin(reachable)), P.value, t, params)
        qa0 = _unwrap(kinematics.inverse(P.value, params, self.elbow))  # continuous in time (atan2 wraps at +-pi)
        singular = np.abs(np.cos(qa0[:, 1])) < _MIN_MANIPULABILITY  # |det J| / (l1 l2)
        self._check_manipulability(int(np.argmax(singular)) if singular.any() else -1, P.value, t)
        J = kinematics.jacobian(qa0, params)
        c = np.zeros((t.size, 2, ORDER + 1))
        c[..., 0] = qa0
        for k in range(1, ORDER + 1):
            partial = kinematics.forward(Jet(c[..., : k + 1]), params)
            c[..., k] = np.linalg.solve(J, (P.c[..., k] - partial.c[..., k])[..., None])[..., 0]
        return Jet(c)

    def _check_reach(self, bad: int, P: np.ndarray, t: np.ndarray, params: RobotParameters) -> None:
        """PathError for the tcp point ``P[bad]`` out of reach (none if ``bad < 0``)."""
        if bad < 0:
            return
        x, z = P[bad]
        inner, outer = kinematics.reach(params)
        raise PathError(
            f"path {self.name}: at t = {t[bad]:.4f} s the tcp point ({x:.4f}, {z:.4f}) m is "
            f"out of reach: its distance {np.hypot(x, z):.4f} m from the base is outside "
            f"[{inner:.4g}, {outer:.4g}] m"
        )

    def _check_manipulability(self, bad: int, P: np.ndarray, t: np.ndarray) -> None:
        """PathError for the tcp point ``P[bad]`` at a singular pose (none if ``bad < 0``)."""
        if bad >= 0:
            raise PathError(
                f"path {self.name}: at t = {t[bad]:.4f} s the tcp point "
                f"({P[bad, 0]:.4f}, {P[bad, 1]:.4f}) m is at a singular pose "
                "(arm stretched or folded)"
            )

    def _check_limits(self, sample: PathSample, limits: PathLimits) -> None:
        for k, limit, what, unit in (
            (1, limits.max_speed, "speed", "m/s"),
            (2, limits.max_acceleration, "acceleration", "m/s^2"),
        ):
            # squared magnitudes against the squared limit: a hypot per sample costs 15 ns
            v = sample.P[k]
            over = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] > limit * limit
            if over.any():
                i = int(np.argmax(over))
                x, z = sample.P[0, i]
                raise PathError(
                    f"path {self.name}: at t = {sample.t[i]:.4f} s, point ({x:.4f}, {z:.4f}) m, "
                    f"the tcp {what} {math.hypot(*v[i]):.3g} {unit} exceeds the limit {limit:g} {unit}"
                )


#: The ends of a CSV path checked for feed-forward end effects: this fraction of the time from
#: the first to the last waypoint at either end. A spline forced to rest at waypoints that do
#: not start or end at rest brakes within the first and last few waypoint intervals; on paths
#: of 20-100 waypoints that ringing stays within 10 % of the motion.
END_FRACTION = 0.1
#: A CSV path is refused when its dynamic feed-forward torque at the ends peaks above this
#: multiple of its peak in between (docs/model.md section 6).
END_PEAK_RATIO = 2.0
#: Dynamic torques below this are no end effect whatever the ratio [N m] (a path that barely
#: moves has near-zero torques at both ends and in between; the torque ripple alone is 0.02 N m).
_END_TORQUE_FLOOR = 1e-3


def check_waypoint_fit(seg: _Spline, sample: PathSample, params: RobotParameters, ts: float,
                       tolerance: float) -> None:
    """Refuse a CSV path whose fitted spline does not do what its waypoints say.

    Two checks on the sampled path: (1) between consecutive waypoints the curve stays within
    ``tolerance`` [m] of the straight line joining them; (2) the dynamic part of the feed-forward
    torque (``tau_ffw`` minus the torque holding the arm still at the same pose) does not peak
    in the first or last :data:`END_FRACTION` of the motion above :data:`END_PEAK_RATIO` times
    its peak in between, the signature of waypoints that do not start or end at rest.

    Raises
    ------
    PathError
        Naming the file, the waypoints (lines) or the end, the numbers, and what to do.
    """
    what = f"path file {seg.file}"
    wt, wp = np.asarray(seg.waypoint_t), np.asarray(seg.waypoint_P)
    inside = (sample.t >= wt[0]) & (sample.t <= wt[-1])
    t, P = sample.t[inside], sample.P[0][inside]
    i = np.clip(np.searchsorted(wt, t, side="right") - 1, 0, wt.size - 2)
    a, ab = wp[i], wp[i + 1] - wp[i]
    length2 = np.einsum("ij,ij->i", ab, ab)
    u = np.clip(np.einsum("ij,ij->i", P - a, ab) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    off = np.hypot(*(P - a - u[:, None] * ab).T)
    k = int(np.argmax(off))
    if off[k] > tolerance:
        j = int(i[k])
        raise PathError(
            f"{what}: between the waypoints of lines {seg.waypoint_lines[j]} and "
            f"{seg.waypoint_lines[j + 1]} (t = {wt[j]:g} to {wt[j + 1]:g} s) the fitted curve is "
            f"{off[k] * 1e3:.3g} mm off the straight line between them at t = {t[k]:.4f} s, more than "
            f"the tolerance {tolerance * 1e3:g} mm: add waypoints there (or raise "
            "[limits] waypoint_tolerance)"
        )
    from . import dynamics
    from .feedforward import feedforward  # feedforward imports this module

    qa = sample.qa[0][inside]
    static = dynamics.arm_torque(qa, np.zeros_like(qa), np.zeros_like(qa), params) / np.asarray(params.eta)
    dynamic = np.abs(feedforward(sample, params, ts).tau_ffw[inside] - static)
    window = END_FRACTION * (wt[-1] - wt[0])
    ends = {"start": t < wt[0] + window, "end": t > wt[-1] - window}
    interior = ~(ends["start"] | ends["end"])
    if not interior.any():
        return
    inner = dynamic[interior].max(axis=0)
    for end, mask in ends.items():
        peak = dynamic[mask].max(axis=0)
        bad = np.flatnonzero((peak > END_PEAK_RATIO * inner) & (peak > _END_TORQUE_FLOOR))
        if bad.size:
            j = int(bad[0])
            k = int(np.flatnonzero(mask)[np.argmax(dynamic[mask, j])])
            point = "first" if end == "start" else "last"
            raise PathError(
                f"{what}: the feed-forward torque of joint {j + 1} peaks at {peak[j]:.3g} N m at "
                f"t = {t[k]:.3f} s near the {end} of the path, more than {END_PEAK_RATIO:g} times "
                f"its peak {inner[j]:.3g} N m in between: the waypoints do not {end} at rest; let the "
                f"speed fall smoothly to zero towards the {point} point (repeat it to hold still "
                "there), or add waypoints near it"
            )


def _unwrap(qa: np.ndarray) -> np.ndarray:
    """``np.unwrap(qa, axis=0)`` of angles ``qa`` (n, 2) [rad], in place when no step needs it.

    np.unwrap corrects only the steps of at least pi between samples; without one it returns
    ``qa[1:] + 0`` below ``qa[0]``, which this adds directly (the same bits, -0.0 made 0.0 as
    there) instead of its modulo and cumulative sum (0.15 ms of a 3301-sample path).
    """
    if np.all(np.abs(np.diff(qa, axis=0)) < np.pi):
        qa[1:] += 0.0
        return qa
    return np.unwrap(qa, axis=0)


def _in_annulus(P: np.ndarray, params: RobotParameters) -> np.ndarray:
    """Whether each tcp point ``P`` (..., 2) [m] is finite and within the reachable annulus
    (squared distances against squared radii: no hypot per sample)."""
    inner, outer = kinematics.reach(params)
    r2 = P[..., 0] * P[..., 0] + P[..., 1] * P[..., 1]
    return np.isfinite(r2) & (r2 <= outer * outer) & (r2 >= inner * inner) & (r2 > 0)


def _points(points: Sequence[Sequence[float]], what: str) -> list[tuple[float, float]]:
    try:  # real numbers only (a string or a boolean is not a coordinate): real_number's PathError is a ValueError
        if any(len(p) != 2 for p in points):
            raise ValueError
        pts = [(real_number(p[0], what, PathError), real_number(p[1], what, PathError)) for p in points]
    except (TypeError, ValueError, IndexError):
        raise PathError(f"{what}: each point must be a pair of numbers, got {shown(points)}") from None
    if len(pts) < 2:
        raise PathError(f"{what}: at least two points are needed, got {len(pts)}")
    if not all(math.isfinite(v) for p in pts for v in p):
        raise PathError(f"{what}: points must be finite, got {shown(pts)}")
    return pts


def _durations(durations: Sequence[float], n: int, what: str) -> list[float]:
    try:
        ds = [real_number(d, what, PathError) for d in durations]
    except (TypeError, ValueError):
        raise PathError(f"{what}: durations must be a list of numbers [s], got {shown(durations)}") from None
    if len(ds) != n:
        raise PathError(f"{what}: {n} segment durations needed, got {len(ds)}")
    for i, d in enumerate(ds):
        if not (math.isfinite(d) and d >= MIN_DURATION):
            raise PathError(f"{what}: duration of segment {i + 1} is {d!r} s; must be finite and at least "
                            f"MIN_DURATION = {MIN_DURATION:g} s (the shortest sample period)")
    return ds


def _segments(
    points: list[tuple[float, float]], durations: list[float], hold: tuple[float, float]
) -> tuple[object, ...]:
    segs: list[object] = []
    if hold[0] > 0:
        segs.append(_Hold(points[0], hold[0]))
    segs += [_Line(a, b, d) for a, b, d in zip(points[:-1], points[1:], durations)]
    if hold[1] > 0:
        segs.append(_Hold(points[-1], hold[1]))
    return tuple(segs)


def _hold(hold: tuple[float, float], what: str) -> tuple[float, float]:
    try:
        if len(hold) != 2:
            raise ValueError
        h = (real_number(hold[0], what, PathError), real_number(hold[1], what, PathError))
    except (TypeError, ValueError, IndexError):
        raise PathError(f"{what}: hold must be a pair (before, after) of times >= 0 s, got {shown(hold)}") from None
    if not all(math.isfinite(v) and v >= 0 for v in h):
        raise PathError(f"{what}: hold times must be >= 0 s, got {shown(hold)}")
    return h


def joint_path(
    qa_points: Sequence[Sequence[float]],
    durations: Sequence[float],
    *,
    hold: tuple[float, float] = (HOLD_BEFORE, HOLD_AFTER),
    name: str = "joint",
) -> Path:
    """Rest-to-rest interpolation in joint space between sets of arm angles [rad].

    Each segment follows the 9th-order time law over its duration [s]; ``hold`` is the time
    held still before and after the motion [s].
    """
    pts = _points(qa_points, f"path {name}")
    ds = _durations(durations, len(pts) - 1, f"path {name}")
    h = _hold(hold, f"path {name}")
    spec = {"kind": "joint", "qa_points": [list(p) for p in pts], "durations": ds, "hold": list(h), "name": name}
    return Path(name, "joint", _segments(pts, ds, h), spec=spec)


def cartesian_path(
    points: Sequence[Sequence[float]],
    durations: Sequence[float],
    *,
    hold: tuple[float, float] = (HOLD_BEFORE, HOLD_AFTER),
    elbow: Literal["up", "down"] = "up",
    name: str = "cartesian",
) -> Path:
    """Rest-to-rest linear interpolation in tcp space between points ``(x, z)`` [m]."""
    pts = _points(points, f"path {name}")
    ds = _durations(durations, len(pts) - 1, f"path {name}")
    h = _hold(hold, f"path {name}")
    spec = {"kind": "cartesian", "points": [list(p) for p in pts], "durations": ds, "hold": list(h),
            "elbow": _elbow(elbow, f"path {name}"), "name": name}
    return Path(name, "tcp", _segments(pts, ds, h), elbow, spec=spec)


def _elbow(elbow: object, what: str) -> Literal["up", "down"]:
    if elbow not in ("up", "down"):
        raise PathError(f"{what}: elbow = {shown(elbow)}: must be 'up' or 'down'")
    return elbow  # type: ignore[return-value]


def _loop_path(name: str, curve: Callable[[Jet], Jet], duration: float, description: str) -> Path:
    start = curve(Jet(np.zeros((1, ORDER + 1)))).value[0]
    p0 = (float(start[0]), float(start[1]))
    segs = (_Hold(p0, HOLD_BEFORE), _Loop(curve, duration), _Hold(p0, HOLD_AFTER))
    return Path(name, "tcp", segs, "up", description)


def _circle(angle: Jet) -> Jet:
    s, c = angle.sin_cos()
    return np.stack((1.35 - 0.15 * c, 0.85 + 0.15 * s), axis=-1)


def _rounded_square(angle: Jet) -> Jet:
    k = 0.1
    s, c = angle.sin_cos()
    s3, c3 = (angle * 3.0).sin_cos()
    x = 1.35 + 0.14 * (-(c + c3 * k)) / (1 + k)
    z = 0.85 + 0.22 * (s - s3 * k) / (1 + k)
    return np.stack((x, z), axis=-1)


def _make_predefined() -> dict[str, Callable[[], Path]]:
    square = [(1.25, 0.70), (1.25, 1.00), (1.45, 1.00), (1.45, 0.70), (1.25, 0.70)]
    triangle = [(1.22, 0.65), (1.35, 1.05), (1.48, 0.65), (1.22, 0.65)]
    return {
        "A": lambda: Path(
            "A", "tcp", _segments(square, [0.6, 0.7, 0.6, 0.7], (HOLD_BEFORE, HOLD_AFTER)),
            description="square 0.2 x 0.3 m, rest-to-rest per side",
        ),
        "B": lambda: _loop_path("B", _circle, 2.5, "circle of radius 0.15 m, one turn"),
        "C": lambda: Path(
            "C", "tcp", _segments(triangle, [0.7, 0.7, 0.8], (HOLD_BEFORE, HOLD_AFTER)),
            description="triangle, rest-to-rest per side",
        ),
        "D": lambda: _loop_path("D", _rounded_square, 2.0, "rounded square, one turn"),
    }


_PREDEFINED = _make_predefined()
#: Names of the predefined paths of docs/model.md section 6.
PREDEFINED: tuple[str, ...] = tuple(_PREDEFINED)


def predefined(name: str) -> Path:
    """One of the paths A-D of docs/model.md section 6 (tcp space, clockwise, held 0.2 s / 0.5 s)."""
    try:
        return dataclasses.replace(_PREDEFINED[name.upper()](), spec=name.upper())
    except (KeyError, AttributeError):
        raise PathError(
            f"unknown path {shown(name)}; accepted: {', '.join(PREDEFINED)} or a CSV file t,x,z"
        ) from None


def csv_path(file: str | FilePath, *, elbow: Literal["up", "down"] = "up") -> Path:
    """A tcp path through the points of a CSV file with header ``t,x,z`` [s, m, m].

    The points are interpolated by a degree-9 spline whose first four derivatives vanish at
    both ends, so the path is smooth to the fourth derivative and starts and ends at rest. Times
    are absolute and must start at ``t >= 0`` and strictly increase; the tcp is held at the first
    point from 0 until the first time.

    The file may start with a UTF-8 byte-order mark (as spreadsheet programs write it), and has
    at most :data:`flexarm.parameters.MAX_INPUT_FILE_CHARS` characters. When the path is sampled, the fitted curve
    is checked against the waypoints (:func:`check_waypoint_fit`).

    Raises
    ------
    InputFileError
        Missing file, too large a file, wrong header, a non-numeric or missing value (names the line).
    PathError
        Fewer than two points, or times not increasing (names the line).
    """
    file = FilePath(file)
    what = f"path file {file}"
    _elbow(elbow, what)
    rows = list(csv.reader(io.StringIO(read_text_file(file, "path file", newline=""), newline="")))
    rows = [(i + 1, r) for i, r in enumerate(rows) if r and any(c.strip() for c in r)]
    if not rows or [c.strip().lower() for c in rows[0][1]] != ["t", "x", "z"]:
        got = ",".join(rows[0][1]) if rows else "an empty file"
        raise InputFileError(f"{what}, line 1: header must be 't,x,z', got {shown(got)}")
    data = []
    for line, row in rows[1:]:
        if len(row) != 3:
            raise InputFileError(f"{what}, line {line}: 3 values t,x,z expected, got {len(row)}")
        try:
            values = [float(c) for c in row]
        except ValueError:
            raise InputFileError(f"{what}, line {line}: not a number in {','.join(row)!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise InputFileError(f"{what}, line {line}: values must be finite, got {shown(row)}")
        data.append((line, *values))
    if len(data) < 2:
        raise PathError(f"{what}: at least two points are needed, got {len(data)}")
    arr = np.array([d[1:] for d in data])
    t = arr[:, 0]
    if t[0] < 0:
        raise PathError(f"{what}, line {data[0][0]}: the first time {t[0]:g} s must be >= 0")
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise PathError(
            f"{what}, line {data[i][0]}: time {t[i]:g} s does not increase "
            f"(previous {t[i - 1]:g} s)"
        )
    from scipy.interpolate import make_interp_spline  # only CSV paths need it (import cost)

    rest = [(k, np.zeros(2)) for k in range(1, ORDER + 1)]
    try:
        spline = make_interp_spline(t, arr[:, 1:], k=2 * ORDER + 1, bc_type=(rest, rest))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise PathError(f"{what}: the points cannot be interpolated ({exc})") from None
    first = (float(arr[0, 1]), float(arr[0, 2]))
    segs: list[object] = [_Hold(first, float(t[0]))] if t[0] > 0 else []
    segs.append(_Spline(spline, float(t[-1] - t[0]), float(t[0]), str(file), tuple(t.tolist()),
                        tuple(map(tuple, arr[:, 1:].tolist())), tuple(d[0] for d in data)))
    absolute = str(file.resolve())
    spec = absolute if elbow == "up" else {"kind": "csv", "file": absolute, "elbow": elbow}
    return Path(file.stem, "tcp", tuple(segs), elbow, f"tcp path through the points of {file}", spec)


#: The constructors behind a path given as a dict ``{"kind": ..., **keyword arguments}``.
_KINDS: dict[str, Callable[..., Path]] = {"joint": joint_path, "cartesian": cartesian_path, "csv": csv_path}


def path_spec(path: Path) -> str | dict[str, Any] | None:
    """What :func:`get_path` rebuilds ``path`` from: a name ``"A"``-``"D"``, a CSV file (absolute),
    or a dict ``{"kind": "joint" | "cartesian" | "csv", ...}`` of the constructor's arguments;
    ``None`` for a path assembled from segments by hand."""
    return copy.deepcopy(path.spec)


def get_path(spec: str | dict[str, Any] | Path, *, base_dir: str | FilePath | None = None) -> Path:
    """A path from a name (``"A"``-``"D"``), a CSV file name, a dict of :func:`path_spec`, or a
    :class:`Path` (returned as is).

    A dict names its constructor by ``kind`` and holds its arguments: ``{"kind": "cartesian",
    "points": [[x, z], ...], "durations": [...]}`` (and optionally ``hold``, ``elbow``, ``name``)
    for :func:`cartesian_path`, ``{"kind": "joint", "qa_points": ..., "durations": ...}`` for
    :func:`joint_path`, ``{"kind": "csv", "file": ...}`` for :func:`csv_path`. A relative CSV file name is
    taken relative to ``base_dir`` if given (the directory of a scenario file), else to the
    current directory.

    Raises
    ------
    PathError
        An unknown name, kind or key, or arguments the constructor refuses.
    """
    if isinstance(spec, Path):
        return spec

    def file(name: str) -> FilePath:
        return FilePath(base_dir) / name if base_dir is not None else FilePath(name)

    if isinstance(spec, dict):
        kind = spec.get("kind")
        if kind not in _KINDS:
            raise PathError(f"path {shown(spec)}: 'kind' must be one of {', '.join(_KINDS)}")
        args = {k: v for k, v in spec.items() if k != "kind"}
        params = inspect.signature(_KINDS[kind]).parameters
        unknown = sorted(set(args) - set(params))
        missing = [k for k, p in params.items() if p.default is p.empty and k not in args]
        if unknown or missing:
            problem = f"unknown key(s) {', '.join(unknown)}" if unknown else f"missing {', '.join(missing)}"
            raise PathError(f"path of kind {shown(kind)}: {problem}; keys: kind, {', '.join(params)}")
        if kind == "csv":
            if not isinstance(args["file"], str):
                raise PathError(f"path of kind 'csv': file = {shown(args['file'])}: must be a file name")
            args["file"] = file(args["file"])
        return _KINDS[kind](**args)
    if not isinstance(spec, str):
        raise PathError(f"path {shown(spec)}: must be one of {', '.join(PREDEFINED)} or a CSV file")
    if spec.upper() in _PREDEFINED:
        return predefined(spec)
    if spec.lower().endswith(".csv"):
        return csv_path(file(spec))
    raise PathError(f"unknown path {shown(spec)}; accepted: {', '.join(PREDEFINED)} or a CSV file t,x,z")

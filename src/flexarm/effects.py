"""Actuation and measurement effects (docs/model.md section 5), each an immutable, validated option.

A scenario holds each effect or ``None`` (off). The methods here are the readable NumPy
definitions of the effects; the compiled kernel (:mod:`flexarm._kernel`) evaluates the same
formulas per sample and is tested against them.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .errors import ParameterError, shown
from .parameters import RobotParameters, real_number

__all__ = [
    "TorqueRipple",
    "ResolverRipple",
    "MeasurementNoise",
    "MotorChirp",
    "TcpForce",
    "DriftWalk",
    "ModelError",
]


def _validate(obj: object, nonneg: tuple[str, ...] = ()) -> None:
    """Coerce every field to float (or tuple of floats) and check finiteness and signs."""
    where = type(obj).__name__
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        label = f"{where}.{f.name}"
        coerced = tuple(real_number(x, label) for x in v) if isinstance(v, (tuple, list)) else real_number(v, label)
        if isinstance(f.default, tuple) and (
            not isinstance(coerced, tuple) or len(coerced) != len(f.default)
        ):
            raise ParameterError(
                f"{where}.{f.name} = {shown(v)}: must be {len(f.default)} numbers"
            )
        object.__setattr__(obj, f.name, coerced)
        for x in coerced if isinstance(coerced, tuple) else (coerced,):
            if not math.isfinite(x):
                raise ParameterError(f"{where}.{f.name} = {shown(v)}: must be finite")
            if f.name in nonneg and x < 0:
                raise ParameterError(f"{where}.{f.name} = {shown(v)}: must be >= 0")


@dataclass(frozen=True)
class TorqueRipple:
    """Motor torque ripple, ``tau_r = A_c sin(C qm + phi_c) tau_m + sum_j A_t_j sin(T_j qm + phi_t_j)``.

    Acts continuously (with the current motor angle inside the integration between samples).

    Attributes
    ----------
    A_c : float
        Relative amplitude of the load-dependent ripple [-].
    C : float
        Its number of periods per motor revolution [-].
    phi_c : float
        Its phase [rad].
    A_t : (float, float, float)
        Amplitudes of the load-independent harmonics [N m].
    T : (float, float, float)
        Their periods per motor revolution [-].
    phi_t : (float, float, float)
        Their phases [rad].
    """

    A_c: float = 0.01
    C: float = 3.0
    phi_c: float = 0.0
    A_t: tuple[float, float, float] = (0.02, 0.01, 0.005)
    T: tuple[float, float, float] = (6.0, 12.0, 18.0)
    phi_t: tuple[float, float, float] = (0.0, 0.5, 1.0)

    def __post_init__(self) -> None:
        _validate(self)

    def torque(self, qm: ArrayLike, tau_m: ArrayLike) -> np.ndarray:
        """Ripple torque [N m] at motor angles ``qm`` [rad] and commanded ``tau_m`` [N m]."""
        qm, tau_m = np.asarray(qm, dtype=float), np.asarray(tau_m, dtype=float)
        out = self.A_c * np.sin(self.C * qm + self.phi_c) * tau_m
        for a, t, p in zip(self.A_t, self.T, self.phi_t):
            out = out + a * np.sin(t * qm + p)
        return out


@dataclass(frozen=True)
class ResolverRipple:
    """Resolver ripple on the measured motor angle, ``A_r1 sin(qm) + A_r2 sin(2 qm + phi_r2)``.

    Attributes
    ----------
    A_r1 : float
        Amplitude of the first harmonic [rad], motor side.
    A_r2 : float
        Amplitude of the second harmonic [rad], motor side.
    phi_r2 : float
        Phase of the second harmonic [rad].
    """

    A_r1: float = 2e-4
    A_r2: float = 1e-4
    phi_r2: float = 0.3

    def __post_init__(self) -> None:
        _validate(self)

    def error(self, qm: ArrayLike) -> np.ndarray:
        """Angle error [rad] added to the true motor angle ``qm`` [rad]."""
        qm = np.asarray(qm, dtype=float)
        return self.A_r1 * np.sin(qm) + self.A_r2 * np.sin(2.0 * qm + self.phi_r2)


@dataclass(frozen=True)
class MeasurementNoise:
    """White zero-mean Gaussian noise on the measurements.

    Attributes
    ----------
    sigma_qm : float
        Standard deviation on each measured motor angle [rad], motor side.
    sigma_acc : float
        Standard deviation on each accelerometer axis [m/s^2].
    """

    sigma_qm: float = 5e-5
    sigma_acc: float = 0.02

    def __post_init__(self) -> None:
        _validate(self, nonneg=("sigma_qm", "sigma_acc"))


@dataclass(frozen=True)
class MotorChirp:
    """Motor torque disturbance, a linear chirp from ``f0`` to ``f1`` over the run.

    ``tau_md(t) = A_md sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T_end)))``, with ``T_end`` the
    duration of the run.

    Attributes
    ----------
    A_md : (float, float)
        Amplitude per joint [N m], motor side.
    f0 : float
        Frequency at t = 0 [Hz].
    f1 : float
        Frequency at the end of the run [Hz].
    """

    A_md: tuple[float, float] = (0.5, 0.5)
    f0: float = 1.0
    f1: float = 50.0

    def __post_init__(self) -> None:
        _validate(self, nonneg=("f0", "f1"))

    def torque(self, t: ArrayLike, t_end: float) -> np.ndarray:
        """Disturbance torques [N m], shape ``t.shape + (2,)``, at times ``t`` [s]."""
        t = np.asarray(t, dtype=float)
        phase = 2.0 * np.pi * (self.f0 * t + (self.f1 - self.f0) * t * t / (2.0 * t_end))
        return np.sin(phase)[..., None] * np.asarray(self.A_md)


@dataclass(frozen=True)
class TcpForce:
    """A force on the tcp, ``A_F (cos angle_F, sin angle_F)`` in {b}, on during ``[t_on, t_off)``.

    Attributes
    ----------
    A_F : float
        Magnitude [N].
    angle_F : float
        Direction in the x-z plane of {b} [rad]; ``-pi/2`` points down.
    t_on : float
        Time it starts acting [s].
    t_off : float
        Time it stops acting [s].
    """

    A_F: float = 200.0
    angle_F: float = -math.pi / 2
    t_on: float = 1.0
    t_off: float = 1.5

    def __post_init__(self) -> None:
        _validate(self, nonneg=("A_F", "t_on", "t_off"))
        if self.t_off < self.t_on:
            raise ParameterError(
                f"TcpForce.t_off = {self.t_off!r}: must be >= t_on = {self.t_on!r}"
            )

    def force(self, t: ArrayLike) -> np.ndarray:
        """Force [N] in {b}, shape ``t.shape + (2,)``, at times ``t`` [s]."""
        t = np.asarray(t, dtype=float)
        on = (t >= self.t_on) & (t < self.t_off)
        direction = np.array([math.cos(self.angle_F), math.sin(self.angle_F)])
        return np.where(on[..., None], self.A_F * direction, 0.0)


@dataclass(frozen=True)
class DriftWalk:
    """A drift that drifts: a slowly varying accelerometer offset added to the constant drift delta_s.

    Per axis of {s}, ``offset(t_k) = rate * t_k + sigma * sqrt(Ts) * sum_{j=1..k} w_j`` with
    ``w_j`` standard normal and independent per axis and sample: a ramp plus a random walk that
    starts at zero, drawn from the run's own ``drift_walk`` stream
    (:data:`flexarm.simulation.STREAMS`), so it leaves every other signal's numbers unchanged.

    Attributes
    ----------
    sigma : float
        Random-walk intensity [m/s^2 / sqrt(s)]: after ``t`` seconds the walk's standard
        deviation is ``sigma sqrt(t)``. The default 0.05 moves the offset by ~0.09 m/s^2 (one
        sigma) over the 3.3 s of paths A-D, as much as the constant drift of sim3.
    rate : (float, float)
        Ramp [m/s^3] per axis (xs, zs).
    """

    sigma: float = 0.05
    rate: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        _validate(self, nonneg=("sigma",))

    def offset(self, n: int, ts: float, rng: np.random.Generator) -> np.ndarray:
        """The offset [m/s^2], shape (n, 2), at the samples ``t_k = k ts`` [s], drawn from ``rng``."""
        steps = rng.standard_normal((n, 2)) * (self.sigma * math.sqrt(ts))
        steps[0] = 0.0
        t = np.arange(n) * ts
        return np.cumsum(steps, axis=0) + t[:, None] * np.asarray(self.rate)


#: Parameters that model errors apply to (docs/model.md section 5); ``m`` is the pair of link masses.
MODEL_ERROR_FIELDS = ("d", "k_low", "k_high", "psi", "f_d", "f_c", "mu_k", "beta", "alpha", "m")

#: A relative error: one number for both joints (links), or a pair (joint 1, joint 2).
RelativeError = float | tuple[float, float]


def _is_number(x: object) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _per_joint(e: RelativeError) -> tuple[float, float]:
    return e if isinstance(e, tuple) else (e, e)


@dataclass(frozen=True)
class ModelError:
    """Relative errors of the feed-forward's model; the robot keeps the nominal values.

    ``k_low = 0.2`` means the feed-forward's ``k_low`` is 1.2 times the robot's on both joints;
    ``k_low = (0.2, -0.1)`` means 1.2 times on joint 1 and 0.9 times on joint 2. As a *range*
    (see :meth:`draw`) the same numbers are the half-widths of a uniform draw.

    Attributes
    ----------
    d : float or (float, float)
        Relative error of the gear damping [-], both joints or (joint 1, joint 2).
    k_low : float or (float, float)
        Relative error of the spring stiffness at zero deflection [-].
    k_high : float or (float, float)
        Relative error of the spring stiffness beyond psi [-].
    psi : float or (float, float)
        Relative error of the deflection where the spring turns linear [-].
    f_d : float or (float, float)
        Relative error of the viscous motor friction [-].
    f_c : float or (float, float)
        Relative error of the Coulomb motor friction [-].
    mu_k : float or (float, float)
        Relative error of the kinetic/static friction ratio [-].
    beta : float or (float, float)
        Relative error of the Stribeck decay rate [-].
    alpha : float or (float, float)
        Relative error of the Coulomb smoothing rate [-].
    m : float or (float, float)
        Relative error of the link masses [-], both links or (m1, m2).
    """

    d: RelativeError = 0.0
    k_low: RelativeError = 0.0
    k_high: RelativeError = 0.0
    psi: RelativeError = 0.0
    f_d: RelativeError = 0.0
    f_c: RelativeError = 0.0
    mu_k: RelativeError = 0.0
    beta: RelativeError = 0.0
    alpha: RelativeError = 0.0
    m: RelativeError = 0.0

    def __post_init__(self) -> None:
        for name in MODEL_ERROR_FIELDS:
            v = getattr(self, name)
            label = f"ModelError.{name} = {shown(v)}"
            pair = isinstance(v, (tuple, list, np.ndarray))
            items = tuple(v) if pair else (v,)
            if (pair and len(items) != 2) or not all(_is_number(x) for x in items):
                raise ParameterError(f"{label}: must be one number (both joints) or a pair (joint 1, joint 2)")
            coerced: RelativeError = (float(items[0]), float(items[1])) if pair else float(v)
            for x in _per_joint(coerced):
                if not math.isfinite(x):
                    raise ParameterError(f"{label}: must be finite")
                if x <= -1.0:
                    raise ParameterError(
                        f"{label}: must be > -1 (a relative error of -100 % or less leaves no parameter)"
                    )
            object.__setattr__(self, name, coerced)

    def apply(self, params: RobotParameters) -> RobotParameters:
        """The erroneous parameter set, ``p_i * (1 + error_i)`` for each field and joint ``i``."""
        changes = {
            name: tuple(v * (1.0 + e) for v, e in zip(getattr(params, name), _per_joint(getattr(self, name))))
            for name in MODEL_ERROR_FIELDS
            if getattr(self, name) not in (0.0, (0.0, 0.0))
        }
        return params.replace(**changes) if changes else params

    def draw(self, rng: np.random.Generator) -> ModelError:
        """Errors drawn uniformly in ``[-range, +range]`` per field, with these as ranges.

        A range given as one number draws one error for both joints; a pair draws the two
        joints independently. The draws for one-number ranges come first from ``rng``, one per
        field in :data:`MODEL_ERROR_FIELDS` order, then those of the second joint, so a
        one-number range draws the same error whatever the other fields are.
        """
        u = rng.uniform(-1.0, 1.0, size=(2, len(MODEL_ERROR_FIELDS)))

        def drawn(r: float, x: float) -> float:
            return abs(r) * x if r else 0.0

        out: dict[str, RelativeError] = {}
        for i, name in enumerate(MODEL_ERROR_FIELDS):
            r = getattr(self, name)
            if isinstance(r, tuple):
                out[name] = (drawn(r[0], u[0, i]), drawn(r[1], u[1, i]))
            else:
                out[name] = drawn(r, u[0, i])
        return ModelError(**out)

    def is_zero(self) -> bool:
        return all(x == 0.0 for n in MODEL_ERROR_FIELDS for x in _per_joint(getattr(self, n)))

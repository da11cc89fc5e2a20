"""Flexible-joint dynamics of the two-link arm (docs/model.md section 3).

Generalised coordinates (arm side) ``q = (qa1, qa2, qm1/eta1, qm2/eta2)``, shape ``(..., 4)``;
input the motor torques ``um`` (motor side), shape ``(..., 2)``. The equation of motion is::

    M(q) q'' + C(q, q') + G(q) + T(q) + D q' + F(q') = u + Q_ext,
    u = (0, 0, eta1 um1, eta2 um2),   Q_ext = (J(qa)^T F_tcp, 0, 0).

Every function is a pure function of its arguments and works on any leading batch dimensions.
The model-complexity switches of docs/model.md section 3 (gravity, friction, linear spring) are a
:class:`ModelComplexity` passed to :func:`forward_dynamics`, or applied to a parameter set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from . import kinematics
from .errors import ParameterError, shown
from .parameters import RobotParameters

__all__ = [
    "ModelComplexity",
    "FULL",
    "mass_matrix",
    "arm_mass_matrix",
    "coriolis",
    "gravity",
    "tau_s",
    "spring_stiffness",
    "spring_curvature",
    "tau_s_inverse",
    "spring_torque",
    "damping_torque",
    "motor_friction",
    "friction_torque",
    "arm_torque",
    "forward_dynamics",
    "static_equilibrium",
]


@dataclass(frozen=True)
class ModelComplexity:
    """Which parts of the model are on (docs/model.md section 3).

    Attributes
    ----------
    gravity : bool
        ``False`` sets ``G = 0`` (and the accelerometer sees no gravity either).
    friction : bool
        ``False`` sets the motor friction ``F = 0``.
    nonlinear_spring : bool
        ``False`` makes the gear spring linear, ``tau_s = k_high dq``.
    """

    gravity: bool = True
    friction: bool = True
    nonlinear_spring: bool = True

    def apply(self, params: RobotParameters) -> RobotParameters:
        """The parameter set that realises these switches in the full model's formulas."""
        changes: dict[str, object] = {}
        if not self.gravity:
            changes["g"] = 0.0
        if not self.friction:
            changes["f_d"] = (0.0, 0.0)
            changes["f_c"] = (0.0, 0.0)
        if not self.nonlinear_spring:
            changes["k_low"] = params.k_high
        return params.replace(**changes) if changes else params


#: Full model complexity: gravity, friction and the nonlinear spring.
FULL = ModelComplexity()


def _arm_inertia_constants(params: RobotParameters) -> tuple[float, float, float]:
    """``(a, b, c)`` with ``M11 = a - 2 b sin qa2``, ``M12 = c - b sin qa2``, ``M22 = c``."""
    m1, m2 = params.m
    xi1, xi2 = params.xi
    j1, j2 = params.j
    l1 = params.l[0]
    a = j1 + m1 * xi1**2 + j2 + m2 * (l1**2 + xi2**2)
    b = m2 * l1 * xi2
    c = j2 + m2 * xi2**2
    return a, b, c


def arm_mass_matrix(qa: ArrayLike, params: RobotParameters) -> np.ndarray:
    """The arm block ``M_a(qa)`` of the inertia matrix.

    Parameters
    ----------
    qa : array_like, shape (..., 2)
        Arm angles [rad].

    Returns
    -------
    ndarray, shape (..., 2, 2)
        [kg m^2].
    """
    qa = np.asarray(qa, dtype=float)
    a, b, c = _arm_inertia_constants(params)
    s2 = np.sin(qa[..., 1])
    m11, m12 = a - 2.0 * b * s2, c - b * s2
    m22 = np.full_like(s2, c)
    return np.stack((np.stack((m11, m12), -1), np.stack((m12, m22), -1)), -2)


def mass_matrix(q: ArrayLike, params: RobotParameters) -> np.ndarray:
    """Inertia matrix ``M(q)``.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Generalised coordinates ``(qa1, qa2, qm1/eta1, qm2/eta2)`` [rad].

    Returns
    -------
    ndarray, shape (..., 4, 4)
        [kg m^2], symmetric positive definite.
    """
    q = np.asarray(q, dtype=float)
    M = np.zeros(q.shape[:-1] + (4, 4))
    M[..., :2, :2] = arm_mass_matrix(q[..., :2], params)
    eta = np.asarray(params.eta)
    M[..., 2, 2], M[..., 3, 3] = np.asarray(params.jm) * eta**2
    return M


def _coriolis_arm(qa, qa_dot, params: RobotParameters):  # noqa: ANN001, ANN202 (arrays or jets)
    b = _arm_inertia_constants(params)[1]
    w1, w2 = qa_dot[..., 0], qa_dot[..., 1]
    c2 = np.cos(qa[..., 1])
    return -b * (2.0 * w1 * w2 + w2 * w2) * c2, b * (w1 * w1) * c2


def _gravity_arm(qa, params: RobotParameters):  # noqa: ANN001, ANN202 (arrays or jets)
    m1, m2 = params.m
    xi1, xi2 = params.xi
    l1, g = params.l[0], params.g
    s1, c12 = np.sin(qa[..., 0]), np.cos(qa[..., 0] + qa[..., 1])
    return -g * ((m1 * xi1 + m2 * l1) * s1 + m2 * xi2 * c12), -m2 * xi2 * g * c12


def _pad_arm(t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    zero = np.zeros_like(t1)
    return np.stack((t1, t2, zero, zero), axis=-1)


def coriolis(q: ArrayLike, qd: ArrayLike, params: RobotParameters) -> np.ndarray:
    """Coriolis and centripetal torques ``C(q, q')``.

    Parameters
    ----------
    q, qd : array_like, shape (..., 4)
        Generalised coordinates [rad] and their rates [rad/s].

    Returns
    -------
    ndarray, shape (..., 4)
        [N m], arm side; zero in the motor rows.
    """
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    return _pad_arm(*_coriolis_arm(q[..., :2], qd[..., :2], params))


def gravity(q: ArrayLike, params: RobotParameters) -> np.ndarray:
    """Gravity torques ``G(q)`` (``g = params.g``).

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4)
        [N m]; zero in the motor rows.
    """
    q = np.asarray(q, dtype=float)
    return _pad_arm(*_gravity_arm(q[..., :2], params))


def _spring_constants(params: RobotParameters) -> tuple[np.ndarray, ...]:
    k_low, k_high, psi = (np.asarray(v) for v in (params.k_low, params.k_high, params.psi))
    k3 = (k_high - k_low) / (3.0 * psi**2)
    m0 = k_low * psi + k3 * psi**3
    return k_low, k_high, psi, k3, m0


def _select_joint(values: tuple[np.ndarray, ...], joint: int | None) -> tuple[np.ndarray, ...]:
    if joint is None:
        return values
    if joint not in (1, 2):
        raise ParameterError(f"joint = {shown(joint)}: must be 1 or 2")
    return tuple(v[joint - 1] for v in values)


def tau_s(dq: ArrayLike, params: RobotParameters, joint: int | None = None) -> np.ndarray:
    """Gear spring torque ``tau_s(dq)`` of each joint, on the deflection ``dq = qa - qm/eta``.

    Cubic ``k_low dq + k3 dq^3`` up to ``|dq| = psi``, linear with slope ``k_high`` beyond;
    continuous with a continuous slope and strictly increasing.

    Parameters
    ----------
    dq : array_like, shape (..., 2), or any shape if ``joint`` is given
        Deflections [rad].
    joint : {1, 2}, optional
        Evaluate the spring of this joint only.

    Returns
    -------
    ndarray, same shape as ``dq``
        [N m].
    """
    dq = np.asarray(dq, dtype=float)
    k_low, k_high, psi, k3, m0 = _select_joint(_spring_constants(params), joint)
    a = np.abs(dq)
    return np.where(a <= psi, k_low * dq + k3 * dq**3, np.sign(dq) * (m0 + k_high * (a - psi)))


def spring_stiffness(dq: ArrayLike, params: RobotParameters, joint: int | None = None) -> np.ndarray:
    """The slope ``d tau_s / d dq`` [N m/rad] (same shapes as :func:`tau_s`)."""
    dq = np.asarray(dq, dtype=float)
    k_low, k_high, psi, k3, _ = _select_joint(_spring_constants(params), joint)
    return np.where(np.abs(dq) <= psi, k_low + 3.0 * k3 * dq**2, k_high + 0.0 * dq)


def spring_curvature(dq: ArrayLike, params: RobotParameters, joint: int | None = None) -> np.ndarray:
    """``d^2 tau_s / d dq^2`` [N m/rad^2]: ``6 k3 dq`` up to ``psi``, 0 beyond."""
    dq = np.asarray(dq, dtype=float)
    _, _, psi, k3, _ = _select_joint(_spring_constants(params), joint)
    return np.where(np.abs(dq) <= psi, 6.0 * k3 * dq, 0.0)


def tau_s_inverse(tau: ArrayLike, params: RobotParameters, joint: int | None = None) -> np.ndarray:
    """The deflection ``dq`` with ``tau_s(dq) = tau`` (the spring's unique inverse).

    Parameters
    ----------
    tau : array_like, shape (..., 2), or any shape if ``joint`` is given
        Spring torques [N m].
    joint : {1, 2}, optional
        Invert the spring of this joint only.

    Returns
    -------
    ndarray, same shape as ``tau``
        Deflections [rad].
    """
    tau = np.asarray(tau, dtype=float)
    k_low, k_high, psi, k3, m0 = _select_joint(_spring_constants(params), joint)
    a = np.abs(tau)
    # Cubic branch: k3 dq^3 + k_low dq - tau = 0 has one real root; the sinh form of the
    # trigonometric solution is free of the cancellation in Cardano's formula.
    with np.errstate(divide="ignore", invalid="ignore"):
        p = k_low / np.where(k3 > 0, k3, 1.0)
        r = np.sqrt(p / 3.0)
        cubic = 2.0 * r * np.sinh(np.arcsinh(1.5 * tau / (k3 * r * p + (k3 == 0))) / 3.0)
    cubic = np.where(k3 > 0, cubic, tau / k_low)
    # One Newton step removes the last round-off of the closed form.
    cubic = cubic - (k_low * cubic + k3 * cubic**3 - tau) / (k_low + 3.0 * k3 * cubic**2)
    linear = np.sign(tau) * (psi + (a - m0) / k_high)
    return np.where(a <= m0, cubic, linear)


def spring_torque(q: ArrayLike, params: RobotParameters) -> np.ndarray:
    """The spring vector ``T(q) = (tau_s1, tau_s2, -tau_s1, -tau_s2)``.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4)
        [N m], arm side.
    """
    q = np.asarray(q, dtype=float)
    t = tau_s(q[..., :2] - q[..., 2:], params)
    return np.concatenate((t, -t), axis=-1)


def damping_torque(qd: ArrayLike, params: RobotParameters) -> np.ndarray:
    """Gear damping ``D q' = (d dq', -d dq')`` on the deflection rate ``dq' = qa' - qm'/eta``.

    Parameters
    ----------
    qd : array_like, shape (..., 4)
        Rates of the generalised coordinates [rad/s].

    Returns
    -------
    ndarray, shape (..., 4)
        [N m], arm side.
    """
    qd = np.asarray(qd, dtype=float)
    t = np.asarray(params.d) * (qd[..., :2] - qd[..., 2:])
    return np.concatenate((t, -t), axis=-1)


def _sech(x: np.ndarray) -> np.ndarray:
    """``1 / cosh(x)`` without overflow for large ``|x|``."""
    e = np.exp(-np.abs(x))
    return 2.0 * e / (1.0 + e * e)


def motor_friction(qm_dot: ArrayLike, params: RobotParameters) -> np.ndarray:
    """Motor friction ``f_m`` of each joint as a function of the motor speed, arm side.

    ``f_m = eta (f_d qm' + f_c (mu_k + (1 - mu_k) sech(beta qm')) tanh(alpha qm'))``.

    Parameters
    ----------
    qm_dot : array_like, shape (..., 2)
        Motor speeds, motor side [rad/s].

    Returns
    -------
    ndarray, shape (..., 2)
        [N m], arm side (divide by ``eta`` for the motor side).
    """
    w = np.asarray(qm_dot, dtype=float)
    eta, f_d, f_c, mu_k, beta, alpha = (
        np.asarray(v) for v in (params.eta, params.f_d, params.f_c, params.mu_k, params.beta, params.alpha)
    )
    return eta * (f_d * w + f_c * (mu_k + (1.0 - mu_k) * _sech(beta * w)) * np.tanh(alpha * w))


def friction_torque(qd: ArrayLike, params: RobotParameters) -> np.ndarray:
    """The friction vector ``F(q') = (0, 0, f_m1, f_m2)``, with ``qm' = eta q'[2:]``.

    Parameters
    ----------
    qd : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4)
        [N m], arm side.
    """
    qd = np.asarray(qd, dtype=float)
    f = motor_friction(np.asarray(params.eta) * qd[..., 2:], params)
    return np.concatenate((np.zeros_like(f), f), axis=-1)


def arm_torque(qa, qa_dot, qa_ddot, params: RobotParameters):  # noqa: ANN001, ANN201
    """Rigid-arm inverse dynamics ``tau_arm = M_a(qa) qa'' + C_a(qa, qa') + G_a(qa)``.

    The torque the springs must deliver to the links (docs/model.md section 7, step 1). Also accepts
    Taylor jets (:mod:`flexarm._jet`), which gives its exact time derivatives.

    Parameters
    ----------
    qa, qa_dot, qa_ddot : array_like, shape (..., 2)
        Arm angles [rad], rates [rad/s], accelerations [rad/s^2].

    Returns
    -------
    ndarray, shape (..., 2)
        [N m], arm side.
    """
    if not hasattr(qa, "sin_cos"):
        qa, qa_dot, qa_ddot = (np.asarray(v, dtype=float) for v in (qa, qa_dot, qa_ddot))
    a, b, c = _arm_inertia_constants(params)
    s2 = np.sin(qa[..., 1])
    a1, a2 = qa_ddot[..., 0], qa_ddot[..., 1]
    c1, c2 = _coriolis_arm(qa, qa_dot, params)
    g1, g2 = _gravity_arm(qa, params)
    t1 = a * a1 + c * a2 - b * (s2 * (2.0 * a1 + a2)) + c1 + g1
    t2 = c * (a1 + a2) - b * (s2 * a1) + c2 + g2
    return np.stack((t1, t2), axis=-1)


def forward_dynamics(
    q: ArrayLike,
    qd: ArrayLike,
    um: ArrayLike,
    params: RobotParameters,
    *,
    tcp_force: ArrayLike | None = None,
    complexity: ModelComplexity = FULL,
) -> np.ndarray:
    """Accelerations ``q''`` of the flexible-joint model.

    Parameters
    ----------
    q, qd : array_like, shape (..., 4)
        Generalised coordinates [rad] and rates [rad/s].
    um : array_like, shape (..., 2)
        Applied motor torques, motor side [N m].
    params : RobotParameters
    tcp_force : array_like, shape (..., 2), optional
        External force on the tcp in {b} [N].
    complexity : ModelComplexity
        Model-complexity switches (default: full model).

    Returns
    -------
    ndarray, shape (..., 4)
        ``q''`` [rad/s^2].
    """
    params = complexity.apply(params)
    q, qd, um = (np.asarray(v, dtype=float) for v in (q, qd, um))
    rhs = -(
        coriolis(q, qd, params)
        + gravity(q, params)
        + spring_torque(q, params)
        + damping_torque(qd, params)
        + friction_torque(qd, params)
    )
    rhs[..., 2:] += np.asarray(params.eta) * um
    if tcp_force is not None:
        J = kinematics.jacobian(q[..., :2], params)
        rhs[..., :2] += np.einsum("...ji,...j->...i", J, np.asarray(tcp_force, dtype=float))
    return np.linalg.solve(mass_matrix(q, params), rhs[..., None])[..., 0]


def static_equilibrium(qa: ArrayLike, params: RobotParameters) -> tuple[np.ndarray, np.ndarray]:
    """The rest state at arm angles ``qa``: springs balancing gravity.

    Parameters
    ----------
    qa : array_like, shape (..., 2)
        Arm angles [rad].

    Returns
    -------
    q : ndarray, shape (..., 4)
        Generalised coordinates with ``tau_s(dq) = -G_a(qa)``.
    um : ndarray, shape (..., 2)
        The motor torques that hold it, motor side [N m].
    """
    qa = np.asarray(qa, dtype=float)
    g_arm = np.stack(_gravity_arm(qa, params), axis=-1)
    dq = tau_s_inverse(-g_arm, params)
    q = np.concatenate((qa, qa - dq), axis=-1)
    return q, g_arm / np.asarray(params.eta)

"""Linearisation of the flexible-joint model at a static equilibrium (docs/model.md sections 3 and 4).

:func:`linearize` returns a :class:`control.StateSpace` (python-control) in deviations from the
rest state of a pose, in which the springs balance gravity and the motors hold the torques
``um0`` of :func:`flexarm.dynamics.static_equilibrium`::

    x = (qa1, qa2, qm1/eta1, qm2/eta2, qa1', qa2', qm1'/eta1, qm2'/eta2)   (arm side)
    u = (um1, um2)                                                          motor torques [N m]
    y = (qm1, qm2, acc_xs, acc_zs)         motor angles, motor side [rad]; specific force in {s}

:func:`equilibrium` gives the operating point ``(x0, um0, y0)`` the deviations are taken from.

The Jacobians are analytic. At rest every term quadratic in the rates (Coriolis, ``J' qa'``)
has zero slope, and ``M(q)^{-1}`` multiplies a right-hand side that vanishes at equilibrium, so
only the slopes of gravity, spring, damping and friction enter::

    M0 dq'' = -(dG/dq + dT/dq) dq - (D + dF/dq') dq' + (0, 0, eta) dum

The Coulomb friction ``f_c tanh(alpha qm')`` is smooth but very steep at zero speed (its slope
``f_c alpha`` is about 10^4 times the viscous ``f_d`` at the nominal parameters): with
``friction="viscous"`` (the default) only the viscous slope is kept, with ``friction="full"``
the full slope at zero speed.

python-control is imported inside the functions that need it, so ``import flexarm`` stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from . import dynamics, kinematics
from .accelerometer import rotation
from .dynamics import FULL, ModelComplexity
from .errors import ParameterError, shown
from .parameters import RobotParameters

if TYPE_CHECKING:  # pragma: no cover
    import control

__all__ = [
    "DEFAULT_POSE",
    "FRICTION_MODES",
    "STATE_NAMES",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "equilibrium",
    "linearize",
]

#: The default pose: the start of path A (docs/model.md section 6), tcp in {b} [m].
DEFAULT_POSE = (1.25, 0.70)

#: Accepted values of ``friction``: ``"viscous"`` keeps ``f_d`` only, ``"full"`` adds the slope
#: ``f_c alpha`` of the smoothed Coulomb friction at zero speed.
FRICTION_MODES = ("viscous", "full")

STATE_NAMES = (
    "qa1", "qa2", "qm1/eta1", "qm2/eta2",
    "qa1_dot", "qa2_dot", "qm1/eta1_dot", "qm2/eta2_dot",
)
INPUT_NAMES = ("um1", "um2")
OUTPUT_NAMES = ("qm1", "qm2", "acc_xs", "acc_zs")


def _pose(params: RobotParameters, P: ArrayLike | None, qa: ArrayLike | None) -> np.ndarray:
    """The arm angles of the pose given by ``P`` (elbow-up) or ``qa`` (default: path A start)."""
    if P is not None and qa is not None:
        raise ParameterError("give either the tcp position P or the arm angles qa, not both")
    if qa is None:
        P = np.asarray(DEFAULT_POSE if P is None else P, dtype=float)
        if P.shape != (2,) or not np.all(np.isfinite(P)):
            raise ParameterError(f"P = {shown(P.tolist())}: must be a finite pair (x, z) in m")
        return kinematics.inverse(P, params, elbow="up")  # WorkspaceError if out of reach
    qa = np.asarray(qa, dtype=float)
    if qa.shape != (2,) or not np.all(np.isfinite(qa)):
        raise ParameterError(f"qa = {shown(qa.tolist())}: must be a finite pair (qa1, qa2) in rad")
    return qa


def equilibrium(
    params: RobotParameters,
    *,
    P: ArrayLike | None = None,
    qa: ArrayLike | None = None,
    complexity: ModelComplexity = FULL,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The operating point of :func:`linearize`: the rest state of a pose.

    Parameters
    ----------
    params : RobotParameters
    P : array_like, shape (2,), optional
        Tcp position in {b} [m] (elbow-up inverse kinematics).
    qa : array_like, shape (2,), optional
        Arm angles [rad]. Give ``P`` or ``qa``, not both; neither is the start of path A,
        ``P = (1.25, 0.70)``.
    complexity : ModelComplexity
        Model-complexity switches (gravity off: no holding torque, the sensor reads no gravity).

    Returns
    -------
    x0 : ndarray, shape (8,)
        State ``(q, q') = (q0, 0)``, arm side [rad, rad/s].
    um0 : ndarray, shape (2,)
        Holding motor torques, motor side [N m].
    y0 : ndarray, shape (4,)
        Outputs ``(qm1, qm2, acc_xs, acc_zs)`` at rest [rad, m/s^2].

    Raises
    ------
    ParameterError
        Both ``P`` and ``qa`` given, or one of them is not a finite pair.
    WorkspaceError
        ``P`` is out of reach.
    """
    params = complexity.apply(params)
    qa0 = _pose(params, P, qa)
    q0, um0 = dynamics.static_equilibrium(qa0, params)
    x0 = np.concatenate((q0, np.zeros(4)))
    phi = qa0[0] + qa0[1]
    acc0 = rotation(phi) @ np.array([0.0, params.g])
    y0 = np.concatenate((np.asarray(params.eta) * q0[2:], acc0))
    return x0, um0, y0


def _gravity_slope(qa: np.ndarray, params: RobotParameters) -> np.ndarray:
    """``dG_a/dqa`` (2x2, symmetric: gravity has a potential)."""
    m1, m2 = params.m
    xi1, xi2 = params.xi
    l1, g = params.l[0], params.g
    s12 = np.sin(qa[0] + qa[1])
    off = g * m2 * xi2 * s12
    g11 = -g * (m1 * xi1 + m2 * l1) * np.cos(qa[0]) + off
    return np.array([[g11, off], [off, off]])


def _matrices(
    params: RobotParameters, q0: np.ndarray, friction: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` at the rest state ``q0`` (``params`` with the complexity applied)."""
    qa0 = q0[:2]
    eta = np.asarray(params.eta)
    # Stiffness dG/dq + dT/dq and damping D + dF/dq' (arm side, 4x4).
    k = dynamics.spring_stiffness(q0[:2] - q0[2:], params)
    K = np.diag(k)
    stiffness = np.block([[_gravity_slope(qa0, params) + K, -K], [-K, K]])
    Dd = np.diag(np.asarray(params.d))
    # d f_m / d qm' at 0 is eta (f_d + f_c alpha) (sech(0) = 1, mu_k + (1 - mu_k) = 1); with
    # qm' = eta q', the slope of F in q' is eta^2 (f_d + f_c alpha).
    slope = np.asarray(params.f_d)
    if friction == "full":
        slope = slope + np.asarray(params.f_c) * np.asarray(params.alpha)
    damping = np.block([[Dd, -Dd], [-Dd, Dd + np.diag(eta**2 * slope)]])
    Minv = np.linalg.inv(dynamics.mass_matrix(q0, params))
    Bq = np.zeros((4, 2))
    Bq[2:, :] = np.diag(eta)

    A = np.zeros((8, 8))
    A[:4, 4:] = np.eye(4)
    A[4:, :4] = -Minv @ stiffness
    A[4:, 4:] = -Minv @ damping
    B = np.zeros((8, 2))
    B[4:, :] = Minv @ Bq

    # Outputs. qm = eta q[2:4]. acc = R(phi) (J qa'' + J' qa' + (0, g)): at rest qa'' = 0 and
    # qa' = 0, so d acc = R J d qa'' + dR/dphi (0, g) dphi, with d qa'' = rows 4, 5 of (A, B).
    C = np.zeros((4, 8))
    C[0, 2], C[1, 3] = eta
    RJ = rotation(qa0[0] + qa0[1]) @ kinematics.jacobian(qa0, params)
    C[2:, :] = RJ @ A[4:6, :]
    phi = qa0[0] + qa0[1]
    d_gravity = params.g * np.array([-np.cos(phi), -np.sin(phi)])  # dR/dphi (0, g)
    C[2:, 0] += d_gravity
    C[2:, 1] += d_gravity
    D = np.zeros((4, 2))
    D[2:, :] = RJ @ B[4:6, :]  # zero: motor torques reach qa'' only through the springs
    return A, B, C, D


def linearize(
    params: RobotParameters,
    *,
    P: ArrayLike | None = None,
    qa: ArrayLike | None = None,
    friction: str = "viscous",
    complexity: ModelComplexity = FULL,
) -> control.StateSpace:
    """The flexible-joint model linearised at the static equilibrium of a pose.

    Parameters
    ----------
    params : RobotParameters
    P : array_like, shape (2,), optional
        Tcp position in {b} [m] (elbow-up inverse kinematics).
    qa : array_like, shape (2,), optional
        Arm angles [rad]. Give ``P`` or ``qa``, not both; neither is the start of path A,
        ``P = (1.25, 0.70)``.
    friction : {"viscous", "full"}
        ``"viscous"`` keeps only the viscous motor friction ``f_d``; ``"full"`` keeps the full
        slope at zero speed, ``f_d + f_c alpha`` (motor side), which the Coulomb term
        dominates.
    complexity : ModelComplexity
        Model-complexity switches, as in :func:`flexarm.dynamics.forward_dynamics`.

    Returns
    -------
    control.StateSpace
        Continuous-time system in deviations from :func:`equilibrium`: 8 states
        ``qa1, qa2, qm1/eta1, qm2/eta2`` (arm side) and their rates (``..._dot``), inputs
        ``um1, um2`` (motor side [N m]), outputs ``qm1, qm2`` (motor side [rad]) and
        ``acc_xs, acc_zs`` (nominal sensor, specific force in {s} [m/s^2]).

    Raises
    ------
    ParameterError
        An unknown ``friction``, both ``P`` and ``qa`` given, or a malformed pose.
    WorkspaceError
        ``P`` is out of reach.
    """
    if friction not in FRICTION_MODES:
        raise ParameterError(
            f"friction = {shown(friction)}: accepted: {', '.join(map(repr, FRICTION_MODES))}"
        )
    x0, _, _ = equilibrium(params, P=P, qa=qa, complexity=complexity)
    A, B, C, D = _matrices(complexity.apply(params), x0[:4], friction)

    import control  # lazily: python-control is slow to import

    return control.ss(
        A, B, C, D,
        states=list(STATE_NAMES), inputs=list(INPUT_NAMES), outputs=list(OUTPUT_NAMES),
        name="flexarm",
    )

"""Kinematics of the two-link arm (docs/model.md section 2).

All functions take arm angles ``qa`` of shape ``(..., 2)`` [rad] (any leading batch
dimensions) and return arrays with the same leading dimensions. Link 1 points along
``(sin qa1, cos qa1)`` (straight up at ``qa1 = 0``), link 2 along
``(cos(qa1 + qa2), -sin(qa1 + qa2))`` (horizontal forward at ``qa = 0``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .errors import ParameterError, WorkspaceError, shown
from .parameters import RobotParameters

__all__ = ["forward", "jacobian", "jdot_qadot", "inverse", "reach"]

#: Points this close to the edge of the annulus (relative to l1 + l2) count as on it: the
#: inverse kinematics clamps them rather than refusing a point that round-off put outside.
_EDGE_TOLERANCE = 1e-12


def forward(qa: ArrayLike, params: RobotParameters) -> np.ndarray:
    """Tcp position ``P = (x, z)`` in the base frame {b}.

    Parameters
    ----------
    qa : array_like, shape (..., 2)
        Arm angles [rad].
    params : RobotParameters
        Uses the link lengths ``l``.

    Returns
    -------
    ndarray, shape (..., 2)
        Tcp position ``(x, z)`` [m].
    """
    qa = _as_angles(qa)
    l1, l2 = params.l
    q1, q12 = qa[..., 0], qa[..., 0] + qa[..., 1]
    x = l1 * np.sin(q1) + l2 * np.cos(q12)
    z = l1 * np.cos(q1) - l2 * np.sin(q12)
    return np.stack((x, z), axis=-1)


def jacobian(qa: ArrayLike, params: RobotParameters) -> np.ndarray:
    """Jacobian ``J = dP/dqa``.

    Parameters
    ----------
    qa : array_like, shape (..., 2)
        Arm angles [rad].

    Returns
    -------
    ndarray, shape (..., 2, 2)
        ``J[..., i, j] = dP_i / dqa_j`` [m/rad].
    """
    qa = np.asarray(qa, dtype=float)
    l1, l2 = params.l
    q1, q12 = qa[..., 0], qa[..., 0] + qa[..., 1]
    s1, c1, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q12), np.cos(q12)
    row_x = np.stack((l1 * c1 - l2 * s12, -l2 * s12), axis=-1)
    row_z = np.stack((-l1 * s1 - l2 * c12, -l2 * c12), axis=-1)
    return np.stack((row_x, row_z), axis=-2)


def jdot_qadot(qa: ArrayLike, qa_dot: ArrayLike, params: RobotParameters) -> np.ndarray:
    """The velocity term ``J'(qa, qa') qa'`` of the tcp acceleration ``P'' = J qa'' + J' qa'``.

    Parameters
    ----------
    qa, qa_dot : array_like, shape (..., 2)
        Arm angles [rad] and rates [rad/s].

    Returns
    -------
    ndarray, shape (..., 2)
        [m/s^2].
    """
    qa = np.asarray(qa, dtype=float)
    qa_dot = np.asarray(qa_dot, dtype=float)
    l1, l2 = params.l
    q1, q12 = qa[..., 0], qa[..., 0] + qa[..., 1]
    w1, w12 = qa_dot[..., 0] ** 2, (qa_dot[..., 0] + qa_dot[..., 1]) ** 2
    x = -l1 * np.sin(q1) * w1 - l2 * np.cos(q12) * w12
    z = -l1 * np.cos(q1) * w1 + l2 * np.sin(q12) * w12
    return np.stack((x, z), axis=-1)


def reach(params: RobotParameters) -> tuple[float, float]:
    """Inner and outer radius ``(|l1 - l2|, l1 + l2)`` of the reachable annulus [m]."""
    l1, l2 = params.l
    return abs(l1 - l2), l1 + l2


def inverse(
    P: ArrayLike, params: RobotParameters, elbow: Literal["up", "down"] = "up"
) -> np.ndarray:
    """Arm angles that put the tcp at ``P`` (closed form, docs/model.md section 2).

    Parameters
    ----------
    P : array_like, shape (..., 2)
        Tcp positions ``(x, z)`` in {b} [m].
    params : RobotParameters
        Uses the link lengths ``l``.
    elbow : {"up", "down"}
        Which of the two solutions; ``qa = 0`` is elbow-up.

    Returns
    -------
    ndarray, shape (..., 2)
        Arm angles [rad].

    Raises
    ------
    WorkspaceError
        A point lies outside the annulus ``|l1 - l2| <= |P| <= l1 + l2`` (the message names
        the first such point and its index).
    """
    if elbow not in ("up", "down"):
        raise ParameterError(f"elbow = {shown(elbow)}: must be 'up' or 'down'")
    P = np.asarray(P, dtype=float)
    if P.shape[-1:] != (2,):
        raise ParameterError(f"P must have shape (..., 2), got {P.shape}")
    l1, l2 = params.l
    x, z = P[..., 0], P[..., 1]
    lp2 = x * x + z * z
    lp = np.sqrt(lp2)
    inner, outer = reach(params)
    tol = _EDGE_TOLERANCE * outer
    bad = ~np.isfinite(lp) | (lp > outer + tol) | (lp < inner - tol) | (lp == 0.0)
    if np.any(bad):
        index = tuple(int(i) for i in np.unravel_index(np.argmax(bad), bad.shape)) if bad.ndim else ()
        px, pz = P[index]
        where = f" (sample {index[0] if len(index) == 1 else index})" if index else ""
        raise WorkspaceError(
            f"point P = ({px:.6g}, {pz:.6g}) m{where} is out of reach: its distance "
            f"{np.hypot(px, pz):.6g} m from the base is outside [{inner:.6g}, {outer:.6g}] m"
        )
    sign = 1.0 if elbow == "up" else -1.0
    s2 = np.clip((l1 * l1 + l2 * l2 - lp2) / (2.0 * l1 * l2), -1.0, 1.0)
    qa2 = np.arctan2(s2, sign * np.sqrt(1.0 - s2 * s2))
    cg = np.clip((l1 * l1 + lp2 - l2 * l2) / (2.0 * l1 * lp), -1.0, 1.0)
    gam = np.arctan2(sign * np.sqrt(1.0 - cg * cg), cg)
    qa1 = np.pi / 2 - gam - np.arctan2(z, x)
    return np.stack((qa1, qa2), axis=-1)


def _as_angles(qa: ArrayLike) -> np.ndarray:
    # Jets (exact time derivatives, see flexarm._jet) pass through untouched.
    return qa if hasattr(qa, "sin_cos") else np.asarray(qa, dtype=float)

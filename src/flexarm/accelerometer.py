"""The accelerometer on link 2 (docs/model.md section 4).

Its frame {s} has ``x_s`` along link 2 and ``z_s`` perpendicular; with ``phi = qa1 + qa2`` the
rotation from {b} to {s} is ``R(qa) = [[cos phi, -sin phi], [sin phi, cos phi]]``. It measures
specific force, ``acc = R(qa) (P'' + G_b)`` with ``G_b = (0, g)``, so at rest at ``qa = 0`` it
reads ``(0, +g)``. Drift and noise are measurement effects (:mod:`flexarm.effects`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from . import kinematics
from .errors import ParameterError, shown
from .parameters import RobotParameters, real_number

__all__ = ["Mounting", "rotation", "specific_force"]


@dataclass(frozen=True)
class Mounting:
    """Where the sensor really is, relative to its nominal place (a calibration error).

    Attributes
    ----------
    r : (float, float)
        Position offset ``(rx, rz)`` of the sensor from the tcp, in {s} [m].
    dphi : float
        Orientation offset about the y axis, in the same sense as ``phi`` [rad].
    """

    r: tuple[float, float] = (0.0, 0.0)
    dphi: float = 0.0

    def __post_init__(self) -> None:
        try:
            if len(self.r) != 2:
                raise TypeError
            r = (real_number(self.r[0], "Mounting.r[x]"), real_number(self.r[1], "Mounting.r[z]"))
        except (TypeError, IndexError):
            raise ParameterError(f"Mounting.r = {shown(self.r)}: must be a pair (rx, rz) in m") from None
        object.__setattr__(self, "r", r)
        object.__setattr__(self, "dphi", real_number(self.dphi, "Mounting.dphi"))
        for name, v in (("r[x]", r[0]), ("r[z]", r[1]), ("dphi", self.dphi)):
            if not math.isfinite(v):
                raise ParameterError(f"Mounting.{name} = {shown(v)}: must be finite")


def rotation(phi: ArrayLike) -> np.ndarray:
    """Rotation matrix from {b} to a frame turned by ``phi`` [rad]; shape ``(..., 2, 2)``."""
    phi = np.asarray(phi, dtype=float)
    c, s = np.cos(phi), np.sin(phi)
    return np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)


def specific_force(
    qa: ArrayLike,
    qa_dot: ArrayLike,
    qa_ddot: ArrayLike,
    params: RobotParameters,
    mounting: Mounting | None = None,
) -> np.ndarray:
    """Noise- and drift-free accelerometer reading (specific force in {s}).

    Parameters
    ----------
    qa, qa_dot, qa_ddot : array_like, shape (..., 2)
        Arm angles [rad], rates [rad/s] and accelerations [rad/s^2].
    params : RobotParameters
        Uses the link lengths and ``g``.
    mounting : Mounting or (r, dphi), optional
        The sensor's true mounting: position offset ``r = (rx, rz)`` in {s} [m] and orientation
        offset ``dphi`` [rad]; ``None`` is the nominal one (at the tcp, aligned with link 2).

    Returns
    -------
    ndarray, shape (..., 2)
        ``(acc_xs, acc_zs)`` [m/s^2].
    """
    qa, qa_dot, qa_ddot = (np.asarray(v, dtype=float) for v in (qa, qa_dot, qa_ddot))
    mounting = _as_mounting(mounting)
    J = kinematics.jacobian(qa, params)
    a = np.einsum("...ij,...j->...i", J, qa_ddot) + kinematics.jdot_qadot(qa, qa_dot, params)
    phi = qa[..., 0] + qa[..., 1]
    if mounting is not None and mounting.r != (0.0, 0.0):
        # Sensor point P + R(phi)^T r; its acceleration adds the tangential term
        # phi'' dR^T/dphi r and the centripetal term -phi'^2 R^T r.
        r = np.asarray(mounting.r)
        c, s = np.cos(phi), np.sin(phi)
        w = qa_dot[..., 0] + qa_dot[..., 1]
        alpha = qa_ddot[..., 0] + qa_ddot[..., 1]
        rt = np.stack((c * r[0] + s * r[1], -s * r[0] + c * r[1]), -1)  # R^T r
        drt = np.stack((-s * r[0] + c * r[1], -c * r[0] - s * r[1]), -1)  # dR^T/dphi r
        a = a + alpha[..., None] * drt - (w**2)[..., None] * rt
    a = a + np.array([0.0, params.g])
    if mounting is not None:
        phi = phi + mounting.dphi
    return np.einsum("...ij,...j->...i", rotation(phi), a)


def _as_mounting(mounting: Mounting | tuple | dict | None) -> Mounting | None:
    """A :class:`Mounting` from itself, a pair ``(r, dphi)`` or a dict of its fields."""
    if mounting is None or isinstance(mounting, Mounting):
        return mounting
    try:
        if isinstance(mounting, dict):
            return Mounting(**mounting)
        r, dphi = mounting
    except (TypeError, ValueError):
        raise ParameterError(
            f"mounting = {shown(mounting)}: must be a Mounting, a pair (r, dphi) or a dict with keys r, dphi"
        ) from None
    return Mounting(r=r, dphi=dphi)


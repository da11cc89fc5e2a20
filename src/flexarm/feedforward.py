"""Motor reference and feed-forward torque: the inverse of the flexible model (docs/model.md section 7).

From the arm-angle reference and its four derivatives, with the feed-forward's own parameter
set (which differs from the robot's under model errors):

1. ``tau_arm = M_a(qa) qa'' + C_a(qa, qa') + G_a(qa)`` and its first two time derivatives
   (exact: Taylor polynomials, compiled, :func:`flexarm._kernel.arm_torque_derivatives`; or
   through the Taylor jets of :mod:`flexarm._jet`, the readable reference);
2. the deflection from ``tau_s(dq) + d dq' = -tau_arm``: for a damped joint a stable
   first-order ODE started from the static solution, with ``dq''`` from differentiating it
   (compiled, :func:`flexarm._kernel.deflection_ode`); for an undamped joint ``dq = tau_s^{-1}(-tau_arm)``
   and its derivatives;
3. ``qm_ref = eta (qa - dq)``;
4. ``tau_ffw = jm eta (qa'' - dq'') + tau_arm / eta + f_m(qm_ref') / eta``
   (3 and 4 compiled in one pass, :func:`flexarm._kernel.motor_reference`, or in NumPy).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from . import _kernel, dynamics
from ._jet import Jet
from .parameters import RobotParameters
from .paths import PathSample

__all__ = ["FeedForward", "feedforward", "ode_substeps"]

#: Largest RK4 step of the deflection ODE in units of its fastest time constant d / k_high (5
#: steps per 1 ms sample nominally). The feed-forward torque takes dq'' from the ODE, which
#: multiplies the deflection's error by (k / d)^2 ~ 1e6 /s^2, so the closed loop feels the step:
#: against a feed-forward of 80 steps per sample, the tcp of ideal, sim1 and sim2 on A-D and on a
#: short path near the speed limit moved by at most 9.8 nm at 0.2, 24.5 nm at 0.25, 81 nm at
#: 1/3 and 442 nm at 0.5 (2026-12-22). At 0.2 it is 1 % of the closed loop's 1 um budget.
_ODE_STEP_PER_TIME_CONSTANT = 0.2


@dataclass(frozen=True)
class FeedForward:
    """Motor reference and feed-forward torque at every sample.

    Attributes
    ----------
    qm_ref, qm_ref_dot : ndarray, shape (n, 2)
        Motor angle reference [rad] and rate [rad/s], motor side.
    tau_ffw : ndarray, shape (n, 2)
        Feed-forward motor torque [N m], motor side.
    dq : ndarray, shape (3, n, 2)
        The predicted spring deflection and its first two derivatives [rad/s^k].
    tau_arm : ndarray, shape (n, 2)
        Arm torque of the rigid arm along the reference [N m], arm side.
    """

    qm_ref: np.ndarray
    qm_ref_dot: np.ndarray
    tau_ffw: np.ndarray
    dq: np.ndarray
    tau_arm: np.ndarray


def ode_substeps(ts: float, params: RobotParameters) -> int:
    """RK4 steps per sample period ``ts`` [s] of the deflection ODE of the damped joints (at least 1).

    Raises
    ------
    ParameterError
        More than :data:`flexarm.simulation.MAX_SUBSTEPS` (names the rate ``k_high / d``).
    """
    from .simulation import step_count

    rates = [params.k_high[i] / params.d[i] for i in range(2) if params.d[i] > 0.0]
    rate = max(rates, default=0.0)
    return step_count(ts * rate / _ODE_STEP_PER_TIME_CONSTANT,
                      lambda: f"the feed-forward's deflection ODE, of rate k_high / d = {rate:.3g} 1/s "
                      f"(k_high = [{params.k_high[0]:.3g}, {params.k_high[1]:.3g}] N m/rad, "
                      f"d = [{params.d[0]:.3g}, {params.d[1]:.3g}] N m s/rad), at Ts = {ts:g} s,")


def feedforward(
    sample: PathSample,
    params: RobotParameters,
    ts: float,
    *,
    engine: Literal["compiled", "reference"] = "compiled",
) -> FeedForward:
    """Motor reference and feed-forward torque for a sampled path.

    Parameters
    ----------
    sample : PathSample
        The reference ``qa`` and its derivatives up to order 4 (``sample.qa``, shape (5, n, 2)).
    params : RobotParameters
        The feed-forward's model of the robot (model-complexity switches already applied).
    ts : float
        Sample period [s].
    engine : {"compiled", "reference"}
        The arm torque's derivatives (step 1) and steps 3-4 compiled, or by the readable model
        functions and NumPy; equal to round-off.
    """
    p = _kernel.pack_robot(params)
    if engine == "compiled":
        tau, tau_d, tau_dd = _kernel.arm_torque_derivatives(np.ascontiguousarray(sample.qa), p)
    else:
        qa = Jet.from_derivatives(sample.qa)
        qa_d = qa.diff()
        tau_jet = dynamics.arm_torque(qa.truncate(2), qa_d.truncate(2), qa_d.diff().truncate(2), params)
        tau, tau_d, tau_dd = tau_jet.derivatives()

    damped = np.asarray(params.d) > 0.0
    if damped.any():
        dq = _kernel.deflection_ode(tau, tau_d, p, ts, ode_substeps(ts, params))  # the undamped columns zero
    else:
        dq = np.empty((3,) + tau.shape)
    if not damped.all():
        y = dynamics.tau_s_inverse(-tau, params)
        k = dynamics.spring_stiffness(y, params)
        curvature = dynamics.spring_curvature(y, params)
        y_d = -tau_d / k
        y_dd = -(tau_dd + curvature * y_d**2) / k
        for i in np.flatnonzero(~damped):
            dq[0][:, i], dq[1][:, i], dq[2][:, i] = y[:, i], y_d[:, i], y_dd[:, i]

    if engine == "compiled":  # steps 3 and 4 in one pass, the same operations
        qm_ref, qm_ref_dot, tau_ffw = _kernel.motor_reference(sample.qa, dq, tau, p)
        return FeedForward(qm_ref, qm_ref_dot, tau_ffw, dq, tau)
    eta = np.asarray(params.eta)
    qm_ref = eta * (sample.qa[0] - dq[0])
    qm_ref_dot = eta * (sample.qa[1] - dq[1])
    f_m = dynamics.motor_friction(qm_ref_dot, params)
    tau_ffw = np.asarray(params.jm) * eta * (sample.qa[2] - dq[2]) + tau / eta + f_m / eta
    return FeedForward(qm_ref, qm_ref_dot, tau_ffw, dq, tau)

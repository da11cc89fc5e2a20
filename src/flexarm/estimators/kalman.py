"""Extended Kalman filters on the controller's flexible-joint model, and their RTS smoother.

One compiled filter (:func:`run_filter`) serves every built-in: the robot's flexible dynamics
``x = (q, q')`` with the commanded torques as input and the motor angles and the accelerometer as
measurements, plus optional blocks of states (:class:`Layout`) that learn what the nominal model
gets wrong about the sensors and the actuators:

- ``offset``: the accelerometer offset ``b`` in {s} (a random walk: the drift delta_s, and a
  drift that drifts);
- ``mounting``: the accelerometer's mounting error ``(dphi, rx, rz)`` (docs/model.md section 4);
- ``resolver``: the resolver ripple, as unknown coefficients of ``sin qm, cos qm, sin 2 qm,
  cos 2 qm`` per joint (the harmonics of docs/model.md section 5, amplitudes and phases learnt);
- ``disturbance``: a motor-torque disturbance per joint (a random walk: the torque ripple where
  the motor turns slowly, friction the model gets wrong).

The built-ins: :func:`ekf` (no extra states), :func:`ekf_bias` (offset only, nearly constant),
:func:`ekf_cal` (all four blocks: the calibrating filter) and :func:`rts_cal` (its
Rauch-Tung-Striebel smoother, offline). The learners of :mod:`flexarm.estimators.learners` run
the same filter on a fitted model.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .. import dynamics, kinematics
from .. import _kernel
from ..effects import ResolverRipple, TorqueRipple
from ..errors import EstimatorError, ParameterError, shown
from ..parameters import RobotParameters
from .interface import Estimate, EstimatorInput

__all__ = [
    "EkfNoise",
    "ekf_noise",
    "Layout",
    "FilterResult",
    "run_filter",
    "tcp_covariance",
    "ekf",
    "ekf_bias",
    "ekf_states",
    "ekf_cal",
    "rts_cal",
    "PLAIN",
    "BIAS",
    "CALIBRATING",
]


@dataclass(frozen=True)
class EkfNoise:
    """Noise and prior settings of the filters, all derived from docs/model.md section 9 (see :func:`ekf_noise`).

    Attributes
    ----------
    r_qm : float
        Variance of a measured motor angle [rad^2, motor side]: the white noise, plus the
        resolver ripple's power where the filter does not model the ripple.
    r_acc : float
        Variance of an accelerometer axis [(m/s^2)^2].
    torque_const : float
        Variance of the unknown motor-torque error that does not scale with the load [(N m)^2].
    torque_rel : float
        Variance of the load-proportional part, relative to the commanded torque squared [-].
    arm_torque : float
        Variance of an unmodelled link-side torque per joint [(N m)^2, arm side].
    p0_arm : float
        Initial variance of each arm angle [rad^2].
    p0_rate : float
        Initial variance of each rate [(rad/s)^2].
    p0_bias : float
        Initial variance of each accelerometer-offset axis [(m/s^2)^2] (layout ``offset``).
    bias_rw : float
        Random-walk power spectral density of each offset axis [(m/s^2)^2/s] (``offset``).
    p0_dphi : float
        Initial variance of the mounting's orientation error [rad^2] (``mounting``).
    p0_r : float
        Initial variance of each component of the mounting's position error [m^2] (``mounting``).
    p0_resolver1, p0_resolver2 : float
        Initial variance of each coefficient of the resolver ripple's first and second
        harmonic [rad^2, motor side] (``resolver``).
    p0_disturbance : float
        Initial variance of each motor-torque disturbance [(N m)^2] (``disturbance``).
    disturbance_rw : float
        Its random-walk power spectral density [(N m)^2/s] (``disturbance``).
    """

    r_qm: float
    r_acc: float
    torque_const: float
    torque_rel: float
    arm_torque: float
    p0_arm: float
    p0_rate: float
    p0_bias: float = 0.2**2
    bias_rw: float = 0.005**2
    p0_dphi: float = 0.05**2
    p0_r: float = 0.01**2
    p0_resolver1: float = 2e-4**2 / 2.0
    p0_resolver2: float = 1e-4**2 / 2.0
    p0_disturbance: float = 0.1**2
    disturbance_rw: float = 0.01**2

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise EstimatorError(f"EkfNoise.{f.name} = {shown(v)}: must be a finite number >= 0")
        for name in ("r_qm", "r_acc", "p0_arm", "p0_rate"):
            if getattr(self, name) == 0.0:
                raise EstimatorError(f"EkfNoise.{name} = 0: must be > 0")


#: Unmodelled link-side torque [N m] (standard deviation, per joint) of the filters that report
#: no covariance (:func:`ekf`, :func:`ekf_bias`) and of the learners' fit, where the model may be
#: wrong: 0.1 % of the gravity load on joint 1 (~1000 N m on paths A-D). Through the arm
#: inertia (~160 kg m^2) it is an arm acceleration of ~0.006 rad/s^2, ~0.012 m/s^2 at the tcp:
#: about the accelerometer's noise level, so the filter leans on its model between samples but
#: follows the accelerometer where the two disagree persistently.
ARM_TORQUE_SIGMA = 1.0
#: Link-side torque [N m] (standard deviation, per joint) that the calibrating filters' model
#: leaves out on a record of its own family (the model right, the sensors' errors learnt: sim1,
#: sim3-sim5). Measured: from the true state at every sample of sim1 (seed 0), the filter's
#: prediction over the sample (the simulator's integrator on the controller's model, the
#: commanded torque plus the torque ripple's value at the sample held: what the filter's white
#: held motor torque stands for) against the true robot's, the link rates' difference times
#: the arm inertia over ``ts``: 0.0030, 0.0038, 0.0035, 0.0045 N m RMS on paths A-D (the larger
#: joint; 0.002-0.003 with the ripple's sample average held), the ripple's variation within the
#: sample reaching the arm through the spring. 0.005 N m covers the largest; the learners
#: estimate theirs from the record, no lower than this (:func:`flexarm.estimators.learners.fit_model`).
LINK_RESIDUAL_SIGMA = 0.005
#: Initial arm-angle standard deviation [rad]: 10 % of the ~1 mrad static deflection (the
#: model's equilibrium may differ from the robot's by its stiffness error).
P0_ARM_SIGMA = 1e-4
#: Initial rate standard deviation [rad/s]: the robot starts at rest (tiny, for conditioning).
P0_RATE_SIGMA = 1e-5
#: Initial standard deviation of each accelerometer-offset axis [m/s^2]: the largest drift
#: delta_s that docs/model.md section 10 considers (sim4, 0.2 m/s^2 per axis). The prior mean is
#: the nominal drift ``inp.drift`` = (0, 0).
P0_BIAS_SIGMA = 0.2
#: Random-walk density of each offset axis of :func:`ekf_bias` [m/s^2 / sqrt(s)]. The drift of
#: docs/model.md section 4 is a constant, so the walk only keeps the filter from freezing its
#: estimate: over a run of paths A-D (~3.3 s) it lets the offset move by 0.005 * sqrt(3.3) ~
#: 0.009 m/s^2 (one sigma), 5 % of the largest drift and under half the accelerometer's
#: per-sample noise (0.02 m/s^2); after the first ~0.1 s the estimate is held by the data's
#: average, not by the walk.
BIAS_RW_SIGMA = 0.005
#: Random-walk density of each offset axis of the calibrating filters [m/s^2 / sqrt(s)]: the
#: offset may wander (a drift that drifts, :class:`flexarm.effects.DriftWalk`) by 0.036 m/s^2
#: over 3.3 s (one sigma). Measured with :func:`rts_cal` on seeds 0-9, paths A-D (mean RMSE):
#: on sim4's constant drift 0.697, 0.692 and 0.762 um with 0.005, 0.02 and 0.05; on sim5's walk
#: (0.05 m/s^2/sqrt(s)) 1.36, 0.97 and 0.88 um, mean NEES 5.1, 2.2 and 1.4. 0.02 keeps the
#: constant case's accuracy and an honest covariance on both (docs/estimators.md).
DRIFT_RW_SIGMA = 0.02
#: Initial standard deviation of the mounting's orientation error [rad]: ~3 degrees (sim2-sim4
#: have 2 degrees). Prior mean: the nominal mounting ``inp.mounting``.
P0_DPHI_SIGMA = 0.05
#: Initial standard deviation of each component of the mounting's position error [m]: 1 cm
#: (sim2-sim4 have 4 and 5 mm).
P0_R_SIGMA = 0.01
#: Initial standard deviation of each motor-torque disturbance [N m, motor side]: 3 times the
#: torque ripple's largest value at rest (sum A_t + A_c |tau_m| ~ 0.035 + 0.1 at 10 N m), a
#: fifth of the Coulomb friction f_c (a friction model error of 20 % at low speed).
P0_DISTURBANCE_SIGMA = 0.1
#: Random-walk density of each motor-torque disturbance [N m / sqrt(s)]: it may change by
#: 0.01 N m in a second, a quarter of the ripple's size, so it follows the ripple only where the
#: motor turns slowly and leaves the fast ripple to the white torque noise. Measured with
#: :func:`rts_cal` on sim1, seeds 0-9, paths A-D: 0.758, 0.691 and 0.598 um mean RMSE with
#: 0.003, 0.01 and 0.03, mean NEES 1.39, 1.18 and 0.96: a faster walk helps the estimate but
#: its covariance turns pessimistic.
DISTURBANCE_RW_SIGMA = 0.01


def ekf_noise(inp: EstimatorInput, *, calibrating: bool = False) -> EkfNoise:
    """The filters' noise settings, from the nominal effect levels of docs/model.md section 9 (never the scenario's).

    - ``r_qm = sigma_qm^2 + (A_r1^2 + A_r2^2) / 2``: white noise plus the resolver ripple
      (docs/model.md section 9 amplitudes) treated as an uncorrelated error of the same power
      (its phase is unknown to the filter): (5e-5)^2 + (4e-8 + 1e-8)/2 = 2.75e-8 rad^2
      (1.7e-4 rad). With ``calibrating`` (the filter models the ripple), ``sigma_qm^2`` alone.
    - ``r_acc = sigma_acc^2`` = 4e-4 (m/s^2)^2.
    - Motor torque error (the ripple, unknown to the filter): the power of the load-independent
      harmonics ``sum A_t^2 / 2`` = 2.6e-4 (N m)^2, plus the load-proportional term
      ``(A_c tau_m)^2 / 2`` with the current commanded torque (95 % of the power at 10 N m).
      Modelled as a torque that takes a new independent value each sample, held over it, at
      every motor speed: an overstatement (the load-dependent term, of order C = 3, turns at
      most ~1 rad per sample on paths A-D, so successive samples are correlated, and at rest
      it is a constant), which makes the calibrating filters' covariance pessimistic on sim1;
      the speed-dependent intensities derived from the ripple's sample average were measured
      and not adopted (docs/estimators.md, the filters' model).
    - Unmodelled link torque per joint: :data:`ARM_TORQUE_SIGMA`^2 (a model error's allowance),
      or with ``calibrating`` :data:`LINK_RESIDUAL_SIGMA`^2, what the model leaves out where it
      is right (see their notes).
    - Initial state: static equilibrium of ``qa_ref[0]`` on the model, at rest; variances
      :data:`P0_ARM_SIGMA`^2 on the arm angles, ``r_qm / eta^2`` on the motor coordinates,
      :data:`P0_RATE_SIGMA`^2 on the rates.
    - Offset: initial variance :data:`P0_BIAS_SIGMA`^2, random-walk density
      :data:`BIAS_RW_SIGMA`^2, or :data:`DRIFT_RW_SIGMA`^2 with ``calibrating``.
    - Resolver ripple (``calibrating``): the coefficients of each harmonic of amplitude ``A``
      (docs/model.md section 9: A_r1, A_r2) and unknown phase have prior mean 0 and variance
      ``A^2 / 2`` each, so that the prior of the ripple at any angle has the power
      ``(A_r1^2 + A_r2^2) / 2`` that the plain filter adds to ``r_qm``.
    - Mounting, motor-torque disturbance: :data:`P0_DPHI_SIGMA`, :data:`P0_R_SIGMA`,
      :data:`P0_DISTURBANCE_SIGMA`, :data:`DISTURBANCE_RW_SIGMA` (see their notes).
    """
    ripple, resolver, noise = TorqueRipple(), ResolverRipple(), inp.noise
    r_qm = noise.sigma_qm**2
    if not calibrating:
        r_qm += (resolver.A_r1**2 + resolver.A_r2**2) / 2.0
    return EkfNoise(
        r_qm=r_qm,
        r_acc=noise.sigma_acc**2,
        torque_const=sum(a * a for a in ripple.A_t) / 2.0,
        torque_rel=ripple.A_c**2 / 2.0,
        arm_torque=(LINK_RESIDUAL_SIGMA if calibrating else ARM_TORQUE_SIGMA) ** 2,
        p0_arm=P0_ARM_SIGMA**2,
        p0_rate=P0_RATE_SIGMA**2,
        p0_bias=P0_BIAS_SIGMA**2,
        bias_rw=(DRIFT_RW_SIGMA if calibrating else BIAS_RW_SIGMA) ** 2,
        p0_dphi=P0_DPHI_SIGMA**2,
        p0_r=P0_R_SIGMA**2,
        p0_resolver1=resolver.A_r1**2 / 2.0,
        p0_resolver2=resolver.A_r2**2 / 2.0,
        p0_disturbance=P0_DISTURBANCE_SIGMA**2,
        disturbance_rw=DISTURBANCE_RW_SIGMA**2,
    )


@dataclass(frozen=True)
class Layout:
    """The blocks of a filter's state vector, after the robot's ``(q, q')`` (8 states), in this order.

    Attributes
    ----------
    disturbance : bool
        A motor-torque disturbance per joint [N m] (2 states, random walk; they enter the dynamics).
    offset : bool
        The accelerometer offset ``(b_xs, b_zs)`` in {s} [m/s^2] (2 states, random walk).
    mounting : bool
        The accelerometer's mounting error ``(dphi [rad], rx [m], rz [m])`` (3 constant states).
    resolver : bool
        The resolver ripple of each joint as the coefficients of ``sin qm, cos qm, sin 2 qm,
        cos 2 qm`` [rad, motor side] (8 constant states).
    """

    disturbance: bool = False
    offset: bool = False
    mounting: bool = False
    resolver: bool = False

    def indices(self) -> tuple[int, int, int, int, int]:
        """``(nx, idm, ib, im, ir)``: the state count and each block's first index (-1: absent)."""
        nx, out = 8, []
        for on, size in ((self.disturbance, 2), (self.offset, 2), (self.mounting, 3), (self.resolver, 8)):
            out.append(nx if on else -1)
            nx += size if on else 0
        return (nx, *out)

    def names(self) -> tuple[str, ...]:
        """The name of every state, in order."""
        names = ["qa1", "qa2", "qm1/eta1", "qm2/eta2", "qa1'", "qa2'", "qm1'/eta1", "qm2'/eta2"]
        if self.disturbance:
            names += ["tau_d1", "tau_d2"]
        if self.offset:
            names += ["b_xs", "b_zs"]
        if self.mounting:
            names += ["dphi", "rx", "rz"]
        if self.resolver:
            names += [f"{h}{k}_{j}" for j in (1, 2) for k in ("", "2") for h in ("sin", "cos")]
        return tuple(names)


#: The plain filter (:func:`ekf`), the offset filter (:func:`ekf_bias`) and the calibrating one
#: (:func:`ekf_cal`).
PLAIN = Layout()
BIAS = Layout(offset=True)
CALIBRATING = Layout(disturbance=True, offset=True, mounting=True, resolver=True)


@dataclass(frozen=True)
class FilterResult:
    """What :func:`run_filter` returns.

    Attributes
    ----------
    layout : Layout
        The state vector's blocks (:meth:`Layout.names` names every state).
    x : ndarray, shape (n, nx)
        Filtered (posterior) or smoothed states at every sample.
    P : ndarray, shape (n, nx, nx), or None
        Their covariances (with ``covariance`` or ``smooth``).
    white : ndarray, shape (n, 4)
        The filter's innovations (qm1, qm2, acc_xs, acc_zs) divided by their predicted standard
        deviation: white and of unit variance where the filter's model is right.
    logdet : float
        Sum of the logarithms of the innovation variances: ``(sum(white**2) + logdet) / 2`` is
        the negative log-likelihood of the data, up to a constant.
    score_cov : ndarray, shape (p, p), or None
        With ``score_jacobian`` (:func:`run_filter`): the covariance of the score
        ``sum J^T white`` under fresh measurement noise of the filter's ``R`` (first order).
    """

    layout: Layout
    x: np.ndarray
    P: np.ndarray | None
    white: np.ndarray
    logdet: float
    score_cov: np.ndarray | None = None

    @property
    def nll(self) -> float:
        """Negative log-likelihood of the measurements under the filter's model (up to a constant)."""
        return 0.5 * (float(np.sum(self.white**2)) + self.logdet)


def _readonly(a: np.ndarray) -> np.ndarray:
    """``a`` (n, 2) as a C-contiguous, read-only float view (a copy only if it is not C-contiguous float).

    The filter's record inputs always have the same array type, so that the compiled filter has
    one signature whether an input comes frozen (:func:`~flexarm.estimators.estimator_input`) or
    writable (an edited one): a second would compile for seconds.
    """
    view = np.ascontiguousarray(a, dtype=float).view()
    view.flags.writeable = False
    return view


def run_filter(inp: EstimatorInput, layout: Layout = PLAIN, noise: EkfNoise | None = None, *,
               model: RobotParameters | None = None, x0: np.ndarray | None = None,
               covariance: bool = False, smooth: bool = False, score_jacobian: np.ndarray | None = None,
               name: str = "ekf") -> FilterResult:
    """Run the compiled extended Kalman filter (and, with ``smooth``, the RTS smoother) on a record.

    Parameters
    ----------
    inp : EstimatorInput
        The record.
    layout : Layout
        The extra state blocks.
    noise : EkfNoise, optional
        Noise and prior settings; default :func:`ekf_noise` (``calibrating`` when the layout
        models the resolver ripple).
    model : RobotParameters, optional
        The filter's model of the robot; default ``inp.model`` (the controller's).
    x0 : array_like, shape (nx,), optional
        Initial state; default the model's static equilibrium at ``qa_ref[0]`` at rest, the
        nominal drift ``inp.drift`` and mounting ``inp.mounting``, zero for the rest.
    covariance : bool
        Also return the posterior covariances (memory: 8 nx^2 bytes per sample).
    smooth : bool
        Return the fixed-interval smoothed states and covariances (the whole record is used for
        every sample; memory twice that of ``covariance``).
    score_jacobian : ndarray, shape (n, 4, p), optional
        The sensitivities of :attr:`FilterResult.white` to p parameters (a fit's Jacobian):
        the pass then also propagates what the measurement noise does to the score ``sum J^T
        white`` and returns its covariance (:attr:`FilterResult.score_cov`; the noise the
        filter assumes, drawn afresh, linearised about this pass: :func:`flexarm._kernel.filter_pass`).
    name : str
        The estimator's name, for messages.

    Raises
    ------
    EstimatorError
        A bad ``x0``, or the filter or smoother diverged (names the time).
    """
    from ..simulation import substeps

    model = inp.model if model is None else model
    nz = noise if noise is not None else ekf_noise(inp, calibrating=layout.resolver)
    nx, idm, ib, im, ir = layout.indices()
    eta, jm = np.asarray(model.eta), np.asarray(model.jm)
    if x0 is None:
        q0, _ = dynamics.static_equilibrium(inp.qa_ref[0], model)
        x0 = np.zeros(nx)
        x0[:4] = q0
        if ib >= 0:
            x0[ib : ib + 2] = inp.drift
        if im >= 0:
            x0[im : im + 3] = (inp.mounting.dphi, *inp.mounting.r)
    else:
        x0 = np.array(x0, dtype=float)
        if x0.shape != (nx,) or not np.all(np.isfinite(x0)):
            raise EstimatorError(
                f"{name}: x0 must be {nx} finite numbers ({', '.join(layout.names())}), got shape {x0.shape}"
            )
    p0 = np.zeros(nx)
    p0[:8] = [nz.p0_arm, nz.p0_arm, *(nz.r_qm / eta**2), *([nz.p0_rate] * 4)]
    for start, values in ((idm, [nz.p0_disturbance] * 2), (ib, [nz.p0_bias] * 2),
                          (im, [nz.p0_dphi, nz.p0_r, nz.p0_r]),
                          (ir, [nz.p0_resolver1] * 2 + [nz.p0_resolver2] * 2 + [nz.p0_resolver1] * 2 + [nz.p0_resolver2] * 2)):
        if start >= 0:
            p0[start : start + len(values)] = values
    settings = np.zeros(_kernel.N_EKF)
    settings[_kernel.EKF_R_QM], settings[_kernel.EKF_R_ACC] = nz.r_qm, nz.r_acc
    settings[_kernel.EKF_Q_TORQUE], settings[_kernel.EKF_Q_TORQUE_REL] = nz.torque_const, nz.torque_rel
    settings[_kernel.EKF_Q_ARM], settings[_kernel.EKF_G] = nz.arm_torque, model.g
    settings[_kernel.EKF_JM_ETA1], settings[_kernel.EKF_JM_ETA2] = jm * eta
    settings[_kernel.EKF_Q_OFFSET], settings[_kernel.EKF_Q_DISTURBANCE] = nz.bias_rw, nz.disturbance_rw
    if score_jacobian is None:
        jw = np.zeros((inp.n, 4, 0))
    else:
        jw = np.ascontiguousarray(score_jacobian, dtype=float)
        if jw.ndim != 3 or jw.shape[:2] != (inp.n, 4):
            raise EstimatorError(f"{name}: score_jacobian must have shape ({inp.n}, 4, p), got {jw.shape}")
    try:
        n_sub = substeps(inp.ts, model)
    except ParameterError as exc:  # a model too stiff to integrate (a fitted or given one)
        raise EstimatorError(f"{name}: its model of the robot: {exc}") from None
    xs, xps, Ps, Pps, Phis, white, logdet, k_fail, score_cov = _kernel.filter_pass(
        _kernel.pack_robot(model), np.zeros(_kernel.N_EFFECTS), settings, _readonly(inp.qm_meas),
        _readonly(inp.acc_meas), _readonly(inp.tau_m), x0, p0, inp.ts,
        n_sub, idm, ib, im, ir, covariance or smooth, jw,
    )
    if k_fail < inp.n:
        raise EstimatorError(
            f"{name} diverged at t = {k_fail * inp.ts:.4f} s (non-finite state, or a variance "
            "that is no longer positive)"
        )
    if smooth:
        xs, Ps, k_fail = _kernel.rts_pass(xs, xps, Ps, Pps, Phis)
        if k_fail < inp.n:
            raise EstimatorError(
                f"{name}: the smoother failed at t = {k_fail * inp.ts:.4f} s (a prior covariance "
                "that is not positive definite)"
            )
    return FilterResult(layout, xs, Ps if covariance or smooth else None, white, float(logdet),
                        None if score_jacobian is None else score_cov)


def tcp_covariance(qa: np.ndarray, P_qa: np.ndarray, model: RobotParameters) -> np.ndarray:
    """The tcp covariance ``J(qa) P_qa J(qa)^T`` [m^2], shape (n, 2, 2), of arm angles ``qa`` (n, 2)
    with covariance ``P_qa`` (n, 2, 2) [rad^2] (first order in the arm-angle error)."""
    J = kinematics.jacobian(qa, model)
    cov = J @ P_qa @ np.swapaxes(J, -1, -2)
    return 0.5 * (cov + np.swapaxes(cov, -1, -2))


def _estimate(result: FilterResult, model: RobotParameters, covariance: bool) -> Estimate:
    qa = result.x[:, :2]
    P_cov = tcp_covariance(qa, result.P[:, :2, :2], model) if covariance else None
    return Estimate(P=kinematics.forward(qa, model), qa=qa, P_cov=P_cov)


def ekf(inp: EstimatorInput, noise: EkfNoise | None = None, *, x0: np.ndarray | None = None) -> Estimate:
    """Extended Kalman filter on the model's flexible-joint dynamics (causal).

    State ``x = (q, q')``, ``q = (qa1, qa2, qm1/eta1, qm2/eta2)`` (8 states), input the commanded
    torques ``tau_m`` (zero-order hold), measurements the two motor angles ``eta x[2:4]`` and
    the two accelerometer axes ``R(qa) (P'' + G_b)`` with the nominal sensor model at the tcp
    (``qa''`` from the model's dynamics at the state). Model: ``inp.model`` (the feed-forward's
    parameter set, so under model errors the filter's model is wrong too), without ripple.

    Per sample ``k``: measurement update of the prior at ``t_k``; the estimate is the posterior;
    then prediction to ``t_{k+1}`` by the simulator's integrator and sub-steps
    (:func:`flexarm.simulation.substeps`) and the covariance by ``Phi``, the transition matrix
    of :data:`flexarm._kernel.EKF_PHI_STEPS` RK4 steps for ``A``, the Jacobian of the dynamics
    (forward differences in compiled code; ``Phi`` ~ ``expm(A ts)``); ``Q = (Phi Qc Phi^T + Qc) ts / 2`` with ``Qc`` the power
    spectral density of the held torque errors of :func:`ekf_noise` mapped to accelerations
    (motor side through ``1 / (jm eta)``, link side through the inverse arm inertia).

    The estimate carries no covariance: the filter takes the resolver ripple (a slowly varying,
    at rest constant error) as white noise, so its covariance is overconfident (mean NEES 3-17
    on sim1, docs/estimators.md); :func:`ekf_cal` models the ripple and reports its covariance.

    Noise settings: :func:`ekf_noise` (documented there); pass ``noise`` to override, and
    ``x0`` (8 values) to start elsewhere than the model's static equilibrium at ``qa_ref[0]``.

    Raises
    ------
    EstimatorError
        The filter diverged (non-finite state or covariance).
    """
    return _estimate(run_filter(inp, PLAIN, noise, x0=x0, name="ekf"), inp.model, covariance=False)


def ekf_bias(inp: EstimatorInput, noise: EkfNoise | None = None, *, x0: np.ndarray | None = None) -> Estimate:
    """:func:`ekf` with a nearly constant accelerometer offset ``b = (b_xs, b_zs)`` in {s} as two more states.

    Measurement model ``acc = R(qa) (P'' + G_b) + b`` (docs/model.md section 4 with the drift
    ``delta_s`` as an unknown), ``b`` a slow random walk (:data:`BIAS_RW_SIGMA`), so that the
    filter learns the offset instead of reading it as motion. The offset absorbs whatever of
    the accelerometer's error is (nearly) constant: the drift, and at rest also the calibration
    error's reading (``dphi`` rotates gravity by ~``g dphi``), which is not constant when the arm
    turns (:func:`ekf_cal` models the mounting). No covariance, as :func:`ekf`.

    Settings: :func:`ekf_noise` (``p0_bias``, ``bias_rw``); prior mean of ``b`` the nominal
    drift ``inp.drift``. ``x0``: 10 values ``(q, q', b)``. The offset estimates are
    ``ekf_states(inp, bias=True)[:, 8:10]``.

    Raises
    ------
    EstimatorError
        The filter diverged (non-finite state or covariance).
    """
    return _estimate(run_filter(inp, BIAS, noise, x0=x0, name="ekf-bias"), inp.model, covariance=False)


def ekf_states(inp: EstimatorInput, noise: EkfNoise | None = None, *, x0: np.ndarray | None = None,
               bias: bool = False) -> np.ndarray:
    """The posterior states of :func:`ekf` (``bias=False``, (n, 8): ``q, q'``) or of
    :func:`ekf_bias` (``bias=True``, (n, 10): ``q, q', b``) at every sample.

    Raises
    ------
    EstimatorError
        A bad ``x0``, or the filter diverged (non-finite state or covariance).
    """
    layout, name = (BIAS, "ekf-bias") if bias else (PLAIN, "ekf")
    return run_filter(inp, layout, noise, x0=x0, name=name).x


def ekf_cal(inp: EstimatorInput, noise: EkfNoise | None = None, *,
            model: RobotParameters | None = None) -> Estimate:
    """The calibrating filter (causal): :func:`ekf` with the :data:`CALIBRATING` layout.

    Besides the robot's states it learns the accelerometer's offset (a random walk of density
    :data:`DRIFT_RW_SIGMA`: the drift, also a drift that drifts), its mounting error ``(dphi,
    rx, rz)``, the resolver ripple's coefficients and a motor-torque disturbance per joint
    (:class:`Layout`), so that the sensor calibration of sim2-sim5 is learnt instead of trusted
    and the ripples are not mistaken for motion. The model of the robot stays the controller's
    (``model`` to replace it, as :func:`flexarm.estimators.learners.ekf_fit` does).

    The estimate carries the tcp covariance ``J P_qa J^T`` of the filter's arm-angle covariance.
    Settings: :func:`ekf_noise` with ``calibrating=True``.

    Raises
    ------
    EstimatorError
        The filter diverged.
    """
    model = inp.model if model is None else model
    result = run_filter(inp, CALIBRATING, noise, model=model, covariance=True, name="ekf-cal")
    return _estimate(result, model, covariance=True)


def rts_cal(inp: EstimatorInput, noise: EkfNoise | None = None, *,
            model: RobotParameters | None = None) -> Estimate:
    """The fixed-interval (Rauch-Tung-Striebel) smoother of :func:`ekf_cal`: offline.

    Every sample's estimate uses the whole record: the calibration learnt by the end of the
    run corrects the start, and the motion after a sample corrects it too. The estimate carries
    the smoothed tcp covariance.

    Raises
    ------
    EstimatorError
        The filter or the smoother diverged.
    """
    model = inp.model if model is None else model
    result = run_filter(inp, CALIBRATING, noise, model=model, smooth=True, name="rts-cal")
    return _estimate(result, model, covariance=True)

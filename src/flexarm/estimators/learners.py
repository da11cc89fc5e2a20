"""Learning the controller's model from the record: a maximum-likelihood fit of scale factors.

The calibrating filter (:func:`~flexarm.estimators.kalman.ekf_cal`) learns the sensors; what it
cannot learn online is the robot's model: an online filter over the stiffness and friction drifts
(the Coulomb friction near zero speed makes their joint estimate inconsistent). The learner here
fits them offline, by the prediction-error method: scale factors ``theta`` on parameters of the
controller's model (:data:`FIT_PARAMETERS`), chosen to minimise

    sum_k nu_k(theta)^T S_k(theta)^-1 nu_k(theta) + sum_i (log theta_i / PRIOR_LOG_SIGMA)^2,

the calibrating filter's whitened innovations over the record (the negative log-likelihood
without the log-determinant term, which changes by less than 0.1 % of it over the range of
interest) plus a weak prior. Gauss-Newton steps on ``log theta`` do the outer fit; the filter
passes are compiled and run in parallel threads, for the Jacobian and for two step lengths.

The fit's filter allows for a model error by a link torque of 1 N m (:func:`fit_noise`); on the
fitted model the link torque's intensity is then estimated from the record by maximum likelihood
(:func:`link_torque`), no lower than what a right model leaves out
(:data:`~flexarm.estimators.kalman.LINK_RESIDUAL_SIGMA`), so that the filters on the fitted model
trust it as far as the record says it fits; and so is the accelerometer offset's random walk
(:func:`drift_walk`), so that a drift that drifts is not taken for a link torque.

:func:`ekf_fit` is the calibrating filter on the fitted model with those intensities (causal
given the fit: fit once on a record, then pass ``model=fit.model`` and
``fit.filter_noise(ekf_noise(inp, calibrating=True))`` to
:func:`~flexarm.estimators.kalman.ekf_cal` inside a controller); :func:`rts_fit` is its
smoother, whose covariance adds the fit's uncertainty.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .. import kinematics
from ..errors import EstimatorError, ParameterError, shown
from ..parameters import RobotParameters
from .interface import Estimate, EstimatorInput
from .kalman import (ARM_TORQUE_SIGMA, CALIBRATING, DRIFT_RW_SIGMA, LINK_RESIDUAL_SIGMA, EkfNoise, ekf_noise,
                     run_filter, tcp_covariance)

__all__ = ["FIT_PARAMETERS", "EXTENSION", "SHAPE", "EXTENSIONS", "GROUPS", "ModelFit", "ScoreTest", "fit_model",
           "fit_noise", "link_torque", "drift_walk", "intensity_ml", "score_test", "scaled_model", "ekf_fit", "rts_fit"]

#: The groups of model parameters the learner scales, one factor per joint (link masses: per
#: link), and the :class:`~flexarm.parameters.RobotParameters` fields each factor multiplies.
GROUPS: dict[str, tuple[str, ...]] = {
    "k": ("k_low", "k_high"),  # joint stiffness (the spring's shape psi kept)
    "f": ("f_d", "f_c"),  # motor friction, viscous and Coulomb (its shape mu_k, beta, alpha kept)
    "d": ("d",),  # gear damping
    "m": ("m",),  # link masses
    "psi": ("psi",),  # the spring's shape: the deflection where it turns linear
    "mu": ("mu_k",),  # the friction's shape: kinetic / static ratio,
    "beta": ("beta",),  # Stribeck decay rate
    "alpha": ("alpha",),  # and Coulomb smoothing rate
}
#: The groups always fitted: stiffness and friction (the friction's error otherwise biases the
#: stiffness), and those fitted where the record asks for them (:func:`fit_model`), in two
#: stages: the damping and the masses, then the spring's and the friction's shape (whose score
#: test notices a misfit the first groups cannot explain: docs/estimators.md, the learners).
FIT_PARAMETERS = ("k", "f")
EXTENSION = ("d", "m")
SHAPE = ("psi", "mu", "beta", "alpha")
EXTENSIONS = (EXTENSION, SHAPE)
#: Prior standard deviation of each log scale factor: a factor e^0.5 ~ 1.65 at one sigma, wide
#: against the model errors of interest (20 % stiffness, 50 % friction), so it only holds a
#: factor that the record cannot determine (e.g. the damping on a path with little vibration).
PRIOR_LOG_SIGMA = 0.5
#: Step of the forward differences in log theta: changes the tcp by ~0.3 um through the
#: stiffness, well above the filter's round-off (~1e-4 um).
LOG_STEP = 1e-4
#: Multiples of the Gauss-Newton step tried in each iteration, the filter passes in parallel: on
#: sim2 the friction's factors move by a third to a half of the remaining way per step (the
#: Coulomb friction makes the innovations far from linear in them), so twice the step is often
#: better; on two cores the second trial costs no wall time (sim2 A, seeds 0 and 1: 8 and 9
#: iterations where scipy's trust region took 15 and 11, to the same optimum).
STEP_LENGTHS = (1.0, 2.0)
#: Where neither trial lowers the cost, both are shortened by this factor, down to
#: :data:`MIN_STEP_FRACTION` of the Gauss-Newton step (then the fit has converged as far as
#: the filter's round-off lets it).
STEP_SHRINK = 0.25
MIN_STEP_FRACTION = 1e-3
#: Convergence: the Gauss-Newton model predicts the cost (a chi-square in whitened innovations)
#: would fall by less than this: the remaining step is ~0.03 of the factors' standard deviation.
PREDICTED_DECREASE_TOL = 1e-3
#: A bound on the iterations (converged fits take 4-10).
MAX_ITERATIONS = 50
#: Length of the blocks over which the sandwich covariance sums the score [s]: one period of the
#: slowest flexible mode (~10 Hz), over which the score's contributions are correlated.
SCORE_BLOCK = 0.1
#: The whitened innovation vector of a diverged filter run: large, so the step is refused.
_DIVERGED = 1e3
#: The link torque's intensity after the fit is bracketed on the grid ``LINK_RESIDUAL_SIGMA *
#: INTENSITY_RATIO^j`` [N m] (:func:`intensity_ml`), two passes at a time on two cores: on
#: sim1, sim2 and most misfit records its likelihood is lowest at the grid's first point (flat
#: there: it changes by less than 0.3 over the first factor 2), so three passes decide.
INTENSITY_RATIO = 2.0
#: Inside the bracket, the parabola's vertex is refined by a second parabola through three points
#: this fraction of a grid step apart around it, evaluated together (on two cores two rounds,
#: where scipy's bounded Brent search took 6-8 passes one after the other: sim2 A seed 2, 2.1 s
#: for the search); exact up to the likelihood's cubic term in ``log sigma``: within 0.12 of a
#: standard error of the exact minimum on the linear Gaussian records of the tests.
REFINE_SPACING = 0.25
#: The search's upper bound [N m]: ten times the allowance the fit itself runs with
#: (:data:`~flexarm.estimators.kalman.ARM_TORQUE_SIGMA`).
LINK_TORQUE_MAX = 10.0 * ARM_TORQUE_SIGMA
#: The upper bound of the accelerometer offset's random-walk intensity by maximum likelihood
#: (:func:`drift_walk`) [m/s^2 / sqrt(s)]: ten times the calibrating filters' own
#: (:data:`~flexarm.estimators.kalman.DRIFT_RW_SIGMA`), four times sim5's walk (0.05).
DRIFT_WALK_MAX = 10.0 * DRIFT_RW_SIGMA


@dataclass(frozen=True)
class ModelFit:
    """The result of :func:`fit_model` (the factors of the groups it fitted).

    Attributes
    ----------
    names : tuple of str
        One per scale factor: ``"k_1"`` (stiffness of joint 1), ..., ``"m_2"`` (mass of link 2).
    scale : ndarray
        The fitted factors, true / model [-].
    log_cov : ndarray, shape (p, p)
        Covariance of ``log(scale)`` [-]: the sandwich ``A^-1 B A^-1`` with ``A`` the
        Gauss-Newton information (of the whitened innovations and the prior) and ``B`` the
        measured spread of the score over blocks of :data:`SCORE_BLOCK` (:func:`fit_model`):
        robust to what the model family leaves out, and wider than the fit's spread where the
        model is right (the blocks' scores carry a misfit common to every record, which
        cancels over the record: docs/estimators.md).
    log_cov_noise : ndarray, shape (p, p)
        The fit's spread from the sensor noise alone: ``A^-1 N A^-1`` with ``N`` the covariance
        of the score that fresh measurement noise (the filter's ``R``) gives it at the fit
        (:func:`~flexarm.estimators.kalman.run_filter` ``score_jacobian``). Where the model
        family is right this is the stiffness factors' spread; it leaves out a bias of what the
        family cannot represent (on sim1 the friction factors, ~0.5 %, from the torque ripple).
    extended : bool
        Whether the score test fitted a stage of extensions (the record showed a misfit of
        the always-fitted family).
    model : RobotParameters
        The controller's model with the factors applied.
    mean_white2 : float
        Mean square of the filter's whitened innovations at the fit (1 where its model is right).
    evaluations : int
        Filter passes run (the fit's, and the pass of :attr:`log_cov_noise`; the searches of the
        link torque and the drift walk run more).
    link_torque : float
        The link torque's intensity at the fitted model by maximum likelihood (:func:`link_torque`):
        the standard deviation per joint [N m, arm side] of what the fitted model leaves out,
        which the filters on it (:func:`ekf_fit`, :func:`rts_fit`) take as their ``arm_torque``.
    drift_walk : float
        The accelerometer offset's random-walk intensity at the fitted model by maximum
        likelihood (:func:`drift_walk`) [m/s^2 / sqrt(s)], which the filters on it take as
        their ``bias_rw`` (a drift that drifts faster than the calibrating filters allow for,
        sim5, would otherwise be taken for a link torque).
    extension_gains : tuple of float
        Per stage of extensions, the score test's statistic (:attr:`ScoreTest.robust`: the
        stage's score against its measured spread); its factors were fitted if it exceeded
        ``ln(4 n)`` per factor.
    extension_predictions : tuple of float
        Per stage, the predicted decrease of the cost with its factors free if the innovations
        were white (:attr:`ScoreTest.white`), for comparison: the innovations' correlation
        over ~0.1 s overstates it.
    """

    names: tuple[str, ...]
    scale: np.ndarray
    log_cov: np.ndarray
    log_cov_noise: np.ndarray
    extended: bool
    model: RobotParameters
    mean_white2: float
    evaluations: int
    link_torque: float
    drift_walk: float
    extension_gains: tuple[float, ...] = ()
    extension_predictions: tuple[float, ...] = ()

    def filter_noise(self, base: EkfNoise) -> EkfNoise:
        """The settings of a filter on the fitted model: ``base`` (the fit's, :func:`fit_noise`,
        or :func:`~flexarm.estimators.kalman.ekf_noise` ``calibrating=True`` of another run)
        with the intensities the fit estimated (:attr:`link_torque`, :attr:`drift_walk`)."""
        return dataclasses.replace(base, arm_torque=self.link_torque**2, bias_rw=self.drift_walk**2)

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviation of each log factor (~ the relative standard deviation of the factor)."""
        return np.sqrt(np.diag(self.log_cov))


def _factor_names(groups: Sequence[str]) -> tuple[str, ...]:
    unknown = [g for g in groups if g not in GROUPS]
    if unknown or not groups or len(set(groups)) != len(groups):
        raise EstimatorError(
            f"parameters = {shown(tuple(groups))}: give distinct groups from {', '.join(GROUPS)}"
        )
    return tuple(f"{g}_{j}" for g in groups for j in (1, 2))


def scaled_model(model: RobotParameters, names: Sequence[str], scale: Sequence[float]) -> RobotParameters:
    """``model`` with each named factor (``"k_1"``, ``"f_2"``, ... as in :class:`ModelFit`) applied.

    Raises
    ------
    EstimatorError
        An unknown name, or a factor that makes a parameter invalid.
    """
    fields: dict[str, list[float]] = {}
    for name, factor in zip(names, scale, strict=True):
        group, _, joint = name.partition("_")
        if group not in GROUPS or joint not in ("1", "2"):
            raise EstimatorError(f"unknown scale factor {name!r}; accepted: a group of {', '.join(GROUPS)}, "
                                 "then _1 or _2")
        for field in GROUPS[group]:
            values = fields.setdefault(field, list(getattr(model, field)))
            values[int(joint) - 1] *= float(factor)
    try:
        return model.replace(**{k: tuple(v) for k, v in fields.items()})
    except ParameterError as exc:
        raise EstimatorError(f"scale factors {dict(zip(names, scale))} give an invalid model: {exc}") from None


def _workers() -> int:
    return max(1, os.cpu_count() or 1)


def fit_model(inp: EstimatorInput, noise: EkfNoise | None = None, *,
              parameters: Sequence[str] = FIT_PARAMETERS,
              extensions: Sequence[Sequence[str]] = EXTENSIONS) -> ModelFit:
    """Fit scale factors of the controller's model to the record by maximum likelihood.

    First the factors of ``parameters`` (stiffness and friction per joint, by default); then,
    for each stage of ``extensions`` in turn (damping per joint and mass per link; then the
    spring's and the friction's shape), a score test asks whether its factors would explain the
    record better: if their score, against its spread measured over blocks of
    :data:`SCORE_BLOCK` (:func:`score_test`: the innovations are correlated within a block,
    which the Gauss-Newton prediction of the cost's decrease ignores), exceeds the Bayesian
    information criterion's price, ``ln(4 n)`` per factor, they are fitted too. So
    a model error in these is learnt where the record shows it (the innovations the fitted
    model leaves are the evidence), and otherwise the poorly determined factors are left at 1
    instead of adding their noise (docs/estimators.md).

    Parameters
    ----------
    inp : EstimatorInput
        The record.
    noise : EkfNoise, optional
        The fit's filter settings (default :func:`fit_noise`); the link torque's and the
        offset walk's intensities are then estimated at the fitted model (:func:`link_torque`,
        :func:`drift_walk`; :attr:`ModelFit.link_torque`, :attr:`ModelFit.drift_walk`).
    parameters : sequence of str
        Groups of :data:`GROUPS`, one factor per joint each, always fitted.
    extensions : sequence of sequences of str
        Stages of groups, each tested in turn and fitted where the record asks for them
        (``extensions=()``: never).

    Raises
    ------
    EstimatorError
        Unknown or repeated groups, or the filter diverges on the controller's own model.
    """
    if any(isinstance(stage, str) for stage in extensions):
        raise EstimatorError(f"extensions = {shown(tuple(extensions))}: give stages of groups, e.g. (('d', 'm'),)")
    stages = [_factor_names(tuple(stage)) for stage in extensions]
    names = _factor_names(tuple(parameters) + tuple(g for stage in extensions for g in stage))
    active = list(names[: 2 * len(tuple(parameters))])  # the factors of the current problem, in order
    nz = noise if noise is not None else fit_noise(inp)
    n_white = 4 * inp.n
    block = max(1, round(SCORE_BLOCK / inp.ts))
    count = [0]

    def residuals(log_theta: np.ndarray) -> np.ndarray:
        try:
            model = scaled_model(inp.model, active, np.exp(log_theta))
            white = run_filter(inp, CALIBRATING, nz, model=model, name="fit").white.ravel()
        except EstimatorError:
            white = np.full(n_white, _DIVERGED)
        return np.concatenate((white, log_theta / PRIOR_LOG_SIGMA))

    with ThreadPoolExecutor(_workers()) as pool:

        def evaluate(points: list[np.ndarray]) -> list[np.ndarray]:
            """The residuals at each point, the filter passes in parallel (in order: deterministic)."""
            count[0] += len(points)
            return list(pool.map(residuals, points))

        def jacobian(log_theta: np.ndarray, r0: np.ndarray, columns: int) -> np.ndarray:
            """Forward differences in the last ``columns`` factors at ``log_theta`` (residuals ``r0``)."""
            p = log_theta.size
            rs = evaluate([log_theta + LOG_STEP * e for e in np.eye(p)[p - columns:]])
            return np.column_stack([(r - r0) / LOG_STEP for r in rs])

        def solve(start: np.ndarray, r0: np.ndarray, J: np.ndarray | None = None) -> _Solution:
            return _gauss_newton(start, r0, evaluate, lambda x, r: jacobian(x, r, x.size), J)

        start = np.zeros(len(active))
        r0, = evaluate([start])
        if np.all(r0[:n_white] == _DIVERGED):
            raise EstimatorError("fit: the calibrating filter diverges on the controller's own model")
        sol = solve(start, r0)
        gains = []
        for stage in stages:  # the score test: one Jacobian in the stage's factors, at 1
            fitted, k = len(active), len(stage)
            active.extend(stage)
            wide = np.concatenate((sol.x, np.zeros(k)))
            r = np.concatenate((sol.fun, np.zeros(k)))
            J = np.column_stack((np.vstack((sol.jac, np.zeros((k, fitted)))), jacobian(wide, r, k)))
            gains.append(score_test(J, r, k, n_white, block))
            if gains[-1].robust > k * math.log(n_white):
                sol = solve(wide, r, J)
            else:
                del active[fitted:]
        names, scale = tuple(active), np.exp(sol.x)
        model = scaled_model(inp.model, names, scale)
        jw = sol.jac[:n_white].reshape(inp.n, 4, len(names))
        noise_pass = pool.submit(run_filter, inp, CALIBRATING, nz, model=model, score_jacobian=jw, name="fit")
        sigma = link_torque(inp, model, nz, map_=pool.map)
        walk = drift_walk(inp, model, dataclasses.replace(nz, arm_torque=sigma**2), map_=pool.map)
        if walk > DRIFT_RW_SIGMA:  # the offset's walk explains part of what the link torque took
            sigma = link_torque(inp, model, dataclasses.replace(nz, bias_rw=walk**2), map_=pool.map)
        score_noise = noise_pass.result().score_cov
    white2 = float(np.mean(sol.fun[:n_white] ** 2))
    A_inv = np.linalg.inv(sol.jac.T @ sol.jac)
    return ModelFit(names, scale, _sandwich(sol.jac, sol.fun, n_white, block), _symmetric(A_inv @ score_noise @ A_inv),
                    len(names) > 2 * len(tuple(parameters)), model, white2, count[0] + 1, sigma, walk,
                    tuple(g.robust for g in gains), tuple(g.white for g in gains))


def fit_noise(inp: EstimatorInput) -> EkfNoise:
    """The settings of the fit's filter: the calibrating filter's (:func:`ekf_noise`
    ``calibrating=True``) with the link torque of a model that may be wrong,
    :data:`~flexarm.estimators.kalman.ARM_TORQUE_SIGMA` (1 N m), instead of what a right model
    leaves out (:data:`~flexarm.estimators.kalman.LINK_RESIDUAL_SIGMA`): the fit starts on the
    controller's model (sim2's 20 % too stiff), and the allowance keeps its filter from trusting
    that model while the factors are still far off."""
    return dataclasses.replace(ekf_noise(inp, calibrating=True), arm_torque=ARM_TORQUE_SIGMA**2)


def link_torque(inp: EstimatorInput, model: RobotParameters, noise: EkfNoise, *,
                map_: Callable = map) -> float:
    """The intensity of the unmodelled link torque on ``model`` by maximum likelihood [N m].

    The standard deviation ``sigma`` per joint of the calibrating filter's ``arm_torque`` (the
    rest of ``noise`` kept) that minimises the negative log-likelihood of the record, ``sum_k
    log det S_k + nu_k^T S_k^-1 nu_k`` over the filter's innovations (:attr:`FilterResult.nll`),
    in ``[LINK_RESIDUAL_SIGMA, LINK_TORQUE_MAX]`` (:func:`intensity_ml`): no lower than what the
    model leaves out where it is right, and as large as a misfit of the model asks. A pass that
    diverges counts as infinitely unlikely. ``map_`` runs the passes (a thread pool's ``map``:
    in parallel).
    """
    return _noise_ml(inp, model, noise, "arm_torque", LINK_RESIDUAL_SIGMA, LINK_TORQUE_MAX, map_)


def drift_walk(inp: EstimatorInput, model: RobotParameters, noise: EkfNoise, *,
               map_: Callable = map) -> float:
    """The intensity of the accelerometer offset's random walk on ``model`` by maximum likelihood
    [m/s^2 / sqrt(s)].

    As :func:`link_torque`, for the calibrating filter's ``bias_rw`` (the rest of ``noise``
    kept), in ``[DRIFT_RW_SIGMA, DRIFT_WALK_MAX]``: no lower than the calibrating filters' own
    allowance, as large as a drift that drifts asks (sim5's walk). :func:`fit_model` estimates
    it after the link torque, and the link torque again where it rose off its bound.
    """
    return _noise_ml(inp, model, noise, "bias_rw", DRIFT_RW_SIGMA, DRIFT_WALK_MAX, map_)


def _noise_ml(inp: EstimatorInput, model: RobotParameters, noise: EkfNoise, field: str, low: float,
              high: float, map_: Callable) -> float:
    """The standard deviation whose square as ``noise``'s ``field`` minimises the calibrating
    filter's negative log-likelihood on ``model`` (:func:`intensity_ml`; a diverging pass counts
    as infinitely unlikely)."""
    def nll(sigma: float) -> float:
        try:
            return run_filter(inp, CALIBRATING, dataclasses.replace(noise, **{field: sigma * sigma}),
                              model=model, name="fit").nll
        except EstimatorError:
            return math.inf

    return intensity_ml(nll, low, high, map_=map_)


def intensity_ml(nll: Callable[[float], float], low: float, high: float, *, ratio: float = INTENSITY_RATIO,
                 map_: Callable = map) -> float:
    """The minimum of ``nll(sigma)`` over ``[low, high]`` for a function unimodal in ``log sigma``.

    ``nll`` is evaluated on the grid ``low * ratio^j`` (its last point ``high``) in ascending order,
    :func:`_workers` points at a time through ``map_``, until it rises; at its first local
    minimum ``j`` the vertex, in ``log sigma``, of the parabola through ``j`` and its neighbours
    is refined by the vertex of a second parabola through three points :data:`REFINE_SPACING`
    of a grid step apart around it (evaluated together; the lowest of them where the three are
    not convex). At the grid's ends the end itself (a minimum at the bound). The result depends
    only on the values, not on how many points ran at a time.

    Parameters
    ----------
    nll : callable
        Negative log-likelihood of the intensity ``sigma`` (inf where it cannot be evaluated).
    low, high : float
        The bounds, ``0 < low <= high`` (the unit of ``sigma``).
    ratio : float
        The grid's ratio, > 1.
    map_ : callable
        ``map`` or a pool's ``map``: how the points of a batch are evaluated.
    """
    grid = np.minimum(low * ratio ** np.arange(math.ceil(math.log(high / low) / math.log(ratio) - 1e-9) + 1), high)
    values: list[float] = []
    j = None
    while j is None and len(values) < grid.size:
        values += [float(v) for v in map_(nll, grid[len(values) : len(values) + _workers()])]
        j = next((i for i in range(len(values) - 1) if values[i + 1] > values[i]), None)
    if j is None:
        j = grid.size - 1
    if j == 0 or j == grid.size - 1:
        return float(grid[j])
    step = math.log(ratio)
    u = math.log(grid[j]) + step * _vertex(*values[j - 1 : j + 2])
    spacing = REFINE_SPACING * step
    points = u + spacing * np.array([-1.0, 0.0, 1.0])
    trial = [float(v) for v in map_(nll, np.exp(points))]
    return float(math.exp(u + spacing * _vertex(*trial))) if _convex(*trial) else float(np.exp(points[np.argmin(trial)]))


def _convex(f0: float, f1: float, f2: float) -> bool:
    return all(map(math.isfinite, (f0, f1, f2))) and f0 - 2.0 * f1 + f2 > 0.0


def _vertex(f0: float, f1: float, f2: float) -> float:
    """The vertex of the parabola through ``(-1, f0), (0, f1), (1, f2)``, within [-1, 1] (0 where
    the three are not convex)."""
    if not _convex(f0, f1, f2):
        return 0.0
    return min(1.0, max(-1.0, (f0 - f2) / (2.0 * (f0 - 2.0 * f1 + f2))))


@dataclass(frozen=True)
class _Solution:
    """A least-squares solution: the point ``x``, its residuals ``fun`` and their Jacobian ``jac``."""

    x: np.ndarray
    fun: np.ndarray
    jac: np.ndarray


def _gauss_newton(x: np.ndarray, r: np.ndarray, evaluate: Callable[[list[np.ndarray]], list[np.ndarray]],
                  jacobian: Callable[[np.ndarray, np.ndarray], np.ndarray],
                  J: np.ndarray | None = None) -> _Solution:
    """Minimise ``|r(x)|^2`` from ``x`` (residuals ``r``; Jacobian ``J`` there, if known) by
    Gauss-Newton steps with a parallel choice of length.

    Each iteration solves the linearised problem for the step ``s``, evaluates the residuals at
    ``x + a s`` for each ``a`` of :data:`STEP_LENGTHS` together (``evaluate`` runs the filter
    passes in parallel) and takes the lowest cost; where none is lower than at ``x``, the
    lengths shrink by :data:`STEP_SHRINK`. It stops when the linearised decrease falls below
    :data:`PREDICTED_DECREASE_TOL`, when no length down to :data:`MIN_STEP_FRACTION` helps, or
    after :data:`MAX_ITERATIONS`. (``scipy.optimize.least_squares`` tries one point at a time,
    which leaves the second core idle while the residuals at a trial point are computed.)
    The choices depend only on the residuals' values: the result is the same whatever the
    threads' timing or number.
    """
    J = jacobian(x, r) if J is None else J
    for _ in range(MAX_ITERATIONS):
        s = np.linalg.lstsq(J, -r, rcond=None)[0]
        cost = float(r @ r)
        if cost - float((r + J @ s) @ (r + J @ s)) < PREDICTED_DECREASE_TOL:
            break
        fraction, best = 1.0, None
        while best is None and fraction >= MIN_STEP_FRACTION:
            points = [x + fraction * a * s for a in STEP_LENGTHS]
            trials = evaluate(points)
            costs = [float(t @ t) for t in trials]
            i = int(np.argmin(costs))
            if costs[i] < cost:
                best = points[i], trials[i]
            fraction *= STEP_SHRINK
        if best is None:
            break
        x, r = best
        J = jacobian(x, r)
    return _Solution(x, r, J)


def _sandwich(J: np.ndarray, r: np.ndarray, n_white: int, block: int) -> np.ndarray:
    """The covariance of a least-squares fit from its Jacobian ``J`` and residuals ``r`` (the
    first ``n_white`` rows: whitened innovations, four per sample; the rest: the prior's).

    ``A^-1 B A^-1`` (Huber-White): ``A = J^T J``; ``B`` the sum over blocks of ``block``
    samples of the outer product of each block's score ``sum J_k^T r_k``. Where the filter's
    noise model is right ``B ~ A`` and this is ``A^-1``; where it overstates (understates) the
    noise in what informs a factor, the factor is better (worse) determined than ``A^-1`` says:
    the fictitious link torque of the filter makes ``A^-1`` about 3 times too wide for the
    stiffness, and friction's correlated errors make it too narrow (docs/estimators.md).
    """
    A_inv = np.linalg.inv(J.T @ J)
    return _symmetric(A_inv @ _block_spread(J, r, n_white, block) @ A_inv)


def _symmetric(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.T)


def _block_spread(J: np.ndarray, r: np.ndarray, n_white: int, block: int) -> np.ndarray:
    """The score's spread measured over blocks: the sum over the whole blocks of ``block``
    samples (in the first ``n_white`` rows, four per sample) of the outer product of each
    block's score ``sum J_k^T r_k``, shape (p, p) for ``J`` of shape (N, p)."""
    m = (n_white // (4 * block)) * 4 * block
    g = (J[:m] * r[:m, None]).reshape(-1, 4 * block, J.shape[1]).sum(axis=1)
    return g.T @ g


@dataclass(frozen=True)
class ScoreTest:
    """The score (Lagrange-multiplier) test of :func:`score_test` for factors held at their value.

    Attributes
    ----------
    white : float
        The Gauss-Newton prediction of the cost's decrease with the factors free, ``g^T V^-1 g``
        with ``g`` their score and ``V`` its variance if the whitened innovations were white
        (the information): chi-square with ``k`` degrees of freedom where that holds [-].
    robust : float
        The same score against its variance measured over blocks (``g^T B^-1 g``, ``B`` no
        smaller than the white one), robust to the innovations' correlation within a block;
        :attr:`white` where the record has too few blocks to measure it (no more than ``k``) [-].
    blocks : int
        The blocks the variance was measured over.
    """

    white: float
    robust: float
    blocks: int


def score_test(J: np.ndarray, r: np.ndarray, k: int, n_white: int, block: int) -> ScoreTest:
    """The score test of the last ``k`` columns of a least-squares problem at the fit of the others.

    Parameters
    ----------
    J : ndarray, shape (N, p)
        The Jacobian of the residuals in all ``p`` factors, the last ``k`` those tested; its first
        ``n_white`` rows are whitened innovations, four per sample (the rest: the prior's) [-].
    r : ndarray, shape (N,)
        The residuals at the fit of the first ``p - k`` factors (the tested ones at their value) [-].
    k : int
        The factors tested.
    n_white : int
        The rows of innovations, in time order.
    block : int
        Samples per block over which the score's terms may be correlated (independent between
        blocks: :data:`SCORE_BLOCK`).

    Returns
    -------
    ScoreTest
        ``white``: ``g^T (J2^T J2)^-1 g``, with ``J2`` the tested columns less their least-squares
        fit by the others (the efficient score: what the fitted factors cannot absorb) and
        ``g = J2^T r``; ``robust``: ``g^T B^-1 g`` with ``B`` the sum over the whole blocks of
        the outer product of each block's score ``sum J2_k^T e_k``, where ``e = r - J s`` are the
        residuals after the linearised fit of all ``p`` (the noise, as the sandwich covariance
        of the wider fit measures it), and ``B`` never taken below ``J2^T J2``: in the
        eigenvectors of ``(J2^T J2)^-1 B`` an inflation below 1 counts as 1. The residuals ``r``
        themselves would not do where the factors are needed: their misfit, not the noise,
        would then make the blocks' scores spread, and bound the statistic by about the number
        of blocks. Without the floor it is the Wald statistic of the one Gauss-Newton step in
        the tested factors with the sandwich covariance, chi-square with ``k`` degrees of
        freedom where the blocks are many and independent, whatever the correlation within a
        block; the floor keeps a direction whose score falls in a few blocks, where ``B``
        measured over few blocks can come out 100 times too small, from looking significant
        (so it never exceeds the white prediction).
    """
    J1, J2 = J[:, :-k], J[:, -k:]
    if J1.shape[1]:
        J2 = J2 - J1 @ np.linalg.lstsq(J1, J2, rcond=None)[0]
    L = np.linalg.cholesky(J2.T @ J2)
    z = np.linalg.solve(L, J2.T @ r)  # the score, whitened by its variance if the noise were white
    white = float(z @ z)
    m = n_white // (4 * block)
    if m <= k:
        return ScoreTest(white, white, m)
    e = r - J @ np.linalg.lstsq(J, r, rcond=None)[0]
    inflation, Q = np.linalg.eigh(np.linalg.solve(L, np.linalg.solve(L, _block_spread(J2, e, n_white, block)).T))
    return ScoreTest(white, float(np.sum((Q.T @ z) ** 2 / np.maximum(inflation, 1.0))), m)


def ekf_fit(inp: EstimatorInput, noise: EkfNoise | None = None) -> Estimate:
    """The calibrating filter on the fitted model (:func:`fit_model`): causal given the fit.

    ``noise``: the fit's filter settings (default :func:`fit_noise`); the filter on the fitted
    model takes them with the link torque the fit estimated (:attr:`ModelFit.link_torque`). The
    covariance is the filter's, plus the fit's uncertainty (as :func:`rts_fit`).

    Raises
    ------
    EstimatorError
        The fit or the filter failed.
    """
    return _fitted(inp, noise, smooth=False, name="ekf-fit")


def rts_fit(inp: EstimatorInput, noise: EkfNoise | None = None) -> Estimate:
    """The RTS smoother of :func:`ekf_fit`: the model and the sensors learnt from the record, offline.

    The tcp covariance is the smoother's ``J P_qa J^T`` given the fitted model plus the fit's
    own uncertainty, ``G Cov(log theta) G^T`` with ``G`` the sensitivity of the smoothed tcp to
    the log factors (forward differences: one smoother pass per factor): the law of total
    covariance, to first order. ``Cov(log theta)`` is the sensor noise's spread of the fit
    (:attr:`ModelFit.log_cov_noise`) where the score test fitted no extension, else the
    sandwich (:attr:`ModelFit.log_cov`), which covers a misfit the fit leaves.

    Raises
    ------
    EstimatorError
        The fit, the filter or the smoother failed.
    """
    return _fitted(inp, noise, smooth=True, name="rts-fit")


#: The last fit, ``(inp, noise, fit)``: :func:`ekf_fit` and :func:`rts_fit` on the same input
#: (as :func:`~flexarm.estimators.score` runs them) fit once. Holding ``inp`` keeps its ``id``
#: from being reused while the entry lives.
_last_fit: tuple[EstimatorInput, EkfNoise | None, ModelFit] | None = None


def _fit_once(inp: EstimatorInput, noise: EkfNoise | None) -> ModelFit:
    global _last_fit
    hit = _last_fit
    if hit is not None and hit[0] is inp and hit[1] == noise:
        return hit[2]
    fit = fit_model(inp, noise)
    _last_fit = (inp, noise, fit)
    return fit


def _tcp_log_cov(fit: ModelFit) -> np.ndarray:
    """The fit's covariance that the learners' tcp covariance adds: the noise-propagated one
    where the record showed no misfit of the fitted family, else the sandwich (docs/estimators.md:
    on sim1 the sandwich makes the tcp covariance pessimistic through the stiffness, while the
    friction's bias, which only the sandwich covers, moves the tcp little)."""
    return fit.log_cov if fit.extended else fit.log_cov_noise


def _fitted(inp: EstimatorInput, noise: EkfNoise | None, *, smooth: bool, name: str) -> Estimate:
    fit = _fit_once(inp, noise)
    nz = fit.filter_noise(noise if noise is not None else fit_noise(inp))
    log_theta = np.log(fit.scale)
    points = [log_theta] + [log_theta + LOG_STEP * e for e in np.eye(log_theta.size)]

    def tcp(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The tcp (and at the fit, k = 0, its covariance) at ``points[k]``."""
        model = scaled_model(inp.model, fit.names, np.exp(points[k]))
        result = run_filter(inp, CALIBRATING, nz, model=model, smooth=smooth, covariance=k == 0, name=name)
        qa = result.x[:, :2]
        cov = tcp_covariance(qa, result.P[:, :2, :2], model) if k == 0 else None
        return kinematics.forward(qa, model), qa, cov

    with ThreadPoolExecutor(_workers()) as pool:
        (P, qa, cov), *rest = pool.map(tcp, range(len(points)))
    G = np.stack([(Pi - P) / LOG_STEP for Pi, _, _ in rest], axis=-1)  # (n, 2, p)
    cov = cov + G @ _tcp_log_cov(fit) @ np.swapaxes(G, -1, -2)
    return Estimate(P=P, qa=qa, P_cov=0.5 * (cov + np.swapaxes(cov, -1, -2)))


"""The learners: the maximum-likelihood fit of the controller's model (flexarm.estimators.learners).

Independent reference: the scenario's true robot, which the tests may see and the estimator not
(sim2's feed-forward model is 20 % too stiff and has 50 % too much friction, so the true factors
are 1/1.2 and 1/1.5).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import flexarm
from flexarm.errors import EstimatorError
from flexarm.estimators import estimator_input, kalman, learners, tcp_scores


def record(name: str, path: str, seed: int = 0, **overrides):  # noqa: ANN201
    sc = flexarm.scenario(name, path, seed=seed, **overrides)
    ds = flexarm.simulate(sc)
    return sc, ds, estimator_input(ds, sc)


@pytest.fixture(scope="module")
def sim2_d():
    return record("sim2", "D")


@pytest.fixture(scope="module")
def sim2_d_fit(sim2_d):
    return learners.fit_model(sim2_d[2])


def test_scaled_model_scales_each_joints_own_parameters():
    model = flexarm.RobotParameters.nominal()
    out = learners.scaled_model(model, ("k_1", "f_2", "d_2", "m_1"), (0.5, 2.0, 3.0, 1.1))
    assert out.k_low == (0.5 * model.k_low[0], model.k_low[1])
    assert out.k_high == (0.5 * model.k_high[0], model.k_high[1])
    assert out.f_d == (model.f_d[0], 2.0 * model.f_d[1]) and out.f_c == (model.f_c[0], 2.0 * model.f_c[1])
    assert out.d == (model.d[0], 3.0 * model.d[1]) and out.m == (1.1 * model.m[0], model.m[1])
    assert (out.psi, out.mu_k, out.jm, out.eta) == (model.psi, model.mu_k, model.jm, model.eta)
    shape = learners.scaled_model(model, ("psi_2", "mu_1", "beta_1", "alpha_2"), (1.2, 0.5, 2.0, 0.8))
    assert shape.psi == (model.psi[0], 1.2 * model.psi[1]) and shape.mu_k == (0.5 * model.mu_k[0], model.mu_k[1])
    assert shape.beta == (2.0 * model.beta[0], model.beta[1]) and shape.alpha == (model.alpha[0], 0.8 * model.alpha[1])
    assert (shape.k_low, shape.f_c) == (model.k_low, model.f_c)
    with pytest.raises(EstimatorError, match="give an invalid model"):
        learners.scaled_model(model, ("mu_1",), (1e3,))  # mu_k must stay in [0, 1]
    with pytest.raises(EstimatorError, match="unknown scale factor 'j_1'"):
        learners.scaled_model(model, ("j_1",), (1.0,))
    with pytest.raises(EstimatorError, match="give an invalid model"):
        learners.scaled_model(model, ("d_1",), (-1.0,))
    with pytest.raises(EstimatorError, match="give distinct groups"):
        learners.fit_model(None, parameters=("k", "k"))  # refused before it looks at the record
    with pytest.raises(EstimatorError, match="give distinct groups"):
        learners.fit_model(None, extensions=(("d", "m"), ("m",)))
    with pytest.raises(EstimatorError, match="give stages of groups"):
        learners.fit_model(None, extensions=("d", "m"))


def test_fit_learns_sim2s_stiffness_and_friction(sim2_d, sim2_d_fit):
    """sim2 D: the stiffness to 0.05 % (measured 0.83333, 0.83337 against 1/1.2 = 0.83333) and
    the friction to 1 % (measured 0.6688, 0.6681 against 0.6667), each within three of its own
    standard deviations; damping and masses, and the shape, which the model has right, are not
    fitted (the score test finds nothing for them to explain)."""
    _, _, inp = sim2_d
    fit = sim2_d_fit
    assert fit.names == ("k_1", "k_2", "f_1", "f_2")
    truth = np.array([1 / 1.2, 1 / 1.2, 1 / 1.5, 1 / 1.5])
    np.testing.assert_allclose(fit.scale[:2], truth[:2], rtol=5e-4)
    np.testing.assert_allclose(fit.scale[2:], truth[2:], rtol=1e-2)
    assert np.all(np.abs(np.log(fit.scale / truth)) < 3 * fit.sigma), (fit.scale, fit.sigma)
    # no extension fitted: the learners' tcp covariance takes the sensor noise's spread of the
    # fit, which holds the stiffness errors (z measured 0.7, -0.1) and not the friction's bias
    # from the torque ripple the fit's model lacks (the sandwich's business)
    assert not fit.extended
    z = np.log(fit.scale / truth) / np.sqrt(np.diag(fit.log_cov_noise))
    assert np.all(np.abs(z[:2]) < 3), z
    assert fit.mean_white2 < 1.3  # the innovations are consistent again (55 on the given model)
    # neither stage of the score test asks for more (measured 1.1 and 6.1 against 4 and 8 ln(4 n);
    # the white predictions 1.2 and 17.6, which the measured spread never exceeds)
    price = np.log(4 * inp.n) * np.array([4, 8])
    assert len(fit.extension_gains) == 2 and np.all(np.array(fit.extension_gains) < price / 2), fit.extension_gains
    assert np.all(np.array(fit.extension_gains) <= fit.extension_predictions)
    assert fit.model == learners.scaled_model(inp.model, fit.names, fit.scale)


def test_link_torque_is_small_on_the_fitted_model_and_large_on_the_wrong_one(sim2_d, sim2_d_fit):
    """The link torque's intensity by maximum likelihood: on the fitted model what a right model
    leaves out (the likelihood lowest at the bound, kalman.LINK_RESIDUAL_SIGMA = 0.005 N m), on
    the controller's model, 20 % too stiff, at least a hundred times that (measured: the upper
    bound, 10 N m)."""
    _, _, inp = sim2_d
    assert sim2_d_fit.link_torque == kalman.LINK_RESIDUAL_SIGMA
    assert sim2_d_fit.drift_walk == kalman.DRIFT_RW_SIGMA  # sim2's offset is constant
    assert learners.link_torque(inp, inp.model, learners.fit_noise(inp)) > 100 * kalman.LINK_RESIDUAL_SIGMA


def test_a_drift_that_drifts_is_learnt_and_not_taken_for_a_link_torque():
    """sim5 B: the accelerometer offset walks at 0.05 m/s^2/sqrt(s), faster than the calibrating
    filters allow for (0.02). The walk's intensity by maximum likelihood finds it (measured
    0.0493) and the link torque stays at its bound; with the walk left at 0.02 the link torque
    takes the blame (measured 0.32 N m) and the smoother on the fitted model is 1.8 times
    less accurate (0.48 against 0.27 um), where with the walk learnt it is within 1.1 times
    rts-cal's (0.289 um, measured)."""
    _, ds, inp = record("sim5", "B")
    fit = learners.fit_model(inp)
    assert 0.03 < fit.drift_walk < 0.08
    assert fit.link_torque == kalman.LINK_RESIDUAL_SIGMA
    truth = ds["P"].values
    assert rmse_of(learners.rts_fit(inp), truth) < 1.2 * rmse_of(kalman.rts_cal(inp), truth)
    blamed = learners.link_torque(inp, fit.model, learners.fit_noise(inp))
    assert blamed > 10 * kalman.LINK_RESIDUAL_SIGMA


def test_fit_is_the_same_whatever_the_threads(sim2_d, sim2_d_fit, monkeypatch):
    """The filter passes run in parallel threads; on one thread the fit is the same, bit for bit
    (the trials are chosen by their values, in a fixed order, never by which finishes first)."""
    monkeypatch.setattr(learners, "_workers", lambda: 1)
    serial = learners.fit_model(sim2_d[2])
    assert serial.names == sim2_d_fit.names and serial.evaluations == sim2_d_fit.evaluations
    np.testing.assert_array_equal(serial.scale, sim2_d_fit.scale)
    np.testing.assert_array_equal(serial.log_cov, sim2_d_fit.log_cov)
    assert serial.link_torque == sim2_d_fit.link_torque and serial.drift_walk == sim2_d_fit.drift_walk


def test_gauss_newton_solves_a_nonlinear_least_squares_problem():
    """Rosenbrock's residuals (10 (y - x^2), 1 - x), minimum 0 at (1, 1), from (-1.2, 1), with
    an exact Jacobian; and a linear problem in one step."""
    def f(x):  # noqa: ANN001, ANN202
        return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])

    def jac(x, r):  # noqa: ANN001, ANN202
        return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])

    calls = []
    sol = learners._gauss_newton(np.array([-1.2, 1.0]), f(np.array([-1.2, 1.0])),
                                 lambda points: calls.append(len(points)) or [f(x) for x in points], jac)
    np.testing.assert_allclose(sol.x, [1.0, 1.0], atol=1e-6)
    assert set(calls) == {len(learners.STEP_LENGTHS)}
    A, b = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 7.0]]), np.array([1.0, -1.0, 2.0])
    calls.clear()
    sol = learners._gauss_newton(np.zeros(2), -b, lambda points: calls.append(1) or [A @ x - b for x in points],
                                 lambda x, r: A)
    np.testing.assert_allclose(sol.x, np.linalg.lstsq(A, b, rcond=None)[0], rtol=1e-12)
    assert len(calls) == 1


def test_rts_fit_reaches_micrometres_on_sim2(sim2_d, monkeypatch):
    """The issue's target on sim2 is 0.02 mm on every path; the learner is at ~0.3 um (measured
    0.31 um on D, where every method on the given model is ~0.5 mm off), with a covariance that
    adds the fit's uncertainty to the smoother's (mean NEES measured 1.17, the causal 1.07)."""
    _, ds, inp = sim2_d
    calls = []
    fit_model = learners.fit_model
    monkeypatch.setattr(learners, "fit_model", lambda *a, **k: calls.append(1) or fit_model(*a, **k))
    monkeypatch.setattr(learners, "_last_fit", None)
    smooth, causal = learners.rts_fit(inp), learners.ekf_fit(inp)
    assert len(calls) == 1  # one fit for both on the same input
    truth = ds["P"].values
    s, c = tcp_scores(smooth, truth), tcp_scores(causal, truth)
    assert s["rmse_mm"] < 0.002 and s["rmse_mm"] < c["rmse_mm"] < 0.01, (s, c)
    assert 0.2 < s["nees"] < 4.0 and 0.2 < c["nees"] < 4.0
    # the fit's uncertainty only adds: P_cov - (smoother's own) is positive semi-definite
    fit = learners._last_fit[2]
    own = kalman.rts_cal(inp, model=fit.model).P_cov
    extra = np.linalg.eigvalsh(smooth.P_cov - own)
    assert extra.min() > -1e-9 * np.abs(own).max()
    assert rmse_of(kalman.rts_cal(inp), truth) > 0.3e-3  # without the fit: the model error stays


def rmse_of(est, truth) -> float:  # noqa: ANN001
    return float(np.sqrt(np.mean(np.sum((est.P - truth) ** 2, axis=1))))


@pytest.mark.slow
def test_damping_and_mass_errors_are_learnt_where_the_record_shows_them():
    """+20 % damping and +10 % link masses in the controller's model: fitting stiffness and
    friction alone leaves innovations 3.6 times too large and the stiffness at 1.10 (it absorbs
    the mass); the score test asks for damping and masses, and the fit finds them (measured on
    D: 0.833, 0.826 and 0.911, 0.909 against 1/1.2 and 1/1.1), the stiffness back at 1. The
    tcp error falls from ~45 um (stiffness and friction alone) to ~1 um, below the plain filter's
    ~350 um, with an honest covariance (mean NEES measured 0.65)."""
    _, ds, inp = record("sim1", "D", model_error=flexarm.effects.ModelError(d=0.2, m=0.1))
    fit = learners.fit_model(inp)
    assert fit.names == ("k_1", "k_2", "f_1", "f_2", "d_1", "d_2", "m_1", "m_2") and fit.extended
    scale = dict(zip(fit.names, fit.scale))
    np.testing.assert_allclose([scale["k_1"], scale["k_2"]], 1.0, atol=3e-3)
    np.testing.assert_allclose([scale["d_1"], scale["d_2"]], 1 / 1.2, atol=0.03)
    np.testing.assert_allclose([scale["m_1"], scale["m_2"]], 1 / 1.1, atol=0.01)
    truth = ds["P"].values
    learnt = tcp_scores(learners.rts_fit(inp), truth)
    assert learnt["rmse_mm"] < 0.005 and learnt["rmse_mm"] < 0.05 * rmse_of(kalman.ekf(inp), truth) * 1e3
    assert learnt["nees"] < 10


#: The synthetic state's decay per sample, its measurement noise's standard deviation and the
#: record's length (of the ML intensity tests).
DECAY, R_SIGMA, SAMPLES = 0.95, 0.2, 4000


def scalar_nll(y: np.ndarray, sigma: float) -> float:
    """The exact negative log-likelihood (up to a constant) of ``y`` under the scalar model
    ``x_{k+1} = DECAY x_k + w_k`` (``w ~ N(0, sigma^2)``), ``y_k = x_k + v_k`` (``v ~ N(0,
    R_SIGMA^2)``), ``x_0`` from its stationary law: half the sum of ``log S_k + nu_k^2 / S_k`` over
    a scalar Kalman filter's innovations, written here independently of the compiled filter."""
    x, p, total = 0.0, sigma**2 / (1 - DECAY**2), 0.0
    for yk in y:
        s = p + R_SIGMA**2
        nu = yk - x
        total += math.log(s) + nu * nu / s
        gain = p / s
        x, p = DECAY * (x + gain * nu), DECAY**2 * (1 - gain) * p + sigma**2
    return 0.5 * total


def scalar_record(sigma: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.empty(SAMPLES)
    x[0] = rng.standard_normal() * sigma / math.sqrt(1 - DECAY**2)
    for k in range(1, SAMPLES):
        x[k] = DECAY * x[k - 1] + sigma * rng.standard_normal()
    return x + R_SIGMA * rng.standard_normal(SAMPLES)


@pytest.mark.parametrize("sigma, seed", [(0.013, 3), (0.05, 0), (0.3, 1), (1.0, 2)])
def test_intensity_ml_recovers_a_known_process_noise(sigma, seed, monkeypatch):
    """On a linear Gaussian record with a known process-noise level the search finds the
    maximum-likelihood level: within three of its standard errors (from the likelihood's
    curvature in log sigma, Fisher's information; 0.012-0.11 here) of the truth, within a
    fifth of one of scipy's bounded search over the whole range (measured 0.12 at most), and
    the same however many points run at a time. Then with the truth below the range: its lower
    bound."""
    y = scalar_record(sigma, seed)

    def nll(s: float) -> float:
        return scalar_nll(y, s)

    found = learners.intensity_ml(nll, 0.005, 10.0)
    u, h = math.log(found), 0.01
    se = 1.0 / math.sqrt((nll(math.exp(u + h)) - 2.0 * nll(found) + nll(math.exp(u - h))) / h**2)
    assert abs(u - math.log(sigma)) < 3.0 * se, (found, se)
    whole = minimize_scalar(lambda v: nll(math.exp(v)), bounds=(math.log(0.005), math.log(10.0)),
                            method="bounded", options={"xatol": 1e-6})
    assert abs(u - whole.x) < 0.2 * se, (found, math.exp(whole.x), se)
    for workers in (1, 3):
        monkeypatch.setattr(learners, "_workers", lambda w=workers: w)
        assert learners.intensity_ml(nll, 0.005, 10.0) == found
    assert learners.intensity_ml(nll, 4.0 * sigma, 10.0) == 4.0 * sigma


def test_intensity_ml_at_the_bounds_and_where_a_pass_fails():
    """A likelihood still falling at the upper end gives the end; one that cannot be evaluated
    below some level (inf: a diverged filter) is minimised above it."""
    assert learners.intensity_ml(lambda s: -s, 0.01, 1.0) == 1.0  # the grid 0.01, 0.02, ..., 0.64, 1
    found = learners.intensity_ml(lambda s: math.inf if s < 0.1 else (math.log(s) - math.log(0.3)) ** 2, 0.01, 10.0)
    assert found == pytest.approx(0.3, rel=0.02)


def correlated_problem(rng: np.random.Generator, *, n: int = 2000, block: int = 20, rho: float = 0.5,
                       delta: float = 0.0):  # noqa: ANN201
    """A linear least-squares problem in the learners' layout (four rows per sample, blocks of
    ``block`` samples): two fitted columns, three tested ones (partly along the fitted), smooth in
    time, and noise whose blocks are independent but correlated within (a random offset per
    block carrying the fraction ``rho`` of the variance: the score's variance is then about
    ``1 + rho (4 block - 1)`` times the white one). ``delta``: the tested columns' true
    coefficient. Returns the Jacobian and the residuals after the fit of the first two columns."""
    t = np.linspace(0.0, 1.0, 4 * n)
    J1 = np.column_stack((np.ones_like(t), np.sin(2 * np.pi * t)))
    J2 = np.column_stack((np.cos(3 * np.pi * t), t ** 2, np.sin(5 * np.pi * t))) + 0.5 * J1[:, [1, 0, 1]]
    offset = np.repeat(rng.standard_normal(n // block), 4 * block)
    y = np.sqrt(1 - rho) * rng.standard_normal(4 * n) + np.sqrt(rho) * offset + J2 @ np.full(3, delta)
    r = y - J1 @ np.linalg.lstsq(J1, y, rcond=None)[0]
    return np.column_stack((J1, J2)), r


def test_score_test_is_the_sandwich_wald_statistic_of_the_wider_fit():
    """By the Frisch-Waugh-Lovell theorem the robust statistic is the Wald statistic of the wider
    least-squares fit's tested coefficients with the Huber-White covariance A^-1 B A^-1 (B from
    the wider fit's residuals, summed per block), computed here the readable way, where the
    noise is more correlated than white in every direction (rho = 0.5); the white one is the
    decrease of the cost by that fit. Where the noise of each block sums to zero (B ~ 0, less
    spread than white in every direction) the robust one is the white one."""
    J, r = correlated_problem(np.random.default_rng(1), delta=0.02)
    n_white, block, k = J.shape[0], 20, 3
    beta = np.linalg.lstsq(J, r, rcond=None)[0]
    e = r - J @ beta
    B = np.zeros((5, 5))
    for start in range(0, n_white, 4 * block):
        s = J[start:start + 4 * block].T @ e[start:start + 4 * block]
        B += np.outer(s, s)
    A_inv = np.linalg.inv(J.T @ J)
    cov = A_inv @ B @ A_inv
    wald = beta[2:] @ np.linalg.solve(cov[2:, 2:], beta[2:])
    out = learners.score_test(J, r, k, n_white, block)
    assert out.blocks == n_white // (4 * block)
    np.testing.assert_allclose(out.robust, wald, rtol=1e-9)
    np.testing.assert_allclose(out.white, r @ r - e @ e, rtol=1e-9)
    anti = e - np.repeat(e.reshape(-1, 4 * block).mean(axis=1), 4 * block)  # zero per block
    y = anti + J[:, 2:] @ np.array([0.05, 0.1, 0.0])
    flat = learners.score_test(J, y - J[:, :2] @ np.linalg.lstsq(J[:, :2], y, rcond=None)[0], k, n_white, block)
    assert flat.white > 1 and flat.robust == pytest.approx(flat.white, rel=1e-9)
    too_few = learners.score_test(J[: 4 * 3 * block], r[: 4 * 3 * block], k, 4 * 3 * block, block)
    assert too_few.blocks == 3 and too_few.robust == too_few.white  # no spread to measure from 3 blocks


def test_score_test_holds_its_size_under_correlated_noise_and_finds_a_misfit():
    """Where the tested columns are not needed, the white prediction is inflated by the noise's
    correlation (here ~40 times: its mean is ~40 k) while the robust statistic stays a chi-square
    with k = 3 degrees of freedom (mean 3 up to the (m-k-1)/m bias of B's inverse over m = 100
    blocks; 5 % above chi2's 95 % point); where they are needed it grows without the bound of
    about m that a spread measured from the misfit's own residuals would set."""
    from scipy import stats

    rng = np.random.default_rng(7)
    null = [learners.score_test(*correlated_problem(rng), 3, 8000, 20) for _ in range(400)]
    white = np.array([t.white for t in null])
    robust = np.array([t.robust for t in null])
    assert np.mean(white) > 10 * 3
    assert 2.7 < np.mean(robust) < 3.6, np.mean(robust)
    assert 0.02 < np.mean(robust > stats.chi2.ppf(0.95, 3)) < 0.1
    misfit = learners.score_test(*correlated_problem(rng, delta=3.0), 3, 8000, 20)
    assert misfit.robust > 10 * misfit.blocks, misfit

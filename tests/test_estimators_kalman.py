"""The Kalman filters and the RTS smoother (flexarm.estimators.kalman and their compiled passes).

Independent references: the accelerometer and resolver formulas of flexarm.accelerometer and
flexarm.effects at random states, a batch least-squares solution of a linear Gaussian smoothing
problem, the innovations' statistics where the filter's model is exact, and the scenarios' true
calibration (which a test may see and an estimator not).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import flexarm
from flexarm import _kernel, accelerometer, dynamics, kinematics, simulation
from flexarm.effects import ResolverRipple
from flexarm.errors import EstimatorError
from flexarm.estimators import estimator_input, kalman, tcp_scores
from flexarm.scenarios import CALIBRATION_ERROR
from roundoff import EPS, LIBRARY_ULPS


def record(name: str, path: str = "A", seed: int = 0, **overrides):  # noqa: ANN201
    sc = flexarm.scenario(name, path, seed=seed, **overrides)
    ds = flexarm.simulate(sc)
    return sc, ds, estimator_input(ds, sc)


@pytest.fixture(scope="module")
def sim1_a():
    return record("sim1")


@pytest.fixture(scope="module")
def sim4_a():
    return record("sim4")


def rmse(P, ds) -> float:  # noqa: ANN001
    return float(np.sqrt(np.mean(np.sum((P - ds["P"].values) ** 2, axis=1))))


def state(result: kalman.FilterResult, name: str) -> np.ndarray:
    return result.x[:, result.layout.names().index(name)]


# -- the measurement models ----------------------------------------------------------------------


@pytest.mark.crosscheck
def test_sensor_model_is_the_accelerometer_with_its_calibration_error():
    """The compiled reading equals docs/model.md section 4 (flexarm.accelerometer) with a mounting
    error and an offset, at random arm states, and the nominal sensor without them."""
    robot = flexarm.RobotParameters.nominal()
    rng = np.random.default_rng(1)
    out, xk = np.empty(2), np.empty(8)
    p = tuple(_kernel.pack_robot(robot).ravel())
    x = np.zeros(13)
    for _ in range(30):
        qa, qd, qdd = rng.uniform(-1, 1, 2), rng.uniform(-2, 2, 2), rng.uniform(-20, 20, 2)
        mounting = flexarm.Mounting(r=tuple(rng.uniform(-0.01, 0.01, 2)), dphi=rng.uniform(-0.05, 0.05))
        b = rng.uniform(-0.3, 0.3, 2)
        x[8:10], x[10], x[11:13] = b, mounting.dphi, mounting.r
        kin = np.array([*qa, *qd, *qdd])
        _kernel._filter_sensor(kin, x, 8, 10, p, _kernel.pack_sensor(None, robot.g), xk, out)
        ref = accelerometer.specific_force(qa, qd, qdd, robot, mounting) + b
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)
        _kernel._filter_sensor(kin, x, -1, -1, p, _kernel.pack_sensor(None, robot.g), xk, out)
        np.testing.assert_allclose(out, accelerometer.specific_force(qa, qd, qdd, robot), rtol=1e-12, atol=1e-12)


@pytest.mark.crosscheck
def test_resolver_model_holds_the_ripple_of_docs_model_section_5():
    """``A_r1 sin qm + A_r2 sin(2 qm + phi_r2)`` is the harmonic model with the coefficients
    (A_r1, 0, A_r2 cos phi_r2, A_r2 sin phi_r2)."""
    ripple = ResolverRipple(A_r1=3e-4, A_r2=2e-4, phi_r2=0.7)
    p = _kernel.pack_robot(flexarm.RobotParameters.nominal())
    x = np.zeros(16)
    coefficients = [ripple.A_r1, 0.0, ripple.A_r2 * math.cos(ripple.phi_r2), ripple.A_r2 * math.sin(ripple.phi_r2)]
    x[8:12] = x[12:16] = coefficients
    for q in np.random.default_rng(2).uniform(-0.5, 0.5, (20, 2)):
        x[2:4] = q
        qm = p[_kernel.ETA] * q
        for i in range(2):
            # the ripple's sines from the C library or NumPy (LIBRARY_ULPS of the ripple), and
            # the sum's rounding (an ulp of qm)
            tol = LIBRARY_ULPS * EPS * (ripple.A_r1 + ripple.A_r2) + EPS * abs(qm[i])
            assert _kernel._filter_resolver(x, 8, p, i) == pytest.approx(qm[i] + ripple.error(qm[i]), abs=tol)
            assert _kernel._filter_resolver(x, -1, p, i) == qm[i]


def test_layout_names_every_state_in_order():
    for layout in (kalman.PLAIN, kalman.BIAS, kalman.CALIBRATING, kalman.Layout(mounting=True)):
        nx, *starts = layout.indices()
        names = layout.names()
        assert len(names) == nx and len(set(names)) == nx
        for start, first in zip(starts, ("tau_d1", "b_xs", "dphi", "sin_1")):
            assert (start >= 0) == (first in names)
            if start >= 0:
                assert names[start] == first


# -- the smoother against batch least squares -------------------------------------------------------


def kalman_filter(Phi, Q, H, R, z, m0, P0, nd):  # noqa: ANN001, ANN201
    """A textbook linear Kalman filter storing what rts_pass reads (Phi acts on the first nd states)."""
    n, nx = z.shape[0], m0.size
    F = np.eye(nx)
    F[:nd, :nd] = Phi
    xs, xps, Ps, Pps = np.zeros((n, nx)), np.zeros((n, nx)), np.zeros((n, nx, nx)), np.zeros((n, nx, nx))
    x, P = m0.copy(), P0.copy()
    for k in range(n):
        xps[k], Pps[k] = x, P
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (z[k] - H @ x)
        P = (np.eye(nx) - K @ H) @ P
        P = 0.5 * (P + P.T)
        xs[k], Ps[k] = x, P
        x, P = F @ x, F @ P @ F.T + Q
    return xs, xps, Ps, Pps, np.broadcast_to(Phi, (n, nd, nd)).copy(), F


def test_rts_pass_is_the_batch_least_squares_solution():
    """For a linear Gaussian model the smoother's means are the minimiser of
    ``|x0 - m0|^2_P0 + sum |x_{k+1} - F x_k|^2_Q + sum |z_k - H x_k|^2_R`` and its covariances
    the diagonal blocks of the inverse of that quadratic form's Hessian."""
    rng = np.random.default_rng(3)
    n, nx, nd = 40, 3, 2  # two dynamic states, one constant (as the calibration states)
    Phi = np.array([[0.98, 0.1], [-0.2, 0.95]])
    Q = np.diag([1e-3, 2e-3, 0.0])
    H = rng.normal(size=(2, nx))
    R = np.diag([0.05, 0.1])
    m0, P0 = np.zeros(nx), np.diag([1.0, 0.5, 0.3])
    z = rng.normal(size=(n, 2))
    xs, xps, Ps, Pps, Phis, F = kalman_filter(Phi, Q, H, R, z, m0, P0, nd)
    xm, Pm, k_fail = _kernel.rts_pass(xs, xps, Ps, Pps, Phis)
    assert k_fail == n
    # batch: unknowns x_0 .. x_{n-1}; the constant state has Q = 0, so it is one unknown in
    # every x_k tied by an equality: write x_k = (d_k, c) with one shared c.
    m = nd * n + 1
    idx = [list(range(nd * k, nd * k + nd)) + [m - 1] for k in range(n)]
    A_rows, b_rows = [], []

    def add(coef: dict[int, np.ndarray], rhs: np.ndarray, cov: np.ndarray) -> None:
        W = np.linalg.cholesky(np.linalg.inv(cov))  # whitening: W^T (.)
        row = np.zeros((rhs.size, m))
        for k, M in coef.items():
            row[:, idx[k]] += M
        A_rows.append(W.T @ row)
        b_rows.append(W.T @ rhs)

    add({0: np.eye(nx)}, m0, P0)
    for k in range(n):
        add({k: H}, z[k], R)
    for k in range(n - 1):  # only the dynamic rows: the constant one is exact
        add({k + 1: np.eye(nx)[:nd], k: -F[:nd]}, np.zeros(nd), Q[:nd, :nd])
    A, b = np.vstack(A_rows), np.concatenate(b_rows)
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    cov = np.linalg.inv(A.T @ A)
    for k in range(n):
        np.testing.assert_allclose(xm[k], sol[idx[k]], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(Pm[k], cov[np.ix_(idx[k], idx[k])], rtol=1e-7, atol=1e-11)


# -- the filters on simulated records -------------------------------------------------------------


def test_innovations_are_white_where_the_model_is_exact():
    """ideal with noise only and the filter told so (measurement variances the true ones, next to
    no process noise): its innovations, whitened by the variances it predicts, have unit
    variance (measured 0.99, 0.98, 1.01, 1.06; one estimate's standard deviation is
    sqrt(2 / n) = 0.025) and no correlation from one sample to the next (measured |r| < 0.02).
    With the default settings, which add torque noise for a ripple that ideal lacks, the
    motor-angle innovations are smaller than predicted (measured 0.89, 0.82)."""
    sc, ds, inp = record("ideal", noise=flexarm.effects.MeasurementNoise())
    told = dataclasses.replace(kalman.ekf_noise(inp), r_qm=inp.noise.sigma_qm**2, torque_const=1e-10,
                               torque_rel=0.0, arm_torque=1e-6)
    white = kalman.run_filter(inp, kalman.PLAIN, told).white[100:]
    n = white.shape[0]
    np.testing.assert_allclose(np.mean(white**2, axis=0), 1.0, atol=4 * math.sqrt(2 / n))
    for j in range(4):
        assert abs(np.corrcoef(white[1:, j], white[:-1, j])[0, 1]) < 3.5 / math.sqrt(n)
    default = dataclasses.replace(kalman.ekf_noise(inp), r_qm=inp.noise.sigma_qm**2)
    default = kalman.run_filter(inp, kalman.PLAIN, default).white[100:]
    assert np.all(np.mean(default[:, :2] ** 2, axis=0) < 0.95)


def short_record(inp, n: int):
    """The first ``n`` samples of a record, as an estimator input."""
    fields = {f.name: getattr(inp, f.name) for f in dataclasses.fields(inp)}
    return type(inp)(**{k: v[:n] if isinstance(v, np.ndarray) and v.shape[:1] == (inp.n,) else v
                        for k, v in fields.items()})


def test_score_covariance_is_the_measurement_noise_through_the_filter(sim1_a):
    """The score's covariance the filter propagates (``score_jacobian``) against the same by
    finite differences: every measurement of a 100-sample record moved in turn (central, 1e-3
    of its noise), the Jacobian ``L`` of the whitened innovations in the measurements, and
    ``J^T L R L^T J`` for a random ``J`` (measured: within 0.3 %; the difference is the
    filter's dependence of its gains on the state, second order)."""
    _, _, inp = sim1_a
    short = short_record(inp, 100)
    nz = kalman.ekf_noise(short, calibrating=True)
    J = np.random.default_rng(5).standard_normal((short.n, 4, 3))
    cov = kalman.run_filter(short, kalman.CALIBRATING, nz, score_jacobian=J).score_cov
    r = np.array([nz.r_qm, nz.r_qm, nz.r_acc, nz.r_acc])
    L = np.empty((4 * short.n, 4 * short.n))
    for k in range(short.n):
        for m in range(4):
            white = []
            for step in (1e-3, -1e-3):
                qm, acc = short.qm_meas.copy(), short.acc_meas.copy()
                (qm if m < 2 else acc)[k, m % 2] += step * math.sqrt(r[m])
                moved = dataclasses.replace(short, qm_meas=qm, acc_meas=acc)
                white.append(kalman.run_filter(moved, kalman.CALIBRATING, nz).white.ravel())
            L[:, 4 * k + m] = (white[0] - white[1]) / (2e-3 * math.sqrt(r[m]))
    Jf = J.reshape(-1, 3)
    reference = Jf.T @ (L * np.tile(r, short.n)) @ L.T @ Jf
    np.testing.assert_allclose(cov, reference, atol=0.01 * np.abs(reference).max())


def test_score_covariance_is_the_information_where_the_filter_is_exact():
    """Where the filter's noise model is the record's (ideal with noise only, the filter told
    the measurement variances and next to no process noise) its whitened innovations are white
    of unit variance, so the score's covariance is ``J^T J`` for any ``J`` (the information
    equality; measured within 0.2 %; with the default settings, whose torque noise ideal lacks, 5.6 % off)."""
    _, _, inp = record("ideal", noise=flexarm.effects.MeasurementNoise())
    told = dataclasses.replace(kalman.ekf_noise(inp), r_qm=inp.noise.sigma_qm**2, torque_const=1e-10,
                               torque_rel=0.0, arm_torque=1e-6)
    J = np.random.default_rng(6).standard_normal((inp.n, 4, 3))
    cov = kalman.run_filter(inp, kalman.PLAIN, told, score_jacobian=J).score_cov
    information = J.reshape(-1, 3).T @ J.reshape(-1, 3)
    np.testing.assert_allclose(cov, information, atol=0.01 * np.abs(information).max())
    with pytest.raises(EstimatorError, match=r"score_jacobian must have shape \(3301, 4, p\)"):
        kalman.run_filter(inp, kalman.PLAIN, told, score_jacobian=J[1:])


def test_ekf_converges_to_the_truth_on_ideal_with_noise():
    """Started 1e-4 rad off on both arm angles (~0.2 mm at the tcp), the filter converges.

    Bound after the first 0.3 s: 10 um max, 3 um RMS. Reason: in ``ideal`` with noise only the
    filter's model is exact, so what is left is measurement noise through the filter. One
    motor-angle sample (sigma 5e-5 rad motor side, 2.5e-7 rad arm side) is ~0.5 um at the
    ~2 m lever; the filter weighs it as 1.7e-4 rad (it assumes the resolver ripple too), ~1.5 um.
    One accelerometer sample (0.02 m/s^2, ~0.01 rad/s^2 of arm acceleration, ~1.6 N m of spring
    torque) is a ~5e-6 rad deflection, ~10 um, but the filter averages it over the flexible modes'
    ~50-100 samples, ~1-1.5 um. A correct filter stays within a few micrometres (measured: 2.8 um
    max, 0.7 um RMS); one that does not correct its state keeps the initial ~200 um error (an
    open-loop replay of the model from the wrong start: 160-270 um), and one without the
    motor-angle correction drifts by ~0.1 mm.
    """
    sc, ds, inp = record("ideal", noise=flexarm.effects.MeasurementNoise())
    q0, _ = dynamics.static_equilibrium(inp.qa_ref[0], inp.model)
    x0 = np.concatenate((q0, np.zeros(4)))
    x0[:2] += 1e-4
    assert np.hypot(*(kinematics.forward(x0[:2], inp.model) - ds["P"].values[0])) > 100e-6
    est = kalman.ekf(inp, x0=x0)
    err = np.hypot(*(est.P - ds["P"].values).T)
    late = ds["t"].values >= 0.3
    assert err[late].max() < 10e-6, err[late].max()
    assert np.sqrt(np.mean(err[late] ** 2)) < 3e-6


def test_ekf_beats_motor_deflection_on_sim1(sim1_a):
    """Measured on sim1 A: 1.85 against 7.6 um; without the accelerometer the filter loses its edge."""
    _, ds, inp = sim1_a
    from flexarm.estimators import motor_deflection

    ekf_rmse = rmse(kalman.ekf(inp).P, ds)
    md_rmse = rmse(motor_deflection(inp).P, ds)
    assert ekf_rmse < 0.5 * md_rmse, (ekf_rmse, md_rmse)
    deaf = dataclasses.replace(kalman.ekf_noise(inp), r_acc=1e6)
    assert ekf_rmse < 0.6 * rmse(kalman.ekf(inp, deaf).P, ds)


def test_ekf_bias_learns_the_accelerometer_offset_of_sim4(sim4_a):
    """On sim4 A the offset states make the filter 2-3 times better than ``ekf`` (measured 5.0
    vs 13.0 um RMS), and the final offset is the accelerometer's error at rest.

    The truth the filter should reach is not sim4's drift (0.2, 0.2) m/s^2 alone: the
    calibration error (r = (4 mm, -5 mm), dphi = 2 deg) rotates gravity in the reading by
    ~g sin(2 deg) ~ 0.34 m/s^2, so at rest the reading is off by the mean of
    ``acc_meas - acc`` over the final rest (501 samples: the noise averages to 9e-4 m/s^2);
    the bound, 0.01 m/s^2, is 5 % of the drift.
    """
    sc, ds, inp = sim4_a
    assert rmse(kalman.ekf_bias(inp).P, ds) < 0.6 * rmse(kalman.ekf(inp).P, ds)
    xs = kalman.ekf_states(inp, bias=True)
    assert xs.shape == (inp.n, 10)
    moving = np.nonzero(np.abs(inp.qa_ref_dot).max(axis=1) > 0)[0]
    rest = slice(moving.max() + 1, inp.n)
    assert inp.n - rest.start > 400
    offset = (ds["acc_meas"].values - ds["acc"].values)[rest].mean(axis=0)
    assert np.abs(offset - 0.2).max() > 0.1  # the calibration error counts, not the drift alone
    np.testing.assert_allclose(xs[-1, 8:], offset, rtol=0, atol=0.01)
    np.testing.assert_array_equal(kalman.ekf_states(inp)[:, :2], kalman.ekf(inp).qa)
    with pytest.raises(EstimatorError, match=r"ekf-bias: x0 must be 10 finite numbers"):
        kalman.ekf_bias(inp, x0=np.zeros(8))


def test_calibrating_filter_learns_the_mounting_and_the_drift_of_sim4(sim4_a):
    """sim4's accelerometer: drift (0.2, 0.2) m/s^2, r = (4, -5) mm, dphi = 2 deg (the truth here,
    never in the estimator's input). The smoothed calibration states reach it within three of
    their own standard deviations (measured on A: 2.014 +- 0.043 deg, (4.2 +- 0.5, -5.3 +- 1.1)
    mm, (0.205, 0.195) +- 0.008 m/s^2), and where the plain filter reads the error as motion
    (13 um) the smoother of the calibrating one is within 1 um (measured 0.80 um)."""
    sc, ds, inp = sim4_a
    result = kalman.run_filter(inp, kalman.CALIBRATING, smooth=True)
    sd = np.sqrt(np.diagonal(result.P[0]))
    truth = {"dphi": CALIBRATION_ERROR.dphi, "rx": CALIBRATION_ERROR.r[0], "rz": CALIBRATION_ERROR.r[1],
             "b_xs": sc.drift[0], "b_zs": sc.drift[1]}
    for name, value in truth.items():
        j = result.layout.names().index(name)
        assert abs(result.x[0, j] - value) < 3 * sd[j], (name, result.x[0, j], value, sd[j])
        assert sd[j] < 0.3 * abs(value), (name, sd[j])  # learnt, not left at the prior
    assert rmse(kinematics.forward(result.x[:, :2], inp.model), ds) < 1.5e-6
    assert rmse(kalman.ekf(inp).P, ds) > 8e-6


def test_calibrating_filter_learns_the_resolver_ripple(sim1_a):
    """The four harmonic coefficients per joint reach the ripple of docs/model.md section 9
    (A_r1 = 2e-4 rad, A_r2 = 1e-4 rad, phi_r2 = 0.3) within three standard deviations (measured
    ~0.15e-4 and ~0.06e-4 rad), although the filter's prior knows only their size."""
    _, _, inp = sim1_a
    result = kalman.run_filter(inp, kalman.CALIBRATING, smooth=True)
    r = ResolverRipple()
    truth = [r.A_r1, 0.0, r.A_r2 * math.cos(r.phi_r2), r.A_r2 * math.sin(r.phi_r2)] * 2
    start = result.layout.names().index("sin_1")
    sd = np.sqrt(np.diagonal(result.P[0]))[start : start + 8]
    np.testing.assert_array_less(np.abs(result.x[0, start : start + 8] - truth), 3 * sd)
    assert np.all(sd < 0.3 * r.A_r1)


def test_rts_cal_on_sim1_against_the_strongest_baseline(sim1_a):
    """The issue's target on sim1: the best estimator within 0.15 of the honest motor-deflection
    (measured on A: 0.29 against 7.63 um, 0.038), the causal filter between (1.6 um), and an
    honest covariance: mean NEES 1-4 (measured 2.1 and 2.7)."""
    _, ds, inp = sim1_a
    from flexarm.estimators import motor_deflection

    base = rmse(motor_deflection(inp).P, ds)
    truth = ds["P"].values
    smooth, causal = kalman.rts_cal(inp), kalman.ekf_cal(inp)
    assert rmse(smooth.P, ds) < 0.15 * base
    assert rmse(smooth.P, ds) < rmse(causal.P, ds) < 0.5 * base
    for est in (smooth, causal):
        assert 1.0 < tcp_scores(est, truth)["nees"] < 4.0


def test_link_residual_is_what_the_model_leaves_out_on_sim1():
    """kalman.LINK_RESIDUAL_SIGMA is measured, not chosen: from the true state at every sample of
    sim1 D (replayed under the recorded torques: the recorded arm angles to the bit), one sample
    of the simulator's integrator on the controller's model, the commanded torque plus the torque
    ripple's value at the sample held (what the filters' white held motor torque stands for),
    against the true robot's; the link rates' difference times the arm inertia over ts is the
    link-side torque the filters' model leaves out (the ripple's variation within the sample,
    through the spring). Its RMS per joint (measured 0.0045 and 0.0040 N m) is at most the
    constant, and more than half of it: the constant is that residual, not a margin."""
    sc = flexarm.scenario("sim1", "D", seed=0)
    prep, ds = simulation.prepare(sc), flexarm.simulate(sc)
    inp = estimator_input(ds, sc)
    tau, ripple, ts = ds["tau_m"].values, ds["tau_ripple"].values, sc.ts
    p = _kernel.pack_robot(prep.robot, sc.controller)
    e = _kernel.pack_effects(sc.torque_ripple, sc.resolver_ripple, sc.motor_chirp, sc.tcp_force, sc.path.duration)
    p_model, e_none = _kernel.pack_robot(inp.model), np.zeros(_kernel.N_EFFECTS)
    x, residual = prep.x0.copy(), []
    for k in range(inp.n - 1):
        x_true, x_model = x.copy(), x.copy()
        _kernel.rk4_interval(x_true, tau[k], k * ts, ts, prep.n_sub, p, e)
        _kernel.rk4_interval(x_model, tau[k] + ripple[k], k * ts, ts, prep.n_sub, p_model, e_none)
        residual.append(dynamics.arm_mass_matrix(x[:2], prep.robot) @ (x_true - x_model)[4:6] / ts)
        x = x_true
        np.testing.assert_array_equal(x[:2], ds["qa"].values[k + 1])
    rms = np.sqrt(np.mean(np.square(residual), axis=0))
    assert np.all(rms <= kalman.LINK_RESIDUAL_SIGMA) and rms.max() > 0.5 * kalman.LINK_RESIDUAL_SIGMA, rms


def test_calibrating_filter_follows_a_drift_that_drifts():
    """sim5: the offset walks by ~0.1 m/s^2 over the run; the smoothed offset state follows it
    to ~0.01 m/s^2 RMS (measured 0.014, 0.007 on B), where a constant would be off by ~0.04."""
    sc, ds, inp = record("sim5", "B")
    result = kalman.run_filter(inp, kalman.CALIBRATING, smooth=True)
    j = result.layout.names().index("b_xs")
    truth = np.asarray(sc.drift) + simulation.prepare(sc).acc_drift
    err = np.sqrt(np.mean((result.x[:, j : j + 2] - truth) ** 2, axis=0))
    constant = np.sqrt(np.mean((truth - truth.mean(axis=0)) ** 2, axis=0))
    assert np.all(err < 0.02) and np.all(err < 0.5 * constant), (err, constant)


def test_bad_settings_and_start_are_refused(sim1_a):
    _, _, inp = sim1_a
    with pytest.raises(EstimatorError, match="EkfNoise.r_acc = -1.0"):
        dataclasses.replace(kalman.ekf_noise(inp), r_acc=-1.0)
    with pytest.raises(EstimatorError, match="EkfNoise.r_qm = 0"):
        dataclasses.replace(kalman.ekf_noise(inp), r_qm=0.0)
    with pytest.raises(EstimatorError, match=r"x0 must be 23 finite numbers \(qa1, qa2"):
        kalman.run_filter(inp, kalman.CALIBRATING, x0=np.zeros(8))


# -- numba's per-file cache ------------------------------------------------------------------------


def compiled_callees(dispatcher) -> list:  # noqa: ANN001
    """The compiled functions a compiled function refers to: by name (``rhs``) or as a module's
    attribute (``_kernel.rhs``), from its bytecode."""
    import dis

    from numba.core.registry import CPUDispatcher

    glob = dispatcher.py_func.__globals__
    found, obj = [], None
    for ins in dis.get_instructions(dispatcher.py_func):
        if ins.opname == "LOAD_GLOBAL":
            obj = glob.get(ins.argval)
        elif ins.opname in ("LOAD_ATTR", "LOAD_METHOD") and obj is not None:
            obj = getattr(obj, ins.argval, None)
        else:
            obj = None
            continue
        if isinstance(obj, CPUDispatcher):
            found.append(obj)
    return found


def cross_file_calls(modules) -> list[str]:  # noqa: ANN001
    from numba.core.registry import CPUDispatcher

    bad = []
    for mod in modules:
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == mod.__name__:
                here = obj.py_func.__code__.co_filename
                bad += [f"{mod.__name__}.{name} calls {c.py_func.__module__}.{c.__name__}"
                        for c in compiled_callees(obj) if c.py_func.__code__.co_filename != here]
    return bad


def test_compiled_functions_call_only_compiled_functions_of_their_own_file(tmp_path, monkeypatch):
    """numba caches each file's functions on their own: a compiled caller in another file than its
    compiled callee keeps running the old callee after the callee changes, until the cache is
    cleared. So every compiled function that calls the kernel's rhs or rk4_interval (the filters)
    lives in _kernel.py, and no compiled function anywhere calls one of another file."""
    import importlib
    import pkgutil

    modules = [importlib.import_module(m.name) for m in pkgutil.walk_packages(flexarm.__path__, "flexarm.")]
    assert cross_file_calls(modules) == []
    assert any(c is _kernel.rk4_interval for c in compiled_callees(_kernel.filter_pass))
    assert any(c is _kernel.rhs for c in compiled_callees(_kernel._filter_dynamics))
    # the check sees a violation: a compiled function of another file calling the kernel
    (tmp_path / "flexarm_stale_cache_probe.py").write_text(
        "from numba import njit\nfrom flexarm import _kernel\nfrom flexarm._kernel import rk4_interval\n\n"
        "@njit\ndef f(x, u, p, e, out):\n    _kernel.rhs(x, u, 0.0, False, p, e, out)\n\n"
        "@njit\ndef g(x, u, p, e):\n    rk4_interval(x, u, 0.0, 1e-3, 3, p, e)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    probe = importlib.import_module("flexarm_stale_cache_probe")
    assert cross_file_calls([probe]) == ["flexarm_stale_cache_probe.f calls flexarm._kernel.rhs",
                                         "flexarm_stale_cache_probe.g calls flexarm._kernel.rk4_interval"]


# -- the measurement Jacobians of the filter ----------------------------------------------------------

#: Every block on: disturbance, offset, mounting, resolver harmonics (nx = 23).
FULL_LAYOUT = kalman.Layout(disturbance=True, offset=True, mounting=True, resolver=True)


def _one_update(x0, p0, r_qm, r_acc, tau):  # noqa: ANN001, ANN202
    """P0 - P+ of one measurement update of filter_pass (one sample: no prediction after it)."""
    robot = flexarm.RobotParameters.nominal()
    _, idm, ib, im, ir = FULL_LAYOUT.indices()
    settings = np.zeros(_kernel.N_EKF)
    settings[_kernel.EKF_R_QM], settings[_kernel.EKF_R_ACC], settings[_kernel.EKF_G] = r_qm, r_acc, robot.g
    settings[_kernel.EKF_JM_ETA1], settings[_kernel.EKF_JM_ETA2] = np.asarray(robot.jm) * np.asarray(robot.eta)
    out = _kernel.filter_pass(_kernel.pack_robot(robot), np.zeros(_kernel.N_EFFECTS), settings, np.zeros((1, 2)),
                              np.zeros((1, 2)), tau[None, :], x0, p0, 1e-3, 3, idm, ib, im, ir, True,
                              np.zeros((1, 4, 0)))
    assert out[7] == 1  # k_fail: no failure
    return np.diag(p0) - out[2][0]


def _measurements(x, tau):  # noqa: ANN001, ANN202
    """The filter's four predicted measurements at state x: the motor angles with the resolver
    harmonics, and the accelerometer at the arm accelerations that the dynamics give."""
    robot = flexarm.RobotParameters.nominal()
    _, idm, ib, im, ir = FULL_LAYOUT.indices()
    p = _kernel.pack_robot(robot)
    xd, u, xk, acc = np.empty(10), np.empty(2), np.empty(8), np.empty(2)
    _kernel._filter_dynamics(x, tau, 10, idm, p, np.zeros(_kernel.N_EFFECTS), u, xd)
    kin = np.array([x[0], x[1], x[4], x[5], xd[4], xd[5]])
    _kernel._filter_sensor(kin, x, ib, im, tuple(p.ravel()), _kernel.pack_sensor(None, robot.g), xk, acc)
    return np.array([_kernel._filter_resolver(x, ir, p, 0), _kernel._filter_resolver(x, ir, p, 1), *acc])


@pytest.mark.parametrize("rows", ["motor angles", "accelerometer"])
def test_measurement_jacobian_is_that_of_the_measurement_functions(rows):
    """The filter's H (built inside filter_pass: analytic resolver terms, forward differences of
    the sensor) against central differences of the measurement functions themselves.

    H is not returned, so it is read from one measurement update: with H fixed at the prior the
    sequential scalar updates give ``P0 - P+ = P0 H^T (H P0 H^T + R)^-1 H P0`` exactly, and with
    the other rows' variance at 1e30 they leave P alone. At a state with large resolver
    coefficients (0.1-0.3, realistic ones are 1e-4) and a large mounting error and offset, so
    that every term of H matters (a flipped sign of the resolver's sin(qm) term moves P0 - P+
    by tens of per cent here, 1e-4 at realistic coefficients).
    """
    nx, idm, ib, im, ir = FULL_LAYOUT.indices()
    eta = np.asarray(flexarm.RobotParameters.nominal().eta)
    x0 = np.zeros(nx)
    x0[0:2] = (0.4, -0.3)
    x0[2:4] = x0[0:2] + 1e-3  # the spring deflected by 1 mrad
    x0[4:8] = (0.5, -0.4, 0.6, -0.35)  # rates away from the friction's smoothed zero
    x0[idm : idm + 2] = (0.3, -0.2)
    x0[ib : ib + 2] = (0.8, -0.6)
    x0[im : im + 3] = (0.3, 0.15, -0.1)
    x0[ir : ir + 8] = (0.2, -0.3, 0.25, 0.15, -0.25, 0.3, 0.1, -0.2)
    for q in eta * x0[2:4]:
        assert min(abs(math.sin(q)), abs(math.cos(q)), abs(math.sin(2 * q)), abs(math.cos(2 * q))) > 0.2
    tau = np.array([3.0, -1.5])
    # central differences of the measurement functions
    steps = np.full(nx, 1e-6)
    steps[4:8], steps[idm : idm + 2] = 1e-5, 1e-4
    H = np.empty((4, nx))
    for j in range(nx):
        dx = np.zeros(nx)
        dx[j] = steps[j]
        H[:, j] = (_measurements(x0 + dx, tau) - _measurements(x0 - dx, tau)) / (2 * steps[j])
    if rows == "motor angles":
        r, h, rtol = np.array([1e-3, 1e-3]), H[:2], 1e-7  # analytic in the filter: round-off only
        r_qm, r_acc = 1e-3, 1e30
        assert np.count_nonzero(h) == 10  # per joint: its motor angle and its 4 harmonics
    else:
        r, h, rtol = np.array([1e-2, 1e-2]), H[2:], 1e-4  # forward differences in the filter
        r_qm, r_acc = 1e30, 1e-2
    # prior variances that make every column count: p0_j |h_j|^2 about r
    size = np.abs(h).max(axis=0)
    p0 = r[0] / np.where(size > 0, size, 1.0) ** 2
    D = _one_update(x0, p0, r_qm, r_acc, tau)
    P0 = np.diag(p0)
    want = P0 @ h.T @ np.linalg.solve(h @ P0 @ h.T + np.diag(r), h @ P0)
    scale = np.sqrt(np.outer(p0, p0))  # relative to the prior
    assert np.abs(want / scale).max() > 0.1
    np.testing.assert_allclose(D / scale, want / scale, rtol=0, atol=rtol)

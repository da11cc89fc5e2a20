"""The closed-loop simulation (docs/model.md sections 5, 8 and 10).

Independent references: a closed loop written here from the public model functions with the
robot integrated by scipy's DOP853 at tight tolerances, an open-loop replay of recorded torques,
the sensor and effect formulas applied to the recorded motion, the PID law recomputed from the
recorded signals, and statistics of the noise.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp

from flexarm import _kernel, accelerometer, dynamics, effects, kinematics, metrics, paths, simulate, simulation
from flexarm.controllers import Pid
from flexarm.errors import ParameterError, ScenarioError, SimulationError
from flexarm.parameters import TS_RANGE, ControllerParameters, RobotParameters
from flexarm.scenarios import CALIBRATION_ERROR, MIN_TCP_ACCURACY, TCP_ACCURACY, scenario
from roundoff import LIBRARY_ULPS, assert_within

P0 = RobotParameters.nominal()
TS = 1e-3
#: The two engines' closed loops, relative to each signal's scale (~4500 ulps: the states
#: integrate the libraries' per-call differences over every RK4 stage of the run; measured at
#: most 5 ulps for the states and 700 for the torques with AVX2; the torques' own bound is
#: derived from the controller in test_engines_agree_with_every_effect).
ROUND_OFF = 1e-12
SEED = 1
#: A short path that moves both joints fast (peak tcp speed ~1.8 m/s): 700 samples.
SHORT = paths.cartesian_path([(1.25, 0.70), (1.45, 1.00)], [0.4], hold=(0.05, 0.15), name="short")


@pytest.fixture(scope="module")
def runs() -> dict[str, xr.Dataset]:
    return {name: simulate(scenario(name, "A", seed=SEED)) for name in ("sim1", "sim2", "sim3", "sim4", "ideal")}


def tcp_err(ds) -> np.ndarray:
    return metrics.tcp_error(ds).values


# -- a tight-tolerance closed loop written from the public functions ---------------------------------


def tight_closed_loop(sc, rtol: float = 1e-12, atol: float = 1e-14) -> dict[str, np.ndarray]:
    """The sampled closed loop with the robot integrated by DOP853 per sample interval.

    Same controller (flexarm.controllers.Pid), same measurement (noise streams of
    simulation.prepare, resolver ripple), same continuous effects (torque ripple with the
    current motor angle, chirp, tcp force), but the integration is scipy's; an interval is
    split where the tcp force switches, so the integrator never steps over a discontinuity.
    """
    prep = simulation.prepare(sc)
    robot, ts = prep.robot, sc.ts
    eta = np.asarray(robot.eta)
    n = prep.sample.t.size
    t_end = sc.path.duration
    pid = Pid(sc.controller)
    force = sc.tcp_force

    def rhs(t, x, tau_m, f_tcp):
        u = tau_m
        if sc.torque_ripple is not None:
            u = u + sc.torque_ripple.torque(eta * x[2:4], tau_m)
        if sc.motor_chirp is not None:
            u = u + sc.motor_chirp.torque(t, t_end)
        qdd = dynamics.forward_dynamics(x[:4], x[4:], u, robot, tcp_force=f_tcp)
        return np.concatenate((x[4:], qdd))

    x = prep.x0.copy()
    out = {k: np.empty((n, 2)) for k in ("qa", "qm", "tau_m")}

    def diverging(t, x, *args):  # a terminal event: a deflection far beyond any physical one
        return _kernel.MAX_DEFLECTION - np.abs(x[:2] - x[2:4]).max()

    diverging.terminal = True
    for k in range(n):
        t = k * ts
        # divergence guard: a diverging loop fails here at once, instead of DOP853 creeping on for minutes
        if not (np.all(np.isfinite(x)) and np.abs(x[:2] - x[2:4]).max() < _kernel.MAX_DEFLECTION):
            raise AssertionError(f"the reference loop diverged at t = {t:.4f} s")
        qm = eta * x[2:4]
        meas = qm + prep.qm_noise[k]
        if sc.resolver_ripple is not None:
            meas = meas + sc.resolver_ripple.error(qm)
        tau_m = pid.update(prep.ff.qm_ref[k], meas, prep.ff.tau_ffw[k])
        out["qa"][k], out["qm"][k], out["tau_m"][k] = x[:2], qm, tau_m
        if k + 1 == n:
            break
        cuts = [t, t + ts]
        if force is not None:
            cuts[1:1] = [c for c in (force.t_on, force.t_off) if t < c < t + ts]
        for a, b in zip(cuts[:-1], cuts[1:]):
            f_tcp = force.force(0.5 * (a + b)) if force is not None else None
            sol = solve_ivp(rhs, (a, b), x, method="DOP853", rtol=rtol, atol=atol, args=(tau_m, f_tcp),
                            events=diverging)
            assert sol.success, sol.message
            x = sol.y[:, -1]
            if sol.status == 1:  # the event ended it
                raise AssertionError(f"the reference loop diverged at t = {sol.t[-1]:.4f} s")
    out["P"] = kinematics.forward(out["qa"], robot)
    return out


@pytest.mark.slow
def test_integration_accuracy_sim1():
    """docs/model.md section 8: the tcp trajectory is within 1 um of a tight-tolerance solution (sim1).

    The motor angles follow at the same arm-side accuracy (x eta on the motor side): measured
    4.6e-6 rad, a tenth of the measurement noise, and the PID's torque (Kd/Ts = 500 N m/rad)
    1.7e-4 N m; a tighter budget tightens them too (0.1 um: 4.3e-8 rad, 2.7e-6 N m).
    """
    sc = scenario("sim1", SHORT, seed=SEED)
    ref = tight_closed_loop(sc)
    for budget, qm_tol, tau_tol in ((TCP_ACCURACY, 1e-5, 5e-4), (1e-7, 2e-7, 1e-5)):
        ds = simulate(sc.replace(tcp_accuracy=budget))
        err = np.hypot(*(ds["P"].values - ref["P"]).T)
        assert err.max() < budget
        np.testing.assert_allclose(ds["qm"].values, ref["qm"], rtol=0, atol=qm_tol)
        np.testing.assert_allclose(ds["tau_m"].values, ref["tau_m"], rtol=0, atol=tau_tol)
    # the run is not trivial: it moves, and the ripple acts
    assert np.hypot(*(ds["P"].values[-1] - ds["P"].values[0])) > 0.3
    assert np.abs(ds["u_m"] - ds["tau_m"]).max() > 0.01


@pytest.mark.slow
@pytest.mark.parametrize("t_on, t_off", [(0.2, 0.4), (0.20031, 0.40047)], ids=["on-grid", "off-grid"])
def test_integration_accuracy_tcp_force(t_on, t_off):
    """docs/model.md section 8 with a tcp force switching on and off, on and between samples, against the tight solution."""
    sc = scenario("sim1", SHORT, seed=SEED, tcp_force=effects.TcpForce(t_on=t_on, t_off=t_off))
    ref = tight_closed_loop(sc)
    err = np.hypot(*(simulate(sc)["P"].values - ref["P"]).T)
    assert err.max() < 1e-6


@pytest.mark.slow
def test_open_loop_replay():
    """The recorded u_m of an ideal run, replayed open loop, reproduces the tcp within 1 um.

    The robot is unstable in open loop while it moves: the Stribeck friction has a negative slope
    at low motor speed, so a replay amplifies every small difference exponentially: here the
    integration error of the run, which the closed loop keeps at its budget (0.06 um on this
    path at the default), grows 2-5 times beyond it in the replay (measured: 4.6 um at the
    default budget, 0.33 um at 0.1 um, 0.02 um at 0.01 um; on path D round-off alone grows to
    ~7 um). So the replay needs a tighter budget than the closed loop, and runs on path A only;
    the closed-loop comparisons above are the accuracy tests proper.
    """
    sc = scenario("ideal", "A", seed=SEED, tcp_accuracy=1e-7)
    ds = simulate(sc)
    prep = simulation.prepare(sc)
    robot = prep.robot
    # the recorded initial state is the static equilibrium at the path start
    q0, um0 = dynamics.static_equilibrium(prep.sample.qa[0, 0], robot)
    np.testing.assert_array_equal(prep.x0[:4], q0)
    np.testing.assert_array_equal(prep.x0[4:], 0.0)
    np.testing.assert_allclose(dynamics.forward_dynamics(q0, np.zeros(4), um0, robot), 0.0, atol=1e-9)
    np.testing.assert_array_equal(ds["qa"].values[0], prep.sample.qa[0, 0])
    np.testing.assert_allclose(ds["qm"].values[0], np.asarray(robot.eta) * q0[2:], rtol=1e-15)

    u = ds["u_m"].values

    def rhs(t, x, um):
        return np.concatenate((x[4:], dynamics.forward_dynamics(x[:4], x[4:], um, robot)))

    x = prep.x0.copy()
    qa = np.empty_like(u)
    for k in range(u.shape[0]):
        qa[k] = x[:2]
        if k + 1 < u.shape[0]:
            sol = solve_ivp(rhs, (k * TS, (k + 1) * TS), x, method="DOP853", rtol=1e-12, atol=1e-14,
                            args=(u[k],))
            x = sol.y[:, -1]
    err = np.hypot(*(kinematics.forward(qa, robot) - ds["P"].values).T)
    assert err.max() < 1e-6


# -- the two engines -----------------------------------------------------------------------------------


@pytest.mark.crosscheck
def test_engines_agree_with_every_effect():
    """Compiled kernel and NumPy reference loop agree to round-off with every effect on.

    Their sines, tanh and exp come from different libraries (LIBRARY_ULPS apart), which the loop
    integrates over the run's RK4 stages: every signal within ROUND_OFF of its scale (measured:
    at most 5 ulps for the states and 700 ulps for the torques with AVX2, and about 4500 for
    the torques with AVX-512). The commanded torque ``tau_ffw + PID(qm_ref - qm_meas)`` turns
    the measured angles' difference into its own through the PID's gain, ``Kp + Ki Ts n +
    2 Kd / Ts`` (n samples, the sum and the difference of the error), on top of the
    feed-forward's: its bound is that, from the difference measured in ``qm_meas``, and the
    applied torque's adds the ripple's."""
    p = paths.cartesian_path([(1.30, 0.80), (1.35, 0.84)], [0.15], hold=(0.05, 0.05), name="tiny")
    sc = scenario("sim2", p, seed=5, motor_chirp=effects.MotorChirp(),
                  tcp_force=effects.TcpForce(t_on=0.08, t_off=0.1705), drift=(0.1, -0.2))
    assert sc.torque_ripple and sc.resolver_ripple and sc.noise and sc.model_error and sc.mounting
    a = simulate(sc)
    b = simulate(sc, engine="reference")
    n = a.sizes["t"]
    assert n == 251
    tol = {name: ROUND_OFF * max(1.0, np.abs(a[name].values).max()) for name in a.data_vars}
    g, ts = sc.controller, sc.ts
    gain = np.abs(g.Kp) + np.abs(g.Ki) * ts * n + 2.0 * np.abs(g.Kd) / ts
    angles = np.abs(a["qm_meas"].values - b["qm_meas"].values).max(axis=0) + tol["qm_ref"]
    tol["tau_m"] = tol["tau_ffw"] + gain * angles
    tol["u_m"] = tol["tau_m"] + tol["tau_ripple"]
    for name in a.data_vars:
        diff = np.abs(a[name].values - b[name].values)
        assert np.all(diff <= tol[name]), f"{name}: differ by {diff.max():.3g}, bound {np.max(tol[name]):.3g}"
    assert a.attrs == b.attrs
    # the effects are on: force and chirp change the motion, ripple the torque
    assert np.abs(a["u_m"] - a["tau_m"]).max() > 0.1


@pytest.mark.crosscheck
@pytest.mark.parametrize("path", ["A", "B", "C", "D", "csv", "joint"])
def test_preparation_engines_agree(path, tmp_path):
    """The compiled preparation (IK and arm-torque Taylor coefficients, friction) equals the Jet route.

    Under sim2's model errors, so that the feed-forward's model is not the robot.
    """
    if path == "csv":
        f = tmp_path / "wave.csv"
        t = np.linspace(0.3, 3.3, 121)
        u = (t - 0.3) / 3.0
        rows = np.column_stack((t, 1.35 + 0.12 * np.sin(4 * np.pi * u) * np.sin(np.pi * u),
                                0.85 + 0.12 * np.sin(6 * np.pi * u) * np.sin(np.pi * u)))
        f.write_text("t,x,z\n" + "".join(f"{a:.4f},{b:.5f},{c:.5f}\n" for a, b, c in rows))
        path = str(f)
    elif path == "joint":
        path = paths.joint_path([(-0.15, 0.29), (0.1, -0.2), (-0.1, 0.1)], [0.8, 0.7], name="joint")
    sc = scenario("sim2", path)
    a, b = simulation.prepare(sc), simulation.prepare(sc, engine="reference")
    # the angles: kinematics.inverse's atan2 from the C library or NumPy (LIBRARY_ULPS of angles
    # up to pi, three roundings), and their derivatives from those, order by order
    for k in range(5):
        scale = max(np.abs(b.sample.qa[k]).max(), np.pi if k == 0 else 0.0)
        assert_within(a.sample.qa[k], b.sample.qa[k], 4 * LIBRARY_ULPS, scale, err_msg=f"qa^({k})")
    np.testing.assert_array_equal(a.sample.P, b.sample.P)  # the same arithmetic, no library function
    # qm_ref = eta (qa - dq) carries qa's bound; its rate and the torques the sines and cosines
    # of the arm torque and the friction's tanh and exp, and the deflection ODE, which takes
    # tau_arm's rate and integrates it (relative bounds in ulps of each array's largest value)
    eta = max(sc.ffw_robot.eta)
    assert_within(a.ff.qm_ref, b.ff.qm_ref, 4 * LIBRARY_ULPS + 1, max(np.abs(b.ff.qm_ref).max(), eta * np.pi),
                  err_msg="qm_ref")
    for name, ulps in (("qm_ref_dot", 45), ("tau_arm", 45), ("tau_ffw", 4500)):
        assert_within(getattr(a.ff, name), getattr(b.ff, name), ulps, err_msg=name)
    for k, ulps in enumerate((450, 4500, 4.5e5)):  # dq'' differentiates the arm torque twice
        assert_within(a.ff.dq[k], b.ff.dq[k], ulps, err_msg=f"dq^({k})")


# -- docs/model.md section 8: sub-steps from the accuracy budget ----------------------------------


def _tcp_at(prep: simulation.Prepared, n_sub: int) -> np.ndarray:
    sc = prep.scenario
    p = _kernel.pack_robot(prep.robot, sc.controller)
    e = _kernel.pack_effects(sc.torque_ripple, sc.resolver_ripple, sc.motor_chirp, sc.tcp_force, sc.path.duration)
    out, status, *_ = _kernel.closed_loop(p, e, prep.ff.qm_ref, prep.ff.tau_ffw, prep.qm_noise, prep.x0, sc.ts, n_sub)
    assert status == _kernel.OK
    return kinematics.forward(out[_kernel.QA], prep.robot)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ideal", "sim1", "sim2"])
def test_default_substeps_meet_the_budget(name):
    """The default sub-steps keep the tcp within 1 um of a run with 64 sub-steps per 1 ms, on A-D.

    64 sub-steps are converged to ~0.01 um (they agree with DOP853 at rtol 1e-12 to that;
    benchmarks/RESULTS.md). Measured worst of the default: 0.14 um (sim2, B).
    """
    for path in "ABCD":
        prep = simulation.prepare(scenario(name, path))
        assert prep.n_sub == 3
        ds = simulate(prep.scenario)
        err = np.hypot(*(ds["P"].values - _tcp_at(prep, 64)).T)
        assert err.max() < TCP_ACCURACY, (path, err.max())


@pytest.mark.slow
def test_a_tighter_budget_is_met():
    """tcp_accuracy = 0.1 um: more sub-steps, and within 0.1 um of 128 sub-steps (sim2 on D, with the chirp)."""
    sc = scenario("sim2", "D", tcp_accuracy=1e-7, motor_chirp=effects.MotorChirp())
    prep = simulation.prepare(sc)
    assert prep.n_sub == 7
    err = np.hypot(*(simulate(sc)["P"].values - _tcp_at(prep, 128)).T)
    assert err.max() < 1e-7


def test_substeps_follow_the_fastest_dynamics():
    """The count follows the friction's rate, the sample period and the budget (docs/model.md section 8)."""
    nominal = P0
    assert simulation.substeps(1e-3, nominal) == 3
    assert simulation.substeps(2e-3, nominal) == 6  # the step, not the count, is what matters
    assert simulation.substeps(5e-4, nominal) == 2
    # twice the friction's slope (or half the motor inertia): twice the steps
    assert simulation.substeps(1e-3, nominal.replace(alpha=(100.0, 100.0))) == 6
    assert simulation.substeps(1e-3, nominal.replace(jm=tuple(v / 2 for v in nominal.jm))) == 6
    # without friction the springs set the step; 100 times stiffer springs need more
    frictionless = dynamics.ModelComplexity(friction=False).apply(nominal)
    assert simulation.substeps(1e-3, frictionless) == 1
    stiff = frictionless.replace(k_low=tuple(100 * v for v in nominal.k_low), k_high=tuple(100 * v for v in nominal.k_high))
    assert simulation.substeps(1e-3, stiff) == math.ceil(1e-3 * simulation.spring_frequency(stiff) / simulation.SPRING_STEP)
    assert simulation.substeps(1e-3, stiff) > 3
    # a tighter budget: steps shorter by (budget / 1 um)^(1/3)
    assert simulation.substeps(1e-3, nominal, tcp_accuracy=1e-7) == 7
    assert simulation.substeps(1e-3, nominal, tcp_accuracy=1e-9) == 29


@pytest.mark.parametrize("change, words", [
    (dict(k_low=(1e308, 1e308), k_high=(1e308, 1e308)), ["spring_frequency = 5.4e+153 rad/s", "k_high = [1e+308, 1e+308]"]),
    (dict(k_low=(1e12, 1e12), k_high=(1e12, 1e12)), ["spring_frequency = 5.4e+05 rad/s", "needs 1.08e+03 RK4 steps"]),
    (dict(jm=(1e-300, 1e-300)), ["friction_rate = 2.5e+301 1/s", "jm = [1e-300, 1e-300]"]),
    (dict(f_c=(1e308, 1e308), alpha=(1e308, 1e308)), ["friction_rate = inf 1/s", "an unbounded number of RK4 steps"]),
    (dict(d=(1e-6, 1e-6)), ["feed-forward's deflection ODE, of rate k_high / d = 1e+12 1/s", "d = [1e-06, 1e-06]"]),
    (dict(l=(1e308, 1e308)), ["spring_frequency = inf rad/s", "an unbounded number of RK4 steps"]),  # an OverflowError
    (dict(l=(1e100, 1e100)), ["spring_frequency = inf rad/s"]),  # the arm's eigenvalue 0 by round-off: a ZeroDivisionError
])
def test_a_robot_too_stiff_to_integrate_is_refused_before_anything_runs(change, words, monkeypatch):
    """More than MAX_SUBSTEPS RK4 steps per sample: one line naming the rate and the parameters, no warning,
    before the path is sampled or a kernel called (a 68-line numba TypingError, or minutes of running, before)."""
    sc = scenario("sim1", "A", robot=P0.replace(**change))
    monkeypatch.setattr(type(sc.path), "sample", lambda *a, **k: pytest.fail("the path was sampled"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NumPy overflow warning on the way
        with pytest.raises(ParameterError) as info:
            simulate(sc)
    text = str(info.value)
    assert text.startswith("scenario sim1 on path A: ") and "\n" not in text
    assert f"more than MAX_SUBSTEPS = {simulation.MAX_SUBSTEPS}" in text
    for w in words:
        assert w in text, (w, text)


def test_an_absurd_gear_ratio_diverges_without_numpy_warnings():
    """eta = 1e308 overflows eta^2 in the step rule: the rates say so quietly (NumPy's overflow warnings
    came before the error), and the run ends with its one-line divergence."""
    sc = scenario("sim1", SHORT, robot=P0.replace(eta=(1e308, 1e308)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the reflected damping d / eta^2 vanishes: the friction's slope over the motor inertia is left
        assert simulation.friction_rate(sc.robot) == pytest.approx(
            max((P0.f_d[i] + P0.f_c[i] * P0.alpha[i]) / P0.jm[i] for i in range(2)), rel=1e-12)
        with pytest.raises(SimulationError, match="diverged at t = "):
            simulate(sc)


@pytest.mark.parametrize("name", ["sigma_qm", "sigma_acc"])
def test_a_noise_level_that_overflows_is_refused_without_warnings(name):
    sc = scenario("sim1", SHORT, noise=effects.MeasurementNoise(**{name: 1e308}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ParameterError, match=rf"^scenario sim1 on path short: MeasurementNoise.{name} = 1e\+308 overflows"):
            simulate(sc)


def test_the_step_cap_admits_every_nominal_setting():
    """The nominal robot at the longest sample period and the tightest budget: under the cap, as documented."""
    n = simulation.substeps(TS_RANGE[1], P0, tcp_accuracy=MIN_TCP_ACCURACY)
    assert n == 289 and n <= simulation.MAX_SUBSTEPS


def test_the_filter_refuses_a_model_too_stiff_to_integrate():
    """The EKF integrates its model with the same rule: a model over the cap is an EstimatorError naming the filter."""
    from flexarm.errors import EstimatorError
    from flexarm.estimators import estimator_input, kalman

    sc = scenario("sim1", SHORT)
    inp = estimator_input(simulate(sc), sc)
    stiff = dataclasses.replace(inp, model=inp.model.replace(jm=(1e-12, 1e-12)))
    with pytest.raises(EstimatorError, match=r"^ekf: its model of the robot: the motors' friction_rate = .* more than MAX_SUBSTEPS"):
        kalman.ekf(stiff)


def test_friction_rate_is_the_stiff_eigenvalue():
    """friction_rate is the largest eigenvalue magnitude of the dynamics' Jacobian at rest (finite differences)."""
    q0, um0 = dynamics.static_equilibrium([-0.15, 0.29], P0)
    x0 = np.concatenate((q0, np.zeros(4)))

    def f(x):
        return np.concatenate((x[4:], dynamics.forward_dynamics(x[:4], x[4:], um0, P0)))

    h = 1e-7
    jac = np.column_stack([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(8)])
    fastest = np.abs(np.linalg.eigvals(jac)).max()
    assert abs(fastest / simulation.friction_rate(P0) - 1) < 1e-3


@pytest.mark.parametrize("bad", [0.0, -1e-6, 2e-6, 1e-10, float("nan"), "1e-6", True, None])
def test_tcp_accuracy_is_validated(bad):
    with pytest.raises(ScenarioError, match="tcp_accuracy"):
        scenario("sim1", "A", tcp_accuracy=bad)


def test_unknown_engine():
    with pytest.raises(ValueError, match="engine"):
        simulate(scenario("ideal", SHORT), engine="fast")


# -- docs/model.md section 7 and 10: the ideal machinery check -------------------------------------------------------------


@pytest.fixture(scope="module")
def ideal_runs() -> dict[str, xr.Dataset]:
    return {name: simulate(scenario("ideal", name)) for name in "ABCD"}


@pytest.mark.parametrize("name", "ABCD")
def test_ideal_tracks(name, ideal_runs):
    ds = ideal_runs[name]
    s = metrics.summary(ds)
    assert s["tcp_err_max_mm"] < 0.2
    # ideal: the applied torque is the commanded one, exactly
    np.testing.assert_array_equal(ds["u_m"].values, ds["tau_m"].values)
    np.testing.assert_array_equal(ds["acc_meas"].values, ds["acc"].values)
    np.testing.assert_array_equal(ds["qm_meas"].values, ds["qm"].values)
    # motor torques within about 25 N m (docs/model.md section 9)
    assert max(s["tau_m_peak_1_Nm"], s["tau_m_peak_2_Nm"]) < 26.0


def test_elbow_down_path_tracks():
    """An elbow-down path through qa2 = pi (the IK must be continuous in time) runs and tracks."""
    p = paths.cartesian_path([(1.30, 0.80), (1.40, 0.95)], [0.5], hold=(0.1, 0.1), elbow="down")
    ds = simulate(scenario("ideal", p))
    assert np.all(np.cos(ds["qa"].values[:, 1]) < 0)
    assert tcp_err(ds).max() < 2e-4


def test_ideal_starts_on_reference(runs):
    ds = runs["ideal"]
    np.testing.assert_allclose(ds["P"].values[0], ds["P_ref"].values[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(ds["qm"].values[0], ds["qm_ref"].values[0], rtol=0, atol=1e-12)
    # at rest the accelerometer sees gravity only
    phi = ds["qa"].values[0].sum()
    np.testing.assert_allclose(ds["acc"].values[0], (-9.81 * np.sin(phi), 9.81 * np.cos(phi)), atol=1e-9)


# -- recorded signals against their definitions ----------------------------------------------------------


def test_pid_recomputed_from_recorded_signals(runs):
    for name in ("sim1", "sim2"):
        ds = runs[name]
        pid = Pid(ControllerParameters.nominal())
        tau = np.array([pid.update(r, m, f) for r, m, f in
                        zip(ds["qm_ref"].values, ds["qm_meas"].values, ds["tau_ffw"].values)])
        np.testing.assert_allclose(tau, ds["tau_m"].values, rtol=1e-12, atol=1e-11)


def test_applied_torque_is_commanded_plus_ripple(runs):
    ds = runs["sim1"]
    qm, tau = ds["qm"].values, ds["tau_m"].values
    np.testing.assert_allclose(ds["u_m"].values, tau + effects.TorqueRipple().torque(qm, tau), rtol=0, atol=1e-12)
    # with the chirp, the chirp adds at the sample instants
    sc = scenario("sim1", SHORT, motor_chirp=effects.MotorChirp())
    d = simulate(sc)
    qm, tau, t = d["qm"].values, d["tau_m"].values, d["t"].values
    expected = tau + effects.TorqueRipple().torque(qm, tau) + effects.MotorChirp().torque(t, SHORT.duration)
    np.testing.assert_allclose(d["u_m"].values, expected, rtol=0, atol=1e-12)


def test_reference_signals_match_feedforward(runs):
    ds = runs["sim1"]
    prep = simulation.prepare(scenario("sim1", "A", seed=SEED))
    np.testing.assert_array_equal(ds["qm_ref"].values, prep.ff.qm_ref)
    np.testing.assert_array_equal(ds["tau_ffw"].values, prep.ff.tau_ffw)
    np.testing.assert_array_equal(ds["qa_ref"].values, prep.sample.qa[0])
    np.testing.assert_array_equal(ds["P_ref"].values, prep.sample.P[0])
    np.testing.assert_allclose(ds["P"].values, kinematics.forward(ds["qa"].values, P0), rtol=0, atol=1e-15)


def test_acc_is_specific_force(runs):
    for name in ("sim1", "sim2", "ideal"):
        ds = runs[name]
        acc = accelerometer.specific_force(ds["qa"].values, ds["qa_dot"].values, ds["qa_ddot"].values, P0)
        np.testing.assert_allclose(ds["acc"].values, acc, rtol=0, atol=1e-12)


def _assert_white_noise(e: np.ndarray, sigma: float) -> None:
    n = e.shape[0]
    assert np.all(np.abs(e.mean(axis=0)) < 5 * sigma / np.sqrt(n))
    assert np.all(np.abs(e.std(axis=0) / sigma - 1) < 5 / np.sqrt(2 * n))
    # white: lag-1 autocorrelation ~ 0
    for j in range(e.shape[1]):
        x = e[:, j] - e[:, j].mean()
        assert abs(np.dot(x[1:], x[:-1]) / np.dot(x, x)) < 5 / np.sqrt(n)


def test_acc_noise_sim1(runs):
    ds = runs["sim1"]
    _assert_white_noise(ds["acc_meas"].values - ds["acc"].values, 0.02)


@pytest.mark.parametrize("name, drift", [("sim3", 0.1), ("sim4", 0.2)])
def test_acc_drift_and_calibration(runs, name, drift):
    ds = runs[name]
    qa, qd, qdd = ds["qa"].values, ds["qa_dot"].values, ds["qa_ddot"].values
    true_mount = accelerometer.specific_force(qa, qd, qdd, P0, CALIBRATION_ERROR)
    residual = ds["acc_meas"].values - true_mount - drift
    _assert_white_noise(residual, 0.02)
    # the mean offset is the drift plus the calibration error's effect (2 deg of gravity: ~0.34)
    offset = (ds["acc_meas"] - ds["acc"]).values.mean(axis=0)
    expected = drift + (true_mount - ds["acc"].values).mean(axis=0)
    np.testing.assert_allclose(offset, expected, atol=5 * 0.02 / np.sqrt(qa.shape[0]))
    assert abs(offset[0] - drift) > 0.2  # the calibration error shows
    # the accelerometer noise is the same stream as in sim1 (one generator per effect)
    sim1 = runs["sim1"]
    np.testing.assert_allclose(residual, sim1["acc_meas"].values - sim1["acc"].values, rtol=0, atol=1e-12)


def test_sim4_minus_sim3_is_the_drift(runs):
    diff = runs["sim4"]["acc_meas"].values - runs["sim3"]["acc_meas"].values
    np.testing.assert_allclose(diff, 0.1, rtol=0, atol=1e-12)


def test_motor_angle_noise_sim1(runs):
    ds = runs["sim1"]
    qm = ds["qm"].values
    noise = ds["qm_meas"].values - qm - effects.ResolverRipple().error(qm)
    _assert_white_noise(noise, 5e-5)
    prep = simulation.prepare(scenario("sim1", "A", seed=SEED))
    np.testing.assert_allclose(noise, prep.qm_noise, rtol=0, atol=1e-12)


# -- the random streams: one per effect, independent of each other ----------------------------------

def test_switching_one_noise_off_leaves_the_other_bit_identical():
    """Accelerometer noise off: qm_meas unchanged, bit for bit; motor-angle noise off: the accelerometer noise unchanged."""
    sc = scenario("sim1", SHORT, seed=SEED)
    both = simulate(sc)
    no_acc = simulate(sc.replace(noise=effects.MeasurementNoise(sigma_acc=0.0)))
    no_qm = simulate(sc.replace(noise=effects.MeasurementNoise(sigma_qm=0.0)))
    np.testing.assert_array_equal(no_acc["qm_meas"].values, both["qm_meas"].values)
    np.testing.assert_array_equal(no_acc["acc_noise"].values, 0.0)
    np.testing.assert_array_equal(no_qm["acc_noise"].values, both["acc_noise"].values)
    np.testing.assert_array_equal(no_qm["qm_noise"].values, 0.0)
    assert np.abs(no_qm["qm_meas"].values - both["qm_meas"].values).max() > 1e-5  # it was on


def test_each_stream_is_a_sequence_in_time():
    """A shorter run of the same seed sees the same noise at the same samples, in each stream.

    Drawing both noises from one generator, one after the other, breaks this for the second
    (its draws would start after the first's, whose number depends on the run's length).
    """
    short = paths.cartesian_path([(1.25, 0.70), (1.45, 1.00)], [0.4], hold=(0.05, 0.05), name="shorter")
    a, b = simulate(scenario("ideal", SHORT, seed=SEED, noise=effects.MeasurementNoise())), simulate(
        scenario("ideal", short, seed=SEED, noise=effects.MeasurementNoise()))
    n = b.sizes["t"]
    assert n < a.sizes["t"]
    for name in ("qm_noise", "acc_noise"):
        np.testing.assert_array_equal(b[name].values, a[name].values[:n], err_msg=name)


def test_the_streams_are_uncorrelated():
    """Motor-angle and accelerometer noise: correlation ~0 (within 5 standard errors) at lags -2..2, every axis pair."""
    ds = simulate(scenario("ideal", "A", seed=SEED, noise=effects.MeasurementNoise()))
    qm, acc = ds["qm_noise"].values / 5e-5, ds["acc_noise"].values / 0.02
    n = qm.shape[0]
    for i in range(2):
        for j in range(2):
            for lag in range(-2, 3):
                x = qm[max(lag, 0): n + min(lag, 0), i]
                y = acc[max(-lag, 0): n - max(lag, 0), j]
                r = np.corrcoef(x, y)[0, 1]
                assert abs(r) < 5 / np.sqrt(n), (i, j, lag, r)


def test_true_motion_independent_of_accelerometer(runs):
    """sim1, sim3, sim4 share the control, hence the true motion, bit for bit (docs/model.md section 10)."""
    for name in ("sim3", "sim4"):
        for var in ("P", "qa", "qa_dot", "qa_ddot", "qm", "qm_meas", "tau_m", "u_m", "acc"):
            np.testing.assert_array_equal(runs[name][var].values, runs["sim1"][var].values, err_msg=var)
    diff = np.hypot(*(runs["sim2"]["P"].values - runs["sim1"]["P"].values).T)
    assert diff.max() > 1e-4


def test_model_errors_degrade_tracking(runs):
    assert tcp_err(runs["sim2"]).max() > 3 * tcp_err(runs["sim1"]).max()
    assert tcp_err(runs["sim1"]).max() < 2e-4


def test_tcp_force(runs):
    base = runs["sim1"]
    force = effects.TcpForce()
    ds = simulate(scenario("sim1", "A", seed=SEED, tcp_force=force))
    t = ds["t"].values
    on = (t >= force.t_on) & (t <= force.t_off)
    e_on, e_off = tcp_err(ds), tcp_err(base)
    assert e_on[on].max() > 10 * e_off[on].max()
    assert e_on[on].max() > 1e-3  # 200 N downwards: millimetres
    # nothing changes before it acts
    np.testing.assert_array_equal(ds["P"].values[t < force.t_on], base["P"].values[t < force.t_on])
    # it pushes down
    k = int(np.argmax(e_on))
    assert ds["P"].values[k, 1] < ds["P_ref"].values[k, 1]
    # and it is released: the error decays again after t_off
    assert e_on[t > force.t_off + 0.8].max() < 0.2 * e_on[on].max()
    # tcp_force=None is the default, bit for bit
    assert simulate(scenario("sim1", "A", seed=SEED, tcp_force=None)).identical(base)


def test_same_seed_same_dataset(runs):
    again = simulate(scenario("sim2", "A", seed=SEED))
    assert again.identical(runs["sim2"])


def test_different_seed_different_noise(runs):
    other = simulate(scenario("sim1", "A", seed=SEED + 1))
    base = runs["sim1"]
    n1 = base["qm_meas"].values - base["qm"].values
    n2 = other["qm_meas"].values - other["qm"].values
    assert np.abs(n1 - n2).max() > 1e-5
    assert np.abs(other["acc_meas"].values - other["acc"].values - (base["acc_meas"].values - base["acc"].values)).max() > 1e-2
    # the references do not depend on the seed
    np.testing.assert_array_equal(other["qm_ref"].values, base["qm_ref"].values)
    np.testing.assert_array_equal(other["tau_ffw"].values, base["tau_ffw"].values)


def test_qa_ddot_is_derivative_of_qa_dot(runs):
    for name in ("ideal", "sim1"):
        ds = runs[name]
        v, a = ds["qa_dot"].values, ds["qa_ddot"].values
        fd = (v[2:] - v[:-2]) / (2 * TS)
        assert np.abs(fd - a[1:-1]).max() < 1e-3 * np.abs(a).max()
        # and qa_dot of qa
        q = ds["qa"].values
        fd = (q[2:] - q[:-2]) / (2 * TS)
        assert np.abs(fd - v[1:-1]).max() < 1e-4 * np.abs(v).max()


# -- divergence -------------------------------------------------------------------------------------------


def diverging_scenario():
    """A derivative gain 100x too large: the discrete loop is unstable within milliseconds."""
    return scenario("sim1", "A", controller=ControllerParameters.nominal().replace(Kd=(50.0, 50.0)))


def test_reference_loop_stops_where_it_diverges():
    """The DOP853 reference loop's divergence guard: it fails at the divergence, within milliseconds of it."""
    sc = diverging_scenario()
    with pytest.raises(AssertionError, match=r"diverged at t = (\d+\.\d+) s") as exc:
        tight_closed_loop(sc, rtol=1e-10, atol=1e-12)
    t = float(re.search(r"t = (\d+\.\d+)", str(exc.value)).group(1))
    with pytest.raises(SimulationError, match=r"diverged at t = (\d+\.\d+) s") as kernel:
        simulate(sc)
    t_kernel = float(re.search(r"t = (\d+\.\d+)", str(kernel.value)).group(1))
    assert 0.0 < t < 0.1 and abs(t - t_kernel) < 0.005


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_divergence_raises(engine):
    with pytest.raises(SimulationError) as exc:
        simulate(diverging_scenario(), engine=engine)
    msg = str(exc.value)
    m = re.search(r"diverged at t = (\d+\.\d+) s", msg)
    assert m, msg
    assert 0.0 < float(m.group(1)) < 0.1
    assert "sim1" in msg and "path A" in msg
    assert exc.value.exit_status == 1


@pytest.mark.parametrize("case", ["sim2", "ideal with corrections"])
def test_dataset_is_the_one_xarrays_constructor_builds(case):
    """simulate assembles its dataset without xarray's constructor (Dataset._construct_direct, which
    skips the merge of aligned variables): the same dataset, variable order and internal invariants
    included, so a change of xarray's internals shows here."""
    from flexarm.corrections import Corrections
    from xarray.testing.assertions import _assert_internal_invariants

    if case == "sim2":
        ds = simulate(scenario("sim2", SHORT, seed=2))
    else:
        n = simulation.prepare(scenario("ideal", SHORT)).sample.t.size
        ds = simulate(scenario("ideal", SHORT), corrections=Corrections(tau_ffw=np.full((n, 2), 0.01)))
        assert {"qm_ref_correction", "tau_ffw_correction"} <= set(ds.data_vars)
    _assert_internal_invariants(ds, check_default_indexes=True)
    coords = xr.Coordinates({name: ds[name].variable.copy() for name in ds.coords},
                            indexes={name: ds.xindexes[name] for name in ds.xindexes})
    public = xr.Dataset({name: ds[name].variable.copy() for name in ds.data_vars}, coords=coords, attrs=dict(ds.attrs))
    xr.testing.assert_identical(ds, public)
    assert list(ds.variables) == list(public.variables) and dict(ds.sizes) == dict(public.sizes)
    assert ds.sel(t=0.2, method="nearest")["P"].shape == (2,) and ds.isel(t=slice(5)).sizes["t"] == 5
    # every dataset has its own variables: changing one leaves the next untouched
    ds["joint"].attrs["note"] = "changed"
    ds["t"].attrs["units"] = "ms"
    again = simulate(scenario("ideal", SHORT))
    assert "note" not in again["joint"].attrs and again["t"].attrs["units"] == "s"



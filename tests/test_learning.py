"""Iterative learning control: the Q filter, the learning update, the model inverse, the loop.

Independent references: the Butterworth filter's defining property (half power at the cutoff,
run twice), forward kinematics of a known arm offset, the ideal robot following a corrected
reference, and runs of the simulator itself.
"""

from __future__ import annotations

import numpy as np
import pytest

import flexarm
from flexarm import kinematics, learning, metrics, paths, simulation
from flexarm.corrections import Corrections
from flexarm._jet import Jet
from flexarm.errors import EstimatorError, ParameterError, SimulationError
from flexarm.feedforward import feedforward
from flexarm.learning import LearningLaw
from flexarm.paths import PathSample

#: A short path that moves both joints fast: 501 samples.
SHORT = paths.cartesian_path([(1.25, 0.70), (1.45, 1.00)], [0.35], hold=(0.05, 0.1), name="short")
TS = 1e-3


def sine(f, n=4000):
    t = np.arange(n) * TS
    return t, np.sin(2 * np.pi * f * t)


@pytest.mark.parametrize("bad, match", [
    (dict(gain=0.0), "gain = 0.0: must be in"), (dict(gain=1.5), "gain = 1.5"),
    (dict(cutoff=-1.0), "cutoff = -1.0 Hz"), (dict(cutoff=float("nan")), "finite"),
    (dict(order=0), "order = 0"), (dict(order=2.0), "order = 2.0"), (dict(inverse="lifted"), "inverse = 'lifted'"),
    (dict(gain="0.5"), "must be a finite number"),
    (dict(gain=10**400), "LearningLaw.gain = 1000.*: must be a number within a float's range"),
    (dict(cutoff=[20.0] * 1_000_000), r"^LearningLaw.cutoff = \[20.0, 20.0, 20.0, 20.0, \.\.\.\]: must be a finite number$"),
])
def test_law_validation(bad, match):
    with pytest.raises(ParameterError, match=match):
        LearningLaw(**bad)


def test_q_filter_is_zero_phase_with_half_power_at_the_cutoff():
    law = LearningLaw(cutoff=20.0, order=2)
    mid = slice(1000, 3000)  # away from the ends
    for f, gain in ((20.0, 0.5), (2.0, 1.0), (200.0, 0.0)):
        t, x = sine(f)
        y = law.q_filter(x, TS)
        # amplitude: a Butterworth is -3 dB at its cutoff, run twice -6 dB (x 0.5)
        amp = np.sqrt(2 * np.mean(y[mid] ** 2))
        assert amp == pytest.approx(gain, abs=1e-3), f
        if gain > 0:  # zero phase: y is the input scaled, no shift
            np.testing.assert_allclose(y[mid], gain * x[mid], atol=2e-3)
    with pytest.raises(ParameterError, match="below the Nyquist frequency 500 Hz"):
        LearningLaw(cutoff=600.0).q_filter(np.zeros((10, 2)), TS)


@pytest.mark.filterwarnings("error")
def test_q_filter_refuses_a_cutoff_too_low_to_filter():
    """A cutoff whose filter has lost its digits (gain at 0 Hz not 1) is one line, not a LinAlgError or a
    filter that amplifies; the range depends on the order and the sample rate."""
    x = np.ones((500, 2))
    for law in (LearningLaw(cutoff=1e-300), LearningLaw(cutoff=0.01, order=2), LearningLaw(cutoff=20.0, order=8)):
        with pytest.raises(ParameterError, match=rf"^LearningLaw.cutoff = {law.cutoff:g} Hz: too low for a Q filter "
                                                 rf"of order {law.order} at Ts = 0.001 s \(its gain at 0 Hz is .*, not 1"):
            law.q_filter(x, TS)
    for law in (LearningLaw(cutoff=0.1, order=2), LearningLaw(cutoff=10.0, order=4), LearningLaw(cutoff=400.0, order=8)):
        np.testing.assert_allclose(law.q_filter(x, TS), 1.0, rtol=0, atol=1e-6)  # accepted: a constant passes


def test_update_maps_a_tcp_error_to_the_arm_angles():
    """The tcp of qa_ref - delta seen: the update is gain * delta (Q passes a slow delta)."""
    model = flexarm.RobotParameters.nominal()
    sample = SHORT.sample(model, TS)
    qa = sample.qa[0]
    t = sample.t
    bump = np.sin(np.pi * t / t[-1]) ** 4  # zero with its derivatives at both ends: no edge effect
    delta = 1e-4 * bump[:, None] * np.stack((np.sin(2 * np.pi * t), np.cos(2 * np.pi * 1.5 * t)), axis=-1)
    P_hat = kinematics.forward(qa - delta, model)
    J = kinematics.jacobian(qa, model)
    law = LearningLaw(gain=0.6)
    a = law.update(np.zeros_like(qa), sample.P[0], P_hat, J, TS)
    np.testing.assert_allclose(a, 0.6 * delta, atol=0.6 * 1e-4 * 2e-3)  # linearisation ~ |delta|


def smooth_offset(t: np.ndarray | Jet) -> np.ndarray | Jet:
    """An arm-angle offset [rad], zero with its derivatives at both ends of SHORT (0.5 s)."""
    s = np.sin(np.pi * t / 0.5)
    bump = s * s * s * s
    return np.stack((2e-4 * bump, -3e-4 * bump * np.cos(2 * np.pi * 3 * t)), axis=-1)


def test_feedforward_inverse_is_the_feedforward_of_the_moved_path():
    """corrections_for (derivatives by differences) against exact derivatives of the offset (jets)."""
    sc = flexarm.scenario("ideal", SHORT)
    prep = simulation.prepare(sc)
    t = prep.sample.t
    t_jet = Jet(np.stack((t, np.ones_like(t), *np.zeros((3, t.size))), axis=-1))
    exact = smooth_offset(t_jet).derivatives()  # (5, n, 2)
    np.testing.assert_allclose(exact[0], smooth_offset(t), rtol=0, atol=1e-18)
    moved = feedforward(PathSample(t, prep.sample.qa + exact, prep.sample.P), prep.ffw_robot, sc.ts)
    c = learning.corrections_for(smooth_offset(t), prep.sample, prep.ff, prep.ffw_robot, sc.ts)
    for got, want in ((c.qm_ref, moved.qm_ref - prep.ff.qm_ref), (c.tau_ffw, moved.tau_ffw - prep.ff.tau_ffw)):
        assert np.abs(want).max() > 0
        np.testing.assert_allclose(got, want, rtol=0, atol=2e-3 * np.abs(want).max())
    # through the gear alone, the motor reference moves by eta a and nothing else
    a = smooth_offset(t)
    g = learning.corrections_for(a, prep.sample, prep.ff, prep.ffw_robot, sc.ts, "gear")
    np.testing.assert_array_equal(g.qm_ref, np.asarray(prep.ffw_robot.eta) * a)
    np.testing.assert_array_equal(g.tau_ffw, 0.0)


def test_feedforward_inverse_moves_the_ideal_arm_by_the_correction():
    """The ideal robot (the model is the robot) with corrections_for(a) moves by a; the gear alone does not.

    Not exactly: the loop is not linear (the smoothed Coulomb friction near rest, where the run
    settles), so the corrected run differs from the plain one by a to a few per cent.
    """
    sc = flexarm.scenario("ideal", SHORT)
    prep = simulation.prepare(sc)
    a = smooth_offset(prep.sample.t)
    base = flexarm.simulate(sc)["qa"].values
    moved = {inv: flexarm.simulate(sc, corrections=learning.corrections_for(a, prep.sample, prep.ff, prep.ffw_robot,
                                                                            sc.ts, inv))["qa"].values
             for inv in ("feedforward", "gear")}
    miss = {inv: np.abs(q - base - a).max() / np.abs(a).max() for inv, q in moved.items()}
    assert miss["feedforward"] < 0.1
    assert miss["gear"] > 2 * miss["feedforward"]


def test_corrections_are_added_to_the_references():
    sc = flexarm.scenario("sim1", SHORT, seed=2)
    n = simulation.prepare(sc).sample.t.size
    rng = np.random.default_rng(0)
    c = Corrections(qm_ref=1e-3 * rng.standard_normal((n, 2)), tau_ffw=0.1 * rng.standard_normal((n, 2)))
    ds = flexarm.simulate(sc, corrections=c)
    plain = flexarm.simulate(sc)
    # the dataset keeps the planned references and records the corrections beside them
    np.testing.assert_array_equal(ds["qm_ref"].values, plain["qm_ref"].values)
    np.testing.assert_array_equal(ds["qm_ref_correction"].values, c.qm_ref)
    np.testing.assert_array_equal(ds["tau_ffw_correction"].values, c.tau_ffw)
    assert "qm_ref_correction" not in plain
    # the PID ran on the corrected references (the law recomputed from the recorded signals)
    pid = flexarm.controllers.Pid(sc.controller)
    tau = [pid.update(r, m, f) for r, m, f in zip(ds["qm_ref"].values + c.qm_ref, ds["qm_meas"].values,
                                                  ds["tau_ffw"].values + c.tau_ffw)]
    np.testing.assert_allclose(ds["tau_m"].values, tau, rtol=1e-12, atol=1e-11)
    # the same corrections through the controller interface and the compiled default
    through = flexarm.simulate(sc, controller="pid", corrections=c)
    np.testing.assert_allclose(through["P"].values, ds["P"].values, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(through["tau_ffw_correction"].values, c.tau_ffw)


@pytest.mark.parametrize("kwargs, match", [
    (dict(), "give qm_ref, tau_ffw or both"),
    (dict(qm_ref=np.zeros(5)), r"shape \(5,\): must be \(n, 2\)"),
    (dict(qm_ref=np.zeros((5, 2)), tau_ffw=np.zeros((4, 2))), r"qm_ref has shape \(5, 2\) but tau_ffw \(4, 2\)"),
    (dict(tau_ffw=[[0.0, 1.0], [np.nan, 0.0]]), "tau_ffw is not finite at sample 1"),
    (dict(qm_ref="abc"), "must be an array of real numbers, shape \\(n, 2\\); got strings 'abc'"),
    (dict(qm_ref=[["1", "2"]]), "got strings \\[\\['1', '2'\\]\\]"),
    (dict(tau_ffw=[[True, False]]), "got booleans"),
    (dict(tau_ffw=[[1j, 0.0]]), "got complex numbers"),
    (dict(tau_ffw=[[10**400, 0]]), "got a number too large for a float"),
])
def test_bad_corrections(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        Corrections(**kwargs)


def test_corrections_of_the_wrong_length_or_type():
    sc = flexarm.scenario("ideal", SHORT)
    with pytest.raises(ParameterError, match="corrections have 10 samples but scenario ideal on path short has 501"):
        flexarm.simulate(sc, corrections=Corrections.zeros(10))
    with pytest.raises(ParameterError, match="must be a flexarm.Corrections"):
        flexarm.simulate(sc, corrections=np.zeros((501, 2)))
    c = Corrections(tau_ffw=np.ones((3, 2)))
    np.testing.assert_array_equal(c.qm_ref, 0.0)
    assert not c.qm_ref.flags.writeable and not c.tau_ffw.flags.writeable


# -- the loop ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_ilc():
    return flexarm.ilc(flexarm.scenario("sim1", SHORT, seed=3), iterations=3, estimator="ekf")


def test_ilc_lowers_the_true_error(short_ilc):
    rows = short_ilc.rows()
    true = [r["true_rms_mm"] for r in rows]
    assert all(b < a for a, b in zip(true, true[1:])), true  # monotone on this case
    assert true[0] / true[-1] > 2.5
    assert short_ilc.reduction() == pytest.approx(true[0] / true[-1])
    # the EKF's view follows the truth within its own error (micrometres)
    for r in rows:
        assert abs(r["est_rms_mm"] - r["true_rms_mm"]) < 0.005


def test_ilc_iteration_zero_is_the_scenario_run_and_seeds_are_new(short_ilc):
    sc = flexarm.scenario("sim1", SHORT, seed=3)
    np.testing.assert_array_equal(short_ilc.true_error[0], metrics.tcp_error(flexarm.simulate(sc)).values)
    assert short_ilc.seeds[0] == 3 and len(set(short_ilc.seeds)) == 4
    assert short_ilc.seeds == tuple(learning.iteration_seed(3, j) for j in range(4))
    # the last run is a corrected run of its own seed
    assert short_ilc.corrections.n == sc.path.duration / sc.ts + 1


def test_ilc_is_reproducible(short_ilc):
    again = flexarm.ilc(flexarm.scenario("sim1", SHORT, seed=3), iterations=3, estimator="ekf")
    assert again.rows() == short_ilc.rows()
    np.testing.assert_array_equal(again.corrections.qm_ref, short_ilc.corrections.qm_ref)


def test_truth_is_labelled(tmp_path):
    res = flexarm.ilc(flexarm.scenario("sim1", SHORT, seed=3), iterations=1, estimator="truth")
    assert res.is_truth and "truth" in res.label and "not available to a real controller" in res.label
    assert "not available to a real controller" in res.table()
    rows = res.rows()
    assert all(r["est_rms_mm"] == r["true_rms_mm"] for r in rows)
    out = res.write_csv(tmp_path / "t.csv")
    text = out.read_text().splitlines()
    assert "not available to a real controller" in text[0]
    assert text[1] == ",".join(learning.COLUMNS)
    assert text[2].startswith("0,3,truth,")


def test_ilc_bad_input():
    sc = flexarm.scenario("sim1", SHORT)
    with pytest.raises(ParameterError, match="iterations = -1"):
        flexarm.ilc(sc, iterations=-1)
    with pytest.raises(EstimatorError, match="unknown estimator 'oracle'"):
        flexarm.ilc(sc, iterations=1, estimator="oracle")
    with pytest.raises(ParameterError, match="Nyquist"):
        flexarm.ilc(sc.replace(ts=0.01), iterations=1, law=LearningLaw(cutoff=60.0))


def test_ilc_names_the_iteration_that_diverged():
    """A run that diverges (here an unstable derivative gain) is named by its iteration."""
    unstable = flexarm.scenario("sim1", "A", controller=flexarm.ControllerParameters.nominal().replace(Kd=(50.0, 50.0)))
    with pytest.raises(SimulationError, match="ILC iteration 0: scenario sim1 on path A diverged"):
        flexarm.ilc(unstable, iterations=1)


def test_ilc_reports_each_run_as_it_finishes(short_ilc):
    """on_iteration gets runs 0..j after run j: the rows of the whole learning, one more each
    time, and the corrections that a learning of j iterations ends with."""
    partial = []
    flexarm.ilc(flexarm.scenario("sim1", SHORT, seed=3), iterations=2, estimator="ekf", on_iteration=partial.append)
    assert [p.iterations for p in partial] == [0, 1, 2]
    for j, p in enumerate(partial):
        assert p.rows() == short_ilc.rows()[: j + 1]
    one = flexarm.ilc(flexarm.scenario("sim1", SHORT, seed=3), iterations=1, estimator="ekf")
    np.testing.assert_array_equal(partial[1].corrections.qm_ref, one.corrections.qm_ref)
    np.testing.assert_array_equal(partial[1].corrections.tau_ffw, one.corrections.tau_ffw)


def test_ilc_names_the_iteration_whose_estimator_failed():
    calls = []

    def flaky(inp):
        calls.append(inp)
        if len(calls) == 3:
            raise ValueError("bad luck")
        return flexarm.estimators.baselines.motor(inp)

    with pytest.raises(EstimatorError, match=r"^ILC iteration 2: estimator .* raised ValueError: bad luck$"):
        flexarm.ilc(flexarm.scenario("sim1", SHORT), iterations=4, estimator=flaky)


def test_ilc_iterations_limit():
    sc = flexarm.scenario("sim1", SHORT)
    with pytest.raises(ParameterError, match=f"iterations = {learning.MAX_ITERATIONS + 1}: must be an integer in "
                                             f"0..{learning.MAX_ITERATIONS}"):
        flexarm.ilc(sc, iterations=learning.MAX_ITERATIONS + 1)


def test_update_passes_what_the_q_filter_design_says():
    """Through LearningLaw.update (the loop's route): a tcp error sine of frequency f is learnt
    as gain |H(f)|^2, H the digital Butterworth of the cutoff (bilinear, prewarped):
    |H|^2 = 1 / (1 + (tan(pi f ts) / tan(pi fc ts))^(2 order)), in phase; here another order,
    cutoff and sample period than the Q filter's own test."""
    ts, cutoff, order, gain = 2e-3, 8.0, 3, 0.7
    law = LearningLaw(gain=gain, cutoff=cutoff, order=order)
    n = 6000
    t = np.arange(n) * ts
    J = np.broadcast_to(np.eye(2), (n, 2, 2))
    mid = slice(1500, 4500)  # away from the ends
    for f in (2.0, 6.0, 8.0, 11.0, 16.0):
        e = np.stack((np.sin(2 * np.pi * f * t), np.zeros(n)), axis=-1)
        a = law.update(np.zeros((n, 2)), e, np.zeros((n, 2)), J, ts)
        basis = np.stack((np.sin(2 * np.pi * f * t[mid]), np.cos(2 * np.pi * f * t[mid])), axis=-1)
        (in_phase, quadrature), *_ = np.linalg.lstsq(basis, a[mid, 0], rcond=None)
        h2 = 1.0 / (1.0 + (np.tan(np.pi * f * ts) / np.tan(np.pi * cutoff * ts)) ** (2 * order))
        assert in_phase == pytest.approx(gain * h2, abs=1e-4), f
        assert abs(quadrature) < 1e-4 and np.abs(a[:, 1]).max() == 0.0


def test_each_ilc_run_is_the_run_of_its_own_seed(short_ilc):
    """Run j of the learning is simulate() of its own seed (the scenario's for run 0, then
    iteration_seed(seed, j)) with the corrections learnt from runs 0..j-1 (on_iteration gives
    them), bit for bit; the runs' noise differs pairwise, and with the scenario's seed run j
    would be another run."""
    sc = flexarm.scenario("sim1", SHORT, seed=3)
    partial = []
    flexarm.ilc(sc, iterations=2, estimator="ekf", on_iteration=partial.append)
    noise = []
    for j in (0, 1, 2):
        seed = 3 if j == 0 else learning.iteration_seed(3, j)
        corrections = None if j == 0 else partial[j - 1].corrections
        run = flexarm.simulate(sc.replace(seed=seed), corrections=corrections)
        np.testing.assert_array_equal(short_ilc.true_error[j], metrics.tcp_error(run).values)
        noise.append(run["qm_noise"].values)
        if j > 0:
            same_seed = flexarm.simulate(sc, corrections=corrections)
            assert not np.array_equal(short_ilc.true_error[j], metrics.tcp_error(same_seed).values)
    assert not any(np.array_equal(noise[a], noise[b]) for a, b in ((0, 1), (0, 2), (1, 2)))

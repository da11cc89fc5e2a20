"""The estimator interface, the baselines and the scoring harness (flexarm.estimators, ``flexarm score``).

Independent references: the feed-forward's own deflection (flexarm.feedforward), hand-computed
NEES values, Gaussian samples of known covariance, and the rows the harness returns recomputed
from the datasets.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flexarm
from flexarm import estimators, kinematics, simulation
from flexarm.cli import main
from flexarm.errors import EstimatorError, ParameterError
from flexarm.estimators import Estimate, estimator_input, run_estimator

#: Names of the true signals (docs/model.md section 10) and of the true robot, which an estimator must not see.
TRUE_FIELDS = {"P", "qa", "qa_dot", "qa_ddot", "qm", "u_m", "acc", "robot", "x0", "scenario"}


@pytest.fixture(scope="module")
def sim1_a():
    sc = flexarm.scenario("sim1", "A", seed=0)
    ds = flexarm.simulate(sc)
    return sc, ds, estimator_input(ds, sc)


def rmse(est: Estimate, ds) -> float:  # noqa: ANN001
    return float(np.sqrt(np.mean(np.sum((est.P - ds["P"].values) ** 2, axis=1))))


# -- the interface --------------------------------------------------------------------------


def test_input_has_no_true_fields(sim1_a):
    _, ds, inp = sim1_a
    names = {f.name for f in dataclasses.fields(estimators.EstimatorInput)}
    assert not names & TRUE_FIELDS, names & TRUE_FIELDS
    # every array it carries is a measured, commanded or reference signal
    assert {"qm_meas", "acc_meas", "tau_m", "qm_ref", "tau_ffw", "qa_ref", "P_ref"} <= names
    np.testing.assert_array_equal(inp.qm_meas, ds["qm_meas"].values)
    with pytest.raises(ValueError):
        inp.qm_meas[0, 0] = 0.0  # read-only: an estimator cannot alter what the next one sees


def test_input_model_is_the_feedforwards_not_the_robot():
    sc = flexarm.scenario("sim2", "A")
    inp = estimator_input(flexarm.simulate(sc), sc)
    assert inp.model == sc.ffw_robot != sc.robot  # +20 % stiffness, +50 % friction
    # the nominal sensor knowledge, not sim2's calibration error, drift or noise settings
    assert inp.mounting == flexarm.Mounting() and inp.drift == (0.0, 0.0)
    assert inp.noise == flexarm.effects.MeasurementNoise()


def test_input_refuses_a_dataset_of_another_scenario(sim1_a):
    _, ds, _ = sim1_a
    with pytest.raises(EstimatorError, match="path"):
        estimator_input(ds, flexarm.scenario("sim1", "B"))


# -- baselines --------------------------------------------------------------------------------


def test_motor_estimator_is_forward_kinematics_of_the_motor_angles(sim1_a):
    sc, ds, inp = sim1_a
    est = estimators.ESTIMATORS["motor"](inp)
    expected = kinematics.forward(ds["qm_meas"].values / np.asarray(sc.robot.eta), sc.robot)
    np.testing.assert_array_equal(est.P, expected)


def test_motor_deflection_adds_the_feedforwards_damped_deflection(sim1_a):
    """``motor-deflection`` adds the deflection dq that the feed-forward solved with the gear
    damping (flexarm.feedforward, docs/model.md section 7 step 2), held against that solution."""
    sc, ds, inp = sim1_a
    ff = simulation.prepare(sc).ff
    est = estimators.motor_deflection(inp)
    eta = np.asarray(sc.robot.eta)
    np.testing.assert_allclose(est.qa, ds["qm_meas"].values / eta + ff.dq[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.P, kinematics.forward(est.qa, sc.ffw_robot), rtol=0, atol=1e-12)


def test_motor_quasi_static_adds_the_undamped_deflection(sim1_a):
    sc, ds, inp = sim1_a
    from flexarm.feedforward import feedforward

    # The feed-forward of an undamped model solves tau_s(dq) = -tau_arm exactly: the same
    # quasi-static deflection, computed through the jets of the feed-forward.
    undamped = feedforward(simulation.prepare(sc).sample, sc.ffw_robot.replace(d=(0.0, 0.0)), sc.ts)
    est = estimators.ESTIMATORS["motor-quasi-static"](inp)
    np.testing.assert_allclose(est.qa, ds["qm_meas"].values / np.asarray(sc.robot.eta) + undamped.dq[0],
                               rtol=0, atol=1e-13)


def test_the_damped_deflection_is_the_stronger_baseline(sim1_a):
    """The damping's lag is real: on sim1 A the damped deflection is 2-3 times closer to the truth
    (measured 7.6 against 21.2 um RMSE), and both are far better than rigid joints (4.6 mm)."""
    _, ds, inp = sim1_a
    damped, undamped = rmse(estimators.motor_deflection(inp), ds), rmse(estimators.motor_quasi_static(inp), ds)
    assert damped < 0.5 * undamped, (damped, undamped)
    assert undamped < 0.01 * rmse(estimators.motor(inp), ds)


# -- validation of estimates ---------------------------------------------------------------

USER_MODULE = '''
import numpy as np
from flexarm.estimators import Estimate

NOT_CALLABLE = 3

def reference(inp):
    return Estimate(P=np.array(inp.P_ref))

def short(inp):
    return Estimate(P=np.zeros((3, 2)))
'''


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    name = "flexarm_user_estimator_test"
    (tmp_path / f"{name}.py").write_text(USER_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return name


@pytest.mark.parametrize("spec, match", [
    ("no_such_module_for_flexarm:f", "cannot import module"),
    ("{mod}:missing", "no attribute 'missing'"),
    ("{mod}:NOT_CALLABLE", "not callable"),
    ("{mod}:", "module:callable"),
    ("kalman", "unknown estimator 'kalman'"),
])
def test_bad_estimator_spec(user_module, spec, match):
    with pytest.raises(EstimatorError, match=match):
        estimators.resolve(spec.format(mod=user_module))


def test_bad_estimates_are_refused(sim1_a, user_module):
    _, _, inp = sim1_a
    _, short = estimators.resolve(f"{user_module}:short")
    with pytest.raises(EstimatorError, match=r"shape \(3, 2\), expected \(3301, 2\)"):
        run_estimator(short, inp, "short")
    with pytest.raises(EstimatorError, match="returned ndarray, expected"):
        run_estimator(lambda i: np.array(i.P_ref), inp, "bare")
    nan = np.array(inp.P_ref)
    nan[7, 1] = np.nan
    with pytest.raises(EstimatorError, match="not finite at sample 7"):
        run_estimator(lambda i: Estimate(P=nan), inp, "nan")
    with pytest.raises(EstimatorError, match="qa has shape"):
        run_estimator(lambda i: Estimate(P=i.P_ref, qa=np.zeros(4)), inp, "qa")
    with pytest.raises(EstimatorError, match="raised ZeroDivisionError"):
        run_estimator(lambda i: 1 / 0, inp, "broken")
    with pytest.raises(EstimatorError, match=r"Estimate.P is not real numbers: strings \[\['a', 'b'\], \['a', 'b'\], \['a', 'b'\], \['a', 'b'\], \.\.\.\]$"):
        run_estimator(lambda i: Estimate(P=[["a", "b"]] * i.n), inp, "text")


def test_a_complex_estimate_is_refused_not_cast(sim1_a):
    """numpy would drop the imaginary part with a warning; an estimate must be real."""
    _, _, inp = sim1_a
    P = np.array(inp.P_ref, dtype=complex)
    P[5, 0] += 1e-3j
    with pytest.raises(EstimatorError, match=r"'cplx': Estimate.P is not real numbers: complex numbers array"):
        run_estimator(lambda i: Estimate(P=P), inp, "cplx")
    cov = np.broadcast_to(np.eye(2, dtype=complex) * 1e-12, (inp.n, 2, 2))
    with pytest.raises(EstimatorError, match="Estimate.P_cov is not real numbers: complex numbers"):
        run_estimator(lambda i: Estimate(P=i.P_ref, P_cov=cov), inp, "cplx")


@pytest.mark.parametrize("mutate, match", [
    (lambda c: c[:, :1], r"shape \(3301, 1, 2\), expected \(3301, 2, 2\)"),
    (lambda c: np.where(np.arange(c.shape[0])[:, None, None] == 9, c * [[1, 2], [0, 1]], c), "not symmetric at sample 9"),
    (lambda c: np.where(np.arange(c.shape[0])[:, None, None] == 4, -c, c), "not positive definite at sample 4"),
    (lambda c: np.where(np.arange(c.shape[0])[:, None, None] == 2, [[1e-12, 2e-12], [2e-12, 1e-12]], c),
     "not positive definite at sample 2"),
])
def test_bad_covariances_are_refused(sim1_a, mutate, match):
    _, _, inp = sim1_a
    good = np.broadcast_to(np.array([[2e-12, 1e-12], [1e-12, 3e-12]]), (inp.n, 2, 2))
    assert run_estimator(lambda i: Estimate(P=i.P_ref, P_cov=good), inp, "ok").P_cov.shape == (inp.n, 2, 2)
    with pytest.raises(EstimatorError, match=match):
        run_estimator(lambda i: Estimate(P=i.P_ref, P_cov=mutate(good.copy())), inp, "cov")


# -- scores -----------------------------------------------------------------------------------


def test_tcp_scores_by_hand():
    """Three samples: errors (3, 4) mm, (0, 0), (-1, 0) mm; covariances diag(1, 4) mm^2,
    I mm^2 and [[2, 1], [1, 2]] mm^2. NEES: 9/1 + 16/4 = 13, 0, and with the inverse
    [[2, -1], [-1, 2]] / 3: 2/3. Distances 5, 0, 1 mm: RMSE sqrt(26/3), max 5."""
    mm = 1e-3
    truth = np.zeros((3, 2))
    est = Estimate(P=np.array([[3.0, 4.0], [0.0, 0.0], [-1.0, 0.0]]) * mm,
                   P_cov=np.array([np.diag([1.0, 4.0]), np.eye(2), [[2.0, 1.0], [1.0, 2.0]]]) * mm**2)
    s = estimators.tcp_scores(est, truth)
    assert s["rmse_mm"] == pytest.approx(math.sqrt(26 / 3), rel=1e-12)
    assert s["max_mm"] == pytest.approx(5.0, rel=1e-12)
    assert s["nees"] == pytest.approx((13 + 0 + 2 / 3) / 3, rel=1e-12)
    assert s["coverage"] == pytest.approx(2 / 3)  # 13 > 5.99
    assert estimators.tcp_scores(Estimate(P=est.P), truth)["nees"] is None


def test_coverage_counts_within_the_95_percent_point_of_two_degrees_of_freedom():
    """By hand, at NEES values that tell the degrees of freedom apart: chi-square's 95 % point is
    3.84 with 1, 5.99 with 2 and 7.81 with 3; 5.0 is within for 2 (not 1), 7.0 outside (not 3)."""
    from scipy import stats

    assert estimators.scoring.CHI2_95 == pytest.approx(stats.chi2.ppf(0.95, 2), rel=1e-12)
    mm = 1e-3
    nees = np.array([0.5, 3.0, 5.0, 5.9, 6.1, 7.0, 9.0])
    est = Estimate(P=np.stack((np.sqrt(nees), np.zeros(7)), axis=-1) * mm, P_cov=np.broadcast_to(np.eye(2), (7, 2, 2)) * mm**2)
    s = estimators.tcp_scores(est, np.zeros((7, 2)))
    assert s["nees"] == pytest.approx(nees.mean(), rel=1e-12)
    assert s["coverage"] == pytest.approx(4 / 7, abs=1e-15)  # 0.5, 3, 5, 5.9


@settings(max_examples=20, deadline=None)
@given(sx=st.floats(1e-7, 1e-3), sz=st.floats(1e-7, 1e-3), rho=st.floats(-0.95, 0.95), seed=st.integers(0, 2**31))
def test_errors_drawn_from_the_covariance_have_nees_2_and_95_percent_coverage(sx, sz, rho, seed):
    """For Gaussian errors of exactly the reported covariance, NEES is chi-square with 2 degrees of
    freedom: mean 2 (sd 2 / sqrt(n)) and a fraction 0.95 within the ellipse (sd 0.0022 for n = 10^4)."""
    n = 10_000
    cov = np.array([[sx * sx, rho * sx * sz], [rho * sx * sz, sz * sz]])
    e = np.random.default_rng(seed).multivariate_normal(np.zeros(2), cov, size=n)
    s = estimators.tcp_scores(Estimate(P=e, P_cov=np.broadcast_to(cov, (n, 2, 2))), np.zeros((n, 2)))
    assert s["nees"] == pytest.approx(2.0, abs=5 * 2 / math.sqrt(n))
    assert s["coverage"] == pytest.approx(0.95, abs=5 * math.sqrt(0.95 * 0.05 / n))


@pytest.mark.parametrize("spec, seeds", [
    ("0-9", list(range(10))), ("3", [3]), ("1,4,7", [1, 4, 7]), ("0-2, 9", [0, 1, 2, 9]), (5, [5]),
    (range(2, 5), [2, 3, 4]), ([np.int64(8)], [8]),
])
def test_parse_seeds(spec, seeds):
    assert estimators.parse_seeds(spec) == seeds


@pytest.mark.parametrize("spec, match", [
    ("4-2", "descending"), ("a-b", "expected N"), ("1,1", "repeated"), ([-1], "must be an integer >= 0"),
    ([True], "must be an integer"), ([1.5], "must be an integer"), ([], "no seeds"),
])
def test_bad_seeds(spec, match):
    with pytest.raises(EstimatorError, match=match):
        estimators.parse_seeds(spec)


def test_score_over_seeds_returns_one_row_per_seed_and_aggregates_them():
    rows = flexarm.score(estimators="motor-deflection", scenarios="sim3", paths="B", seeds="0-2")
    assert [(r["estimator"], r["scenario"], r["path"], r["seed"]) for r in rows] == [
        ("motor-deflection", "sim3", "B", k) for k in range(3)]
    assert list(rows[0]) == list(estimators.COLUMNS) and rows[0]["nees"] is None
    for r in rows:  # each row is its own record's error, recomputed here
        sc = flexarm.scenario("sim3", "B", seed=r["seed"])
        ds = flexarm.simulate(sc)
        assert r["rmse_mm"] == pytest.approx(rmse(estimators.motor_deflection(estimator_input(ds, sc)), ds) * 1e3,
                                             rel=1e-12)
    (agg,) = estimators.aggregate(rows)
    values = [r["rmse_mm"] for r in rows]
    assert agg["seeds"] == 3 and agg["rmse_mm"] == pytest.approx(np.mean(values), rel=1e-12)
    assert agg["rmse_sd_mm"] == pytest.approx(np.std(values, ddof=1), rel=1e-12)
    assert agg["max_mm"] == max(r["max_mm"] for r in rows)
    assert "+-" in estimators.format_table(rows) and "NEES" not in estimators.format_table(rows)
    with pytest.raises(EstimatorError, match="not both"):
        flexarm.score(estimators="motor", scenarios="sim1", paths="A", seed=1, seeds=[1, 2])


def test_one_string_is_one_name_not_its_characters():
    """score(estimators="motor") once went through "m", "o", ...: one string is one name."""
    rows = flexarm.score(estimators="motor", scenarios="sim1", paths="A")
    assert [r["estimator"] for r in rows] == ["motor"]
    with pytest.raises(EstimatorError, match="unknown estimator 'mo'"):
        flexarm.score(estimators="mo", scenarios="sim1", paths="A")
    with pytest.raises(flexarm.errors.PathError, match="'AB'"):
        flexarm.score(estimators="motor", scenarios="sim1", paths="AB")


def test_all_scores_every_built_in(tmp_path):
    """``"all"`` runs every built-in end to end (on a short path: 0.8 s, 801 samples); the
    learners are not in the default set (seconds per record)."""
    path = tmp_path / "short.csv"
    path.write_text("t,x,z\n0.1,1.30,0.80\n0.8,1.42,0.92\n")
    rows = flexarm.score(estimators="all", scenarios="sim2", paths=str(path))
    assert [r["estimator"] for r in rows] == list(estimators.ESTIMATORS)
    with_cov = {r["estimator"] for r in rows if r["nees"] is not None}
    assert with_cov == {"ekf-cal", "rts-cal", "ekf-fit", "rts-fit"}
    assert "rts-fit" not in estimators.DEFAULT_ESTIMATORS and set(estimators.DEFAULT_ESTIMATORS) < set(estimators.ESTIMATORS)


def test_user_estimator_is_loaded_and_scored(user_module):
    rows = flexarm.score(estimators=["motor", f"{user_module}:reference"], scenarios=["sim1"], paths=["B"])
    assert [r["estimator"] for r in rows] == ["motor", f"{user_module}:reference"]
    ds = flexarm.simulate(flexarm.scenario("sim1", "B"))
    s = flexarm.metrics.summary(ds)  # the reference as the estimate: the tracking error
    assert rows[1]["rmse_mm"] == pytest.approx(s["tcp_err_rms_mm"], rel=1e-12)
    assert rows[1]["max_mm"] == pytest.approx(s["tcp_err_max_mm"], rel=1e-12)


# -- command line and figure ----------------------------------------------------------------


def test_cli_score_writes_one_csv_row_per_seed(tmp_path, capsys):
    out, plot = tmp_path / "score.csv", tmp_path / "score.png"
    assert main(["score", "--estimators", "motor,rts-cal", "--scenarios", "sim1", "--paths", "C",
                 "--seeds", "0-1", "--out", str(out), "--plot", str(plot)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "estimator,scenario,path,seed,rmse_mm,max_mm,nees,coverage"
    cells = [line.split(",") for line in lines[1:]]
    assert [c[:4] for c in cells] == [["motor", "sim1", "C", "0"], ["rts-cal", "sim1", "C", "0"],
                                      ["motor", "sim1", "C", "1"], ["rts-cal", "sim1", "C", "1"]]
    assert all(c[6] == c[7] == "" for c in cells[::2])  # motor reports no covariance
    assert all(0.5 < float(c[6]) < 8 and 0.5 < float(c[7]) <= 1 for c in cells[1::2])
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "mean NEES" in printed and "x 2 seeds (0-1), scored in" in printed
    assert not list(tmp_path.glob("*.part"))


@pytest.mark.parametrize("args, match", [
    (["--estimators", "motor,nope"], "unknown estimator 'nope'"),
    (["--scenarios", "sim9"], "unknown scenario 'sim9'"),
    (["--paths", "A,E"], "unknown path 'E'"),
    (["--seeds", "3-1"], "descending"),
    (["--seed", "1", "--seeds", "1-2"], "not allowed with argument"),
    (["--estimators", "motor,motor"], "estimators ['motor', 'motor']: 'motor' is repeated (each is scored once)"),
    (["--estimators", "all,ekf"], "'ekf' is repeated"),
    (["--scenarios", "sim1,sim2,sim1"], "scenarios ['sim1', 'sim2', 'sim1']: 'sim1' is repeated"),
    (["--paths", "A,A"], "paths ['A', 'A']: 'A' is repeated"),
    (["--seeds", "0-2,1"], "seeds '0-2,1': 1 is repeated"),
])
def test_cli_score_refuses_bad_options(args, match, capsys):
    assert main(["score", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err, err


def test_score_refuses_two_records_of_one_label(tmp_path):
    """The table names a record by scenario, path name and seed: aliases of one scenario, one CSV file given
    twice, or two CSV files of one name would be averaged as one; refused before anything runs."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for d in ("a", "b"):
        (tmp_path / d / "short.csv").write_text("t,x,z\n0.1,1.30,0.80\n0.8,1.42,0.92\n")
    one, other = str(tmp_path / "a" / "short.csv"), str(tmp_path / "b" / "short.csv")
    for scenarios, paths_, words in ((["sim1", "sim1-v1"], "A", "scenario 'sim1-v1' on path 'A' and scenario 'sim1' on path 'A'"),
                                     ("sim1", [one, other], "are both labelled sim1 on path short"),
                                     ("sim1", [one, str(tmp_path / "a" / ".." / "a" / "short.csv")], "labelled sim1 on path short")):
        with pytest.raises(EstimatorError, match=words):
            flexarm.score(estimators="motor", scenarios=scenarios, paths=paths_)


def test_score_of_a_run_refuses_repeats_and_a_truth_that_is_not_finite(tmp_path, capsys):
    """score --run: a repeated estimator is refused as in score; a run whose true P holds NaN gives one
    line naming the sample, not a table of "nan / nan" and exit 0; nor does a non-finite measurement."""
    sc = flexarm.scenario("sim1", "A")
    ds = flexarm.simulate(sc)
    with pytest.raises(EstimatorError, match="'motor' is repeated"):
        estimators.score_dataset(["motor", "motor"], ds, sc)
    bad = ds.copy(deep=True)
    bad["P"][12, 1] = np.nan
    with pytest.raises(EstimatorError, match=r"^the run's true tcp position P is not finite at sample 12 \(t = 0.0120 s\)"):
        estimators.score_dataset(["motor"], bad, sc)
    bad = ds.copy(deep=True)
    bad["acc_meas"][40, 0] = np.inf
    with pytest.raises(EstimatorError, match=r"dataset's acc_meas is not finite at sample 40"):
        estimators.score_dataset(["motor"], bad, sc)
    run = tmp_path / "nan.nc"
    bad = ds.copy(deep=True)
    bad["P"][3, 0] = np.nan
    flexarm.io.write_dataset(bad, run)
    capsys.readouterr()
    assert main(["score", "--run", str(run), "--estimators", "motor"]) == 2
    out, err = capsys.readouterr()
    assert "nan" not in out and err == ("flexarm score: error: the run's true tcp position P is not finite at "
                                        "sample 3 (t = 0.0030 s): there is no truth to score against\n")


def test_estimates_are_real_numbers_not_coerced(sim1_a):
    """Booleans, strings of digits, objects whose __array__ raises: refused with one line (siblings of the torque check)."""
    _, _, inp = sim1_a

    class BadArray:
        def __array__(self, dtype=None, copy=None):
            raise RuntimeError("no\narray")

    for value, match in ((np.ones((inp.n, 2), dtype=bool), r"not real numbers: booleans array\(\[\[ True"),
                         ([["1", "2"]] * inp.n, r"not real numbers: strings \[\['1', '2'\], "),
                         (BadArray(), r"not real numbers: BadArray, which is not numbers \(RuntimeError: no \| array\)")):
        with pytest.raises(EstimatorError, match=match) as info:
            run_estimator(lambda i, v=value: Estimate(P=v), inp, "odd")
        assert "\n" not in str(info.value)


def test_score_help_lists_every_built_in(capsys):
    assert main(["score", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in estimators.ESTIMATORS:
        assert name in text, name


def test_score_plot_draws_one_panel_per_scenario():
    from flexarm.plotting import score_plot

    rows = [dict(estimator=e, scenario=s, path=p, seed=k, rmse_mm=r * (1 + k), max_mm=2 * r, nees=None, coverage=None)
            for s in ("sim1", "sim3") for p in "AB" for k in (0, 1) for e, r in (("motor", 4.5), ("ekf", 0.002))]
    fig = score_plot(estimators.aggregate(rows))
    assert len(fig.axes) == 2 and [ax.get_title() for ax in fig.axes] == ["sim1", "sim3"]


def test_score_on_a_local_cluster_equals_serial():
    """score runs on the batch machinery: a LocalCluster gives the same rows as in-process."""
    kw = dict(estimators=["motor", "ekf"], scenarios=["sim3"], paths=["A", "C"], seeds=[4, 5])
    assert estimators.score(**kw, scheduler="local", workers=2) == estimators.score(**kw)


# -- a drift that drifts (sim5) ---------------------------------------------------------------


@settings(max_examples=15, deadline=None)
@given(sigma=st.one_of(st.just(0.0), st.floats(1e-4, 1.0)), ts=st.floats(1e-4, 1e-2), rx=st.floats(-1, 1), seed=st.integers(0, 2**31))
def test_drift_walk_is_a_ramp_plus_a_random_walk(sigma, ts, rx, seed):
    """Starts at zero; increments minus the ramp's are independent N(0, sigma^2 ts) per axis."""
    walk = flexarm.effects.DriftWalk(sigma=sigma, rate=(rx, 0.0))
    n = 4000
    off = walk.offset(n, ts, np.random.default_rng(seed))
    assert off.shape == (n, 2) and np.all(off[0] == 0.0)
    steps = np.diff(off, axis=0) - np.array([rx * ts, 0.0])
    if sigma == 0.0:
        np.testing.assert_allclose(steps, 0.0, atol=1e-12)
        return
    z = steps / (sigma * math.sqrt(ts))
    assert np.var(z, axis=0) == pytest.approx([1.0, 1.0], abs=5 * math.sqrt(2 / n))
    assert abs(np.corrcoef(z.T)[0, 1]) < 5 / math.sqrt(n)
    assert abs(np.corrcoef(z[1:, 0], z[:-1, 0])[0, 1]) < 5 / math.sqrt(n)


def test_drift_walk_validation():
    with pytest.raises(ParameterError, match="DriftWalk.sigma = -0.1: must be >= 0"):
        flexarm.effects.DriftWalk(sigma=-0.1)
    with pytest.raises(ParameterError, match="DriftWalk.rate"):
        flexarm.effects.DriftWalk(rate=(1.0,))
    with pytest.raises(flexarm.errors.ScenarioError, match="drift_walk"):
        flexarm.scenario("sim4", "A", drift_walk=0.1)


def test_sim5_is_sim4_plus_the_walk_from_its_own_stream():
    """Only the accelerometer reading and its recorded offset change, by exactly the walk; the
    other streams keep their numbers."""
    assert simulation.STREAMS[:2] == ("qm_noise", "acc_noise") and simulation.STREAMS[2] == "drift_walk"
    sc4, sc5 = flexarm.scenario("sim4", "B", seed=3), flexarm.scenario("sim5", "B", seed=3)
    assert sc5.drift_walk == flexarm.effects.DriftWalk() and sc4.drift_walk is None
    assert (sc5.drift, sc5.mounting, sc5.model_error) == (sc4.drift, sc4.mounting, sc4.model_error)
    ds4, ds5 = flexarm.simulate(sc4), flexarm.simulate(sc5)
    for name in simulation.SIGNALS:
        if name not in ("acc_meas", "acc_offset"):
            np.testing.assert_array_equal(ds5[name].values, ds4[name].values, err_msg=name)
    rng = np.random.default_rng(np.random.SeedSequence(3).spawn(3)[2])
    walk = flexarm.effects.DriftWalk().offset(ds4.sizes["t"], sc4.ts, rng)
    for name in ("acc_meas", "acc_offset"):
        np.testing.assert_allclose(ds5[name].values - ds4[name].values, walk, rtol=0, atol=1e-12)
    assert np.abs(walk[-1]).max() > 0.01  # it did move

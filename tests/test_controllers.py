"""Controllers in the loop: the interface, the Python PID, the stepping API, causality, errors.

Independent references: the compiled default run (the PID inlined in the kernel), a PID
sequence computed by hand, the recorded signals of a run (the law recomputed from them), and
runs whose measurements are changed after a sample.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flexarm
from flexarm import controllers, effects, paths, simulation
from flexarm.controllers import ControllerContext, Observation, Pid
from flexarm.errors import ControllerError, ParameterError
from flexarm.parameters import ControllerParameters

#: A short path that moves both joints fast: 501 samples.
SHORT = paths.cartesian_path([(1.25, 0.70), (1.45, 1.00)], [0.35], hold=(0.05, 0.1), name="short")
SIGNAL_NAMES = tuple(simulation.SIGNALS)


def assert_same_run(a, b, tcp_atol=1e-12, attrs=True):
    """Every signal equal to round-off, the tcp to ``tcp_atol`` m; attributes equal but the controller's."""
    assert np.abs(a["P"].values - b["P"].values).max() <= tcp_atol
    for name in SIGNAL_NAMES:
        x, y = a[name].values, b[name].values
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(x).max()), err_msg=name)
    strip = lambda attrs: {k: v for k, v in attrs.items() if k != "controller"}  # noqa: E731
    assert not attrs or strip(a.attrs) == strip(b.attrs)


class Recorder:
    """A PID that keeps copies of everything it was given."""

    def __init__(self):
        self.pid = Pid()
        self.obs: list[Observation] = []
        self.ctx: ControllerContext | None = None
        self.tau: list[np.ndarray] = []

    def reset(self, ctx):
        self.ctx = ctx
        self.obs = []
        self.pid.reset(ctx)

    def step(self, k, obs):
        assert k == len(self.obs)
        self.obs.append(Observation(obs.qm_meas.copy(), obs.acc_meas.copy()))
        tau = self.pid.step(k, obs)
        self.tau.append(tau)
        return tau


# -- the Python PID through the interface equals the compiled default -------------------------


@pytest.mark.parametrize("name, path, extra", [
    ("sim1", SHORT, dict(motor_chirp=effects.MotorChirp(), tcp_force=effects.TcpForce(t_on=0.1, t_off=0.2305))),
    ("sim2", SHORT, {}),
    ("sim1", "B", {}),
])
def test_python_pid_equals_compiled_default(name, path, extra):
    sc = flexarm.scenario(name, path, seed=4, **extra)
    assert sc.torque_ripple and sc.resolver_ripple and sc.noise  # all sim1 effects on
    compiled = flexarm.simulate(sc)
    through = flexarm.simulate(sc, controller=Pid())
    assert_same_run(compiled, through)
    # the same arithmetic on the same plant code: bit for bit
    for name in SIGNAL_NAMES:
        np.testing.assert_array_equal(compiled[name].values, through[name].values, err_msg=name)
    assert compiled.attrs["controller"] == simulation.BUILT_IN
    assert through.attrs["controller"] == "Pid"
    # the built-in name and a class as factory are the same controller
    assert_same_run(compiled, flexarm.simulate(sc, controller="pid"))


@pytest.mark.parametrize("name, extra", [
    ("sim4", dict(ts=5e-4)),  # another sample period: other sub-steps
    ("sim3", dict(tcp_accuracy=1e-7)),  # a tighter accuracy budget: more sub-steps
    ("ideal", {}),  # no effect at all
    ("sim2", dict(motor_chirp=effects.MotorChirp(), seed=11)),
])
def test_python_pid_equals_compiled_default_in_other_settings(name, extra):
    """The plant's sub-steps, effects and sensors follow the scenario as the compiled loop's do: bit for bit."""
    sc = flexarm.scenario(name, SHORT, **extra)
    compiled, through = flexarm.simulate(sc), flexarm.simulate(sc, controller=Pid())
    for signal in SIGNAL_NAMES:
        np.testing.assert_array_equal(compiled[signal].values, through[signal].values, err_msg=signal)


#: A tiny path for property tests: 191 samples.
TINY = paths.cartesian_path([(1.30, 0.80), (1.33, 0.83)], [0.15], hold=(0.02, 0.02), name="tiny")
GAIN = st.floats(min_value=0.0, max_value=2.0)


@settings(max_examples=8, deadline=None)
@given(kp=GAIN, ki=GAIN, kd=GAIN, seed=st.integers(0, 2**31))
def test_python_pid_with_any_gains_equals_the_compiled_pid(kp, ki, kd, seed):
    """Gains scaled from the nominal ones per draw: the Python law and the kernel's agree bit for bit."""
    g = ControllerParameters.nominal()
    gains = g.replace(Kp=tuple(kp * v for v in g.Kp), Ki=tuple(ki * v for v in g.Ki), Kd=tuple(kd * v for v in g.Kd))
    sc = flexarm.scenario("sim2", TINY, seed=seed, controller=gains)
    compiled = flexarm.simulate(sc)
    through = flexarm.simulate(sc, controller=Pid())
    for name in SIGNAL_NAMES:
        np.testing.assert_array_equal(compiled[name].values, through[name].values, err_msg=name)


def test_stepping_api_fed_with_the_pid_equals_simulate():
    sc = flexarm.scenario("sim2", SHORT, seed=7, tcp_force=effects.TcpForce(t_on=0.2, t_off=0.3))
    sim = flexarm.Simulator(sc)
    pid = Pid()
    pid.reset(sim.context)
    obs = sim.reset()
    steps, truths = 0, []
    while not sim.done:
        truths.append(sim.truth())
        obs = sim.step(pid.step(sim.k, obs))
        steps += 1
    assert obs is None and steps == sim.n == sc.path.duration / sc.ts + 1
    ds = sim.dataset()
    assert_same_run(flexarm.simulate(sc), ds)
    # the truth at each sample, before its torque is known, is the recorded one
    for name, i in (("qa", 0), ("qa_dot", 1), ("qm", 2), ("P", 3)):
        np.testing.assert_array_equal(np.array([tr[i] for tr in truths]), ds[name].values, err_msg=name)
    np.testing.assert_array_equal(sim.truth().P, ds["P"].values[-1])
    assert ds.attrs["controller"] == "external (flexarm.Simulator)"
    # a reset restarts the same run
    obs0 = sim.reset()
    assert not sim.done and sim.k == 0
    np.testing.assert_array_equal(obs0.qm_meas, ds["qm_meas"].values[0])


def test_two_simulators_stepped_in_turn_are_independent():
    """Each Simulator holds its own compiled plant: interleaved steps give each run unchanged."""
    scs = [flexarm.scenario("sim1", SHORT, seed=1), flexarm.scenario("sim2", SHORT, seed=2)]
    sims, pids = [flexarm.Simulator(sc) for sc in scs], [Pid(), Pid()]
    obs = []
    for sim, pid in zip(sims, pids):
        pid.reset(sim.context)
        obs.append(sim.reset())
    while not sims[0].done:
        for i, (sim, pid) in enumerate(zip(sims, pids)):
            obs[i] = sim.step(pid.step(sim.k, obs[i]))
    for sim, sc in zip(sims, scs):
        ds, ref = sim.dataset(), flexarm.simulate(sc)
        for name in SIGNAL_NAMES:
            np.testing.assert_array_equal(ds[name].values, ref[name].values, err_msg=name)


def test_pid_by_hand():
    """Three samples of the law computed by hand (e_{-1} = e_0, sum from sample 0)."""
    gains = ControllerParameters(ts=0.01, Kp=(2.0, 3.0), Ki=(10.0, 20.0), Kd=(0.1, 0.2))
    pid = Pid(gains)
    ref = np.array([[1.0, 2.0], [1.5, 2.5], [2.0, 2.0]])
    meas = np.array([[0.5, 2.0], [1.0, 2.0], [2.5, 2.5]])
    ffw = np.array([[0.1, -0.1], [0.0, 0.0], [1.0, 1.0]])
    # joint 1: e = 0.5, 0.5, -0.5; sums 0.5, 1.0, 0.5; differences 0, 0, -1
    # joint 2: e = 0.0, 0.5, -0.5; sums 0.0, 0.5, 0.0; differences 0, 0.5, -1
    expected = [
        (0.1 + 2 * 0.5 + 10 * 0.5 * 0.01, -0.1),
        (2 * 0.5 + 10 * 1.0 * 0.01, 3 * 0.5 + 20 * 0.5 * 0.01 + 0.2 * 0.5 / 0.01),
        (1.0 - 2 * 0.5 + 10 * 0.5 * 0.01 - 0.1 / 0.01, 1.0 - 3 * 0.5 - 0.2 * 1.0 / 0.01),
    ]
    for k in range(3):
        np.testing.assert_allclose(pid.update(ref[k], meas[k], ffw[k]), expected[k], rtol=1e-14, atol=1e-14)
    with pytest.raises(ControllerError, match="before reset"):
        Pid().update(ref[0], meas[0], ffw[0])


def test_own_gains_and_own_law():
    """A controller's torque is what runs: other gains change the run; the recorded tau_m is the returned one."""
    sc = flexarm.scenario("sim1", SHORT, seed=2)
    soft = ControllerParameters.nominal().replace(Kp=(5.0, 3.0))
    rec = Recorder()
    rec.pid = Pid(soft)
    ds = flexarm.simulate(sc, controller=rec)
    np.testing.assert_array_equal(ds["tau_m"].values, np.array(rec.tau))
    default = flexarm.simulate(sc)
    assert np.abs(ds["P"].values - default["P"].values).max() > 1e-6
    assert_same_run(ds, flexarm.simulate(sc.replace(controller=soft)), attrs=False)  # settings differ


# -- what a controller sees --------------------------------------------------------------------


def test_context_is_what_the_controller_knows():
    sc = flexarm.scenario("sim2", SHORT, seed=1)
    rec = Recorder()
    ds = flexarm.simulate(sc, controller=rec)
    ctx, prep = rec.ctx, simulation.prepare(sc)
    assert ctx.ts == sc.ts and ctx.n == ds.sizes["t"] and ctx.gains == sc.controller
    assert ctx.model == prep.ffw_robot and ctx.model != sc.robot  # the model, wrong under sim2
    for name, want in (("t", ds["t"].values), ("qm_ref", ds["qm_ref"].values), ("tau_ffw", ds["tau_ffw"].values),
                       ("qa_ref", ds["qa_ref"].values), ("P_ref", ds["P_ref"].values),
                       ("qa_ref_dot", prep.sample.qa[1]), ("qa_ref_ddot", prep.sample.qa[2])):
        a = getattr(ctx, name)
        np.testing.assert_array_equal(a, want, err_msg=name)
        assert not a.flags.writeable, name
    assert ctx.corrections is None


def test_observation_is_the_recorded_measurement():
    """obs at k is the dataset's qm_meas and acc_meas at k (calibration error, drift and noise on)."""
    sc = flexarm.scenario("sim4", SHORT, seed=3)
    rec = Recorder()
    ds = flexarm.simulate(sc, controller=rec)
    assert Observation._fields == ("qm_meas", "acc_meas")
    np.testing.assert_array_equal(np.array([o.qm_meas for o in rec.obs]), ds["qm_meas"].values)
    np.testing.assert_allclose(np.array([o.acc_meas for o in rec.obs]), ds["acc_meas"].values, rtol=0, atol=1e-12)
    # the reading is not the true specific force
    assert np.abs(ds["acc_meas"].values - ds["acc"].values).mean() > 0.1


def test_observation_has_the_drift_walk():
    """On sim5 the accelerometer offset walks: the controller sees the compiled default run's acc_meas,
    walk included."""
    sc = flexarm.scenario("sim5", SHORT, seed=3)
    rec = Recorder()
    flexarm.simulate(sc, controller=rec)
    default = flexarm.simulate(sc)
    np.testing.assert_allclose(np.array([o.acc_meas for o in rec.obs]), default["acc_meas"].values, rtol=0, atol=1e-9)
    walk = simulation.prepare(sc).acc_drift
    assert np.abs(walk).max() > 1e-3  # the walk is there to be seen


def owner(a: np.ndarray) -> np.ndarray:
    """The array that owns a view's memory."""
    while a.base is not None:
        a = a.base
    return a


def test_observations_are_read_only_views_of_the_measurements_only():
    """A controller cannot write an observation, nor reach a true signal or a later sample through it."""
    sc = flexarm.scenario("sim1", SHORT)
    sim = flexarm.Simulator(sc)
    obs = sim.reset()
    for a in obs:
        assert a.shape == (2,) and not a.flags.writeable
        with pytest.raises(ValueError):
            a[0] = 0.0
    record = owner(obs.qm_meas)
    assert owner(obs.acc_meas) is record and record.shape == (sim.n, 4)  # the measurement record: qm_meas and acc_meas per sample
    np.testing.assert_array_equal(record[1:], 0.0)  # nothing after the current sample exists yet
    kept = sim.reset()
    first = [a.copy() for a in kept]
    obs = sim.step(sim.context.tau_ffw[0])
    record = owner(obs.qm_meas)  # a new run, a new record
    np.testing.assert_array_equal(record[2:], 0.0)
    np.testing.assert_array_equal(record[1], np.concatenate(obs))
    for _ in range(5):
        sim.step(sim.context.tau_ffw[sim.k])
    for a, b in zip(kept, first):  # a kept observation does not change
        np.testing.assert_array_equal(a, b)


def test_causality(monkeypatch):
    """The observation at sample k does not change when the measurements after k change."""
    sc = flexarm.scenario("sim1", SHORT, seed=5)
    k0 = 200
    first = Recorder()
    flexarm.simulate(sc, controller=first)
    prepare = simulation.prepare

    def changed_after_k0(sc_, corrections=None):
        prep = prepare(sc_, corrections)
        prep.qm_noise[k0 + 1:] += 1e-3
        prep.acc_noise[k0 + 1:] += 0.5
        return prep

    monkeypatch.setattr(simulation, "prepare", changed_after_k0)
    second = Recorder()
    flexarm.simulate(sc, controller=second)
    for k in range(k0 + 1):
        np.testing.assert_array_equal(first.obs[k].qm_meas, second.obs[k].qm_meas)
        np.testing.assert_array_equal(first.obs[k].acc_meas, second.obs[k].acc_meas)
    assert np.abs(first.obs[k0 + 1].qm_meas - second.obs[k0 + 1].qm_meas).max() > 5e-4
    assert np.abs(first.obs[k0 + 1].acc_meas - second.obs[k0 + 1].acc_meas).max() > 0.4


# -- bad controllers -----------------------------------------------------------------------------


class Returns:
    def __init__(self, value, at=3):
        self.value, self.at, self.pid = value, at, Pid()

    def reset(self, ctx):
        self.pid.reset(ctx)

    def step(self, k, obs):
        tau = self.pid.step(k, obs)
        return self.value if k == self.at else tau


class Raises(Returns):
    def step(self, k, obs):
        if k == self.at:
            raise self.value
        return self.pid.step(k, obs)


class Exits(Returns):
    def step(self, k, obs):
        if k == self.at:
            sys.exit(self.value)
        return self.pid.step(k, obs)


class BadArray:
    """An object that claims to be an array, and fails to be one."""

    def __array__(self, dtype=None, copy=None):
        raise RuntimeError("no array\nfor you")


class BadMessage(Exception):
    def __str__(self):
        raise RuntimeError("no message either")


class BadReset(Returns):
    def reset(self, ctx):
        raise KeyError("gains")


@pytest.mark.parametrize("controller, match", [
    (Returns(np.zeros(3)), r"controller 'Returns' at sample 3 \(t = 0.0030 s\) returned shape \(3,\); expected 2 motor torques \[N m\] as real numbers, shape \(2,\): one per joint$"),
    (Returns([[1.0, 2.0]]), r"at sample 3 .* returned shape \(1, 2\)"),
    (Returns(np.array([np.nan, 1.0])), r"at sample 3 .* returned a non-finite torque \[nan, 1.0\]"),
    (Returns([np.inf, 0.0], at=0), r"at sample 0 .* non-finite torque \[inf, 0.0\]"),
    (Returns("torque"), r"at sample 3 .* returned strings 'torque'; expected 2 motor torques"),
    (Returns(["1", "2"]), r"at sample 3 .* returned strings \['1', '2'\]; expected 2 motor torques \[N m\] as real numbers"),
    (Returns([True, False]), r"returned booleans \[True, False\]"),
    (Returns(np.array([True, False])), r"returned booleans array\(\[ True, False\]\)"),
    (Returns(np.array([1 + 2j, 0])), r"returned complex numbers"),
    (Returns([1.0, 1j]), r"returned complex numbers \[1.0, 1j\]"),
    (Returns([10**400, 0]), r"returned a number too large for a float: \[1000.*\.\.\..*, 0\]"),
    (Returns(BadArray()), r"returned BadArray, which is not numbers \(RuntimeError: no array \| for you\)"),
    (Returns([1.0] * 1_000_000), r"returned shape \(1000000,\)"),
    (Returns([[1.0, "a"], 2.0]), r"returned list, which is not numbers \(ValueError: "),
    (Raises(BadMessage(), at=2), r"at sample 2 .* raised BadMessage: \(its message cannot be shown"),
    (Raises(ValueError("line one\nline two\n"), at=2), r"at sample 2 .* raised ValueError: line one \| line two$"),
    (Returns(None), r"at sample 3 .* returned NoneType"),
    (Returns({"a": 1}), r"at sample 3 .* returned dict"),
    (Raises(ZeroDivisionError("division by zero"), at=7), r"controller 'Raises' at sample 7 .* raised ZeroDivisionError: division by zero"),
    (Exits(4), r"controller 'Exits' at sample 3 .* called sys.exit\(4\)"),
    (BadReset(None), r"controller 'BadReset' in reset\(ctx\) raised KeyError"),
])
@pytest.mark.filterwarnings("error")  # refused, not coerced with a warning (NumPy's ComplexWarning)
def test_bad_controllers_give_one_line_errors(controller, match):
    with pytest.raises(ControllerError, match=match) as info:
        flexarm.simulate(flexarm.scenario("sim1", SHORT), controller=controller)
    assert "\n" not in str(info.value)


def test_torques_are_real_numbers_of_any_numeric_type():
    """Integers, NumPy scalars, fractions and Python integers of any size that fit a float are torques."""
    from fractions import Fraction

    for value in ([1, 2], (np.float32(1.0), np.int8(2)), np.array([1, 2], dtype=np.uint16), [Fraction(1), 2.0],
                  [10**20, 2], np.array([1.0, 2.0], dtype=np.longdouble)):
        tau = controllers.check_torque(value, "probe")
        assert tau.dtype == np.float64 and tau.shape == (2,), value
        assert tau[1] == 2.0 and (tau[0] == 1.0 or tau[0] == 1e20), value
    with pytest.raises(ControllerError, match="non-finite torque"):  # beyond float64's range
        controllers.check_torque(np.array([np.finfo(np.longdouble).max, 0.0], dtype=np.longdouble)
                                 if np.finfo(np.longdouble).max > np.finfo(float).max else [np.inf, 0.0], "probe")


def test_ctrl_c_interrupts_a_controller():
    with pytest.raises(KeyboardInterrupt):
        flexarm.simulate(flexarm.scenario("sim1", SHORT), controller=Raises(KeyboardInterrupt(), at=2))


@pytest.mark.parametrize("spec, match", [
    ("nope", "unknown controller 'nope'; accepted: pid or module:callable"),
    ("no_such_module_xyz:make", "cannot import module 'no_such_module_xyz'"),
    (object(), "must be a name, 'module:callable' or a callable"),
    (lambda: 42, "controller factory '<lambda>' returned int, which has no reset"),
    (lambda: 1 / 0, "controller factory '<lambda>' raised ZeroDivisionError"),
])
def test_bad_specs(spec, match):
    with pytest.raises(ControllerError, match=match):
        controllers.resolve(spec)


def test_module_factory_from_the_current_directory(tmp_path, monkeypatch):
    (tmp_path / "flexarm_ctrl_probe.py").write_text(
        "from flexarm.controllers import Pid\n"
        "from flexarm.parameters import ControllerParameters\n"
        "def make():\n"
        "    return Pid(ControllerParameters.nominal().replace(Kp=(5.0, 3.0)))\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    name, ctrl = controllers.resolve("flexarm_ctrl_probe:make")
    assert name == "flexarm_ctrl_probe:make" and isinstance(ctrl, Pid) and ctrl.gains.Kp == (5.0, 3.0)
    ds = flexarm.simulate(flexarm.scenario("ideal", SHORT), controller="flexarm_ctrl_probe:make")
    assert ds.attrs["controller"] == "flexarm_ctrl_probe:make"


def test_controller_needs_the_compiled_plant():
    with pytest.raises(ParameterError, match="built-in PID only"):
        flexarm.simulate(flexarm.scenario("ideal", SHORT), controller="pid", engine="reference")


# -- the stepping API -------------------------------------------------------------------------------


def test_simulator_misuse():
    sim = flexarm.Simulator(flexarm.scenario("ideal", SHORT))
    with pytest.raises(ControllerError, match="before reset"):
        sim.step([0.0, 0.0])
    with pytest.raises(ControllerError, match="not complete"):
        sim.dataset()
    sim.reset()
    with pytest.raises(ControllerError, match=r"Simulator.step at sample 0 \(t = 0.0000 s\) returned shape \(3,\)"):
        sim.step([1.0, 2.0, 3.0])
    with pytest.raises(ControllerError, match="non-finite"):
        sim.step([np.nan, 0.0])
    with pytest.raises(ControllerError, match=r"Simulator.step at sample 0 .* returned strings \['1', '2'\]"):
        sim.step(["1", "2"])
    with pytest.raises(ControllerError, match=r"returned booleans"):
        sim.step(np.array([True, True]))
    assert sim.k == 0  # refused torques do not advance the run
    for _ in range(sim.n):
        sim.step(sim.context.tau_ffw[sim.k])  # feed-forward only, open loop
    assert sim.done
    with pytest.raises(ControllerError, match="after the last sample"):
        sim.step([0.0, 0.0])
    ds = sim.dataset()
    np.testing.assert_array_equal(ds["tau_m"].values, ds["tau_ffw"].values)
    with pytest.raises(flexarm.errors.ScenarioError, match="not a flexarm Scenario"):
        flexarm.Simulator("sim1")


def test_simulator_divergence_is_a_simulation_error():
    sim = flexarm.Simulator(flexarm.scenario("ideal", SHORT))
    sim.reset()
    with pytest.raises(flexarm.errors.SimulationError, match="diverged at t = ") as first:
        while not sim.done:
            sim.step([500.0, -500.0])
    with pytest.raises(flexarm.errors.SimulationError) as again:  # the run has ended: the same error
        sim.step([0.0, 0.0])
    assert str(again.value) == str(first.value) and "\n" not in str(first.value)
    sim.reset()  # a new run
    sim.step([0.0, 0.0])

"""The compiled kernels (flexarm._native, C from csrc/): their terms against the readable model, the
plant interface, the checks of their arguments and the check that they are as new as csrc/."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flexarm
from flexarm import _kernel, _native, accelerometer, controllers, dynamics, effects
from flexarm.errors import FlexarmError
from flexarm.parameters import ControllerParameters, RobotParameters
from roundoff import LIBRARY_ULPS, assert_within

P0 = RobotParameters.nominal()

# -- the kernel's shortcuts are exact to round-off (issue: no needless transcendental calls) ----------

#: Motor angles [rad]: near zero, and beyond the largest a run reaches (eta 220 times |qa| <= pi: ~700 rad).
angles = st.one_of(st.floats(-1.0, 1.0), st.floats(-1000.0, 1000.0))


def _terms(x: float, e: np.ndarray, s1: float = 0.0, c1: float = 1.0, tau: float = 0.0,
           robot: RobotParameters | None = None, i: int = 0) -> dict[str, float]:
    """The compiled model terms at x (the motor angle or speed, or the deflection): spring, friction, ripple, resolver."""
    return _native._test_terms(_kernel.pack_robot(robot or P0), e, i, x, s1, c1, tau)


@pytest.mark.crosscheck
@settings(max_examples=200, deadline=None)
@given(qm=angles, tau=st.floats(-30.0, 30.0), base=st.sampled_from([1.0, 2.0, 3.0, 0.5, 1.5]),
       n=st.lists(st.integers(-15, 15), min_size=4, max_size=4),
       phases=st.lists(st.floats(-math.pi, math.pi), min_size=4, max_size=4))
def test_ripple_by_harmonics_equals_the_sum_of_sines(qm, tau, base, n, phases):
    """Integer multiples of one base angle: the multiple-angle identities give TorqueRipple.torque."""
    rip = effects.TorqueRipple(A_c=0.01, C=base * n[0], phi_c=phases[0], A_t=(0.02, 0.01, 0.005),
                               T=tuple(base * v for v in n[1:]), phi_t=tuple(phases[1:]))
    e = _kernel.pack_effects(rip, None, None, None, 1.0)
    assert e[_kernel.RIPPLE_HARMONIC] == 1.0
    th = e[_kernel.RIPPLE_BASE] * qm
    got = _terms(qm, e, math.sin(th), math.cos(th), tau)["ripple_torque"]
    # both carry the round-off of their angles (up to |45 qm| ~ 4.5e4 rad: an ulp is 7e-12 rad)
    terms = [(0.01 * abs(tau), rip.C)] + [(a, m) for a, m in zip(rip.A_t, rip.T)]
    tol = 4 * np.finfo(float).eps * sum(a * (abs(m * qm) + 10.0) for a, m in terms)
    assert abs(got - float(rip.torque(qm, tau))) <= tol


@pytest.mark.crosscheck
def test_ripple_with_unrelated_multipliers_takes_the_sines_term_by_term():
    rip = effects.TorqueRipple(C=2.7, T=(6.1, 12.0, math.pi))
    e = _kernel.pack_effects(rip, None, None, None, 1.0)
    assert e[_kernel.RIPPLE_HARMONIC] == 0.0
    for qm in np.linspace(-80.0, 80.0, 41):
        assert abs(_terms(qm, e, 0.0, 1.0, 2.5)["ripple_torque"] - float(rip.torque(qm, 2.5))) < 1e-15


def test_ripple_harmonics_of_the_nominal_ripple():
    e = _kernel.pack_effects(effects.TorqueRipple(), None, None, None, 1.0)
    assert e[_kernel.RIPPLE_BASE] == 3.0
    assert list(e[_kernel.N_C : _kernel.N_T3 + 1]) == [1.0, 2.0, 4.0, 6.0]


#: The largest angle change csrc/plant.c rotates by series (ROTATION_MAX there) [rad].
ROTATION_MAX = 0.5


@settings(max_examples=300, deadline=None)
@given(a=st.floats(-1000.0, 1000.0), d=st.floats(-ROTATION_MAX, ROTATION_MAX))
def test_rotated_sines_are_exact_to_round_off(a, d):
    """sin and cos of a + d from those of a (angle-sum identities, Taylor series of d) against 80-bit sines."""
    s, c = _native._test_rotated(math.sin(a), math.cos(a), d)
    x = np.longdouble(a) + np.longdouble(d)
    assert abs(s - float(np.sin(x))) < 6e-16
    assert abs(c - float(np.cos(x))) < 6e-16


@pytest.mark.crosscheck
def test_resolver_error_by_the_double_angle():
    res = effects.ResolverRipple()
    e = _kernel.pack_effects(None, res, None, None, 1.0)
    for qm in np.linspace(-120.0, 120.0, 97):
        tol = 4 * np.finfo(float).eps * (res.A_r1 * (abs(qm) + 10.0) + res.A_r2 * (abs(2 * qm) + 10.0))
        assert abs(_terms(qm, e)["resolver_error"] - float(res.error(qm))) <= tol


# -- the kernel's stages against the readable model functions, at random states ------------------------

factor = st.floats(0.5, 2.0)


@st.composite
def robots(draw) -> RobotParameters:  # noqa: ANN001
    """Nominal robots with the springs' and friction's parameters scaled at random."""
    def pair(name: str) -> tuple[float, float]:
        return tuple(v * draw(factor) for v in getattr(P0, name))

    k_low = pair("k_low")
    return P0.replace(k_low=k_low, k_high=tuple(k * draw(st.floats(1.0, 5.0)) for k in k_low), psi=pair("psi"),
                      d=pair("d"), f_d=pair("f_d"), f_c=pair("f_c"), mu_k=tuple(draw(st.floats(0.0, 1.0)) for _ in range(2)),
                      beta=pair("beta"), alpha=pair("alpha"), m=pair("m"), jm=pair("jm"))


@pytest.mark.crosscheck
@settings(max_examples=100, deadline=None)
@given(robot=robots(), dq=st.lists(st.floats(-8e-3, 8e-3), min_size=2, max_size=2))
def test_spring_is_tau_s(robot, dq):
    e = np.zeros(_kernel.N_EFFECTS)
    for i in range(2):
        expected = float(dynamics.tau_s(dq[i], robot, joint=i + 1))
        assert abs(_terms(dq[i], e, robot=robot, i=i)["spring"] - expected) <= 1e-12 * (abs(expected) + 1.0)


# spring torques from round-off to far beyond the cubic branch, both signs
signed_torques = st.tuples(st.floats(-300.0, 9.0), st.sampled_from([1.0, -1.0])).map(lambda t: t[1] * 10.0**t[0])


@pytest.mark.crosscheck
@settings(max_examples=150, deadline=None)
@given(robot=st.one_of(robots(), st.just(P0.replace(k_low=P0.k_high))), tau=st.one_of(signed_torques, st.just(0.0)))
def test_deflection_ode_starts_at_tau_s_inverse(robot, tau):
    """The static deflection the feed-forward's ODE starts from is dynamics.tau_s_inverse's (the
    linear spring included, k3 = 0): the same operations, with sinh, asinh and the cube's power
    from the C library against NumPy's (LIBRARY_ULPS each). The Newton step that ends both
    takes the cubic's error to round-off, and its residual ``k_low dq + k3 dq^3 - tau`` cancels
    to a few ulps of ``tau``: within 2 LIBRARY_ULPS + 4 ulps of ``dq``."""
    arm = np.array([[-tau, -tau]])  # tau_s(dq0) = -tau_arm(0)
    dq = _kernel.deflection_ode(arm, np.zeros((1, 2)), _kernel.pack_robot(robot), 1e-3, 1)
    expected = dynamics.tau_s_inverse([tau, tau], robot)
    assert_within(dq[0, 0], expected, 2 * LIBRARY_ULPS + 4, np.abs(expected))


# motor speeds across the friction's regimes: around zero, the Coulomb saturation (alpha w ~ 20)
# and the Stribeck cut-off (beta w ~ 40), and fast
speeds = st.one_of(st.floats(-0.05, 0.05), st.floats(-1.0, 1.0), st.floats(-200.0, 200.0), st.floats(-1000.0, 1000.0))


@pytest.mark.crosscheck
@settings(max_examples=200, deadline=None)
@given(robot=robots(), w=speeds)
def test_friction_is_motor_friction(robot, w):
    e = np.zeros(_kernel.N_EFFECTS)
    expected = dynamics.motor_friction([w, w], robot)
    for i in range(2):
        assert abs(_terms(w, e, robot=robot, i=i)["friction"] - expected[i]) <= 1e-13 * (abs(expected[i]) + 1.0)


@pytest.mark.crosscheck
@settings(max_examples=150, deadline=None)
@given(robot=robots(),
       qa=st.lists(st.floats(-1.2, 1.2), min_size=2, max_size=2),
       dq=st.lists(st.floats(-6e-3, 6e-3), min_size=2, max_size=2),
       rates=st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4),
       tau=st.lists(st.floats(-25.0, 25.0), min_size=2, max_size=2),
       t=st.floats(0.0, 3.0), force=st.booleans(), ripple=st.booleans(), chirp=st.booleans())
def test_rhs_is_forward_dynamics(robot, qa, dq, rates, tau, t, force, ripple, chirp):
    """_kernel.rhs against dynamics.forward_dynamics with the effects' torques and the tcp force."""
    x = np.array([*qa, qa[0] - dq[0], qa[1] - dq[1], *rates])
    tau = np.array(tau)
    rip = effects.TorqueRipple() if ripple else None
    md = effects.MotorChirp() if chirp else None
    tcp = effects.TcpForce(t_on=0.0, t_off=10.0) if force else None
    p, e = _kernel.pack_robot(robot), _kernel.pack_effects(rip, None, md, tcp, 3.0)
    out = np.empty(8)
    _kernel.rhs(x, tau, t, force, p, e, out)
    eta = np.asarray(robot.eta)
    u = tau.copy()
    if rip is not None:
        u = u + rip.torque(eta * x[2:4], tau)
    if md is not None:
        u = u + md.torque(t, 3.0)
    expected = dynamics.forward_dynamics(x[:4], x[4:], u, robot, tcp_force=tcp.force(t) if tcp else None)
    np.testing.assert_array_equal(out[:4], x[4:])
    np.testing.assert_allclose(out[4:], expected, rtol=1e-10, atol=1e-9 * (np.abs(expected).max() + 1.0))


@settings(max_examples=100, deadline=None)
@given(x=st.lists(st.floats(-2.0, 2.0), min_size=8, max_size=8),
       step=st.lists(st.floats(-3e-3, 3e-3), min_size=4, max_size=4))
def test_angles_rotated_from_a_nearby_state(x, step):
    """The angles of an RK4 stage rotated from the sample's state (angle-sum identities) against sin and cos calls."""
    p = _kernel.pack_robot(P0)
    e = _kernel.pack_effects(effects.TorqueRipple(), None, None, None, 1.0)
    x0 = np.array(x)
    xs = x0 + np.array([*step, 0.0, 0.0, 0.0, 0.0])
    near = _native._test_angles(xs, np.array(_native._test_angles(x0, None, p, e)), p, e)
    direct = _native._test_angles(xs, None, p, e)
    np.testing.assert_allclose(near, direct, rtol=0, atol=1e-15 * 300)  # the ripple's base angles reach ~300 rad


mountings = st.one_of(st.none(), st.builds(
    lambda rx, rz, dphi: accelerometer.Mounting(r=(rx, rz), dphi=dphi),
    st.floats(-0.02, 0.02), st.floats(-0.02, 0.02), st.floats(-0.1, 0.1)))


@pytest.mark.crosscheck
@settings(max_examples=150, deadline=None)
@given(qa=st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=2),
       rates=st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=2),
       acc=st.lists(st.floats(-30.0, 30.0), min_size=2, max_size=2), mounting=mountings)
def test_specific_force_is_the_accelerometer_model(qa, rates, acc, mounting):
    """The plant's compiled accelerometer (flexarm.Simulator's observations) against accelerometer.specific_force."""
    x = np.array([*qa, 0.0, 0.0, *rates, 0.0, 0.0])  # the motor side does not enter
    got = _native._test_specific_force(x, acc[0], acc[1], _kernel.pack_robot(P0), _kernel.pack_sensor(mounting, P0.g))
    expected = accelerometer.specific_force(qa, rates, acc, P0, mounting)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * (np.abs(expected).max() + 1.0))


@pytest.mark.crosscheck
def test_specific_force_at_rest_is_gravity_in_the_sensor_frame():
    """Analytic case: at rest the reading is g rotated by phi = qa1 + qa2 (+ the mounting's dphi): (-g sin, g cos)."""
    for qa, mounting in (((0.3, -0.9), None), ((1.1, 0.4), accelerometer.Mounting(r=(0.004, -0.005), dphi=0.035))):
        phi = sum(qa) + (mounting.dphi if mounting else 0.0)
        got = _native._test_specific_force(np.array([*qa, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), 0.0, 0.0,
                                           _kernel.pack_robot(P0), _kernel.pack_sensor(mounting, P0.g))
        np.testing.assert_allclose(got, (-P0.g * math.sin(phi), P0.g * math.cos(phi)), rtol=0, atol=1e-14)


# -- the PID against a hand-computed sequence ------------------------------------------------------------

#: Gains Kp = 11, Ki = 55, Kd = 0.5 (nominal joint 1), Ts = 1 ms; errors e_k and feed-forward.
PID_ERRORS = (0.001, 0.003, -0.002, 0.0005)
PID_FFW = (1.0, 2.0, 3.0, 4.0)
#: tau_k = ffw_k + Kp e_k + Ki Ts sum(e) + Kd (e_k - e_{k-1}) / Ts, e_{-1} = e_0, by hand:
#: k=0: 1 + 0.011   + 55e-3 * 0.001  + 0                     = 1.011055
#: k=1: 2 + 0.033   + 55e-3 * 0.004  + 0.5 * 0.002 / 1e-3    = 3.03322
#: k=2: 3 - 0.022   + 55e-3 * 0.002  + 0.5 * -0.005 / 1e-3   = 0.47811
#: k=3: 4 + 0.0055  + 55e-3 * 0.0025 + 0.5 * 0.0025 / 1e-3   = 5.2556375
PID_TORQUES = (1.011055, 3.03322, 0.47811, 5.2556375)


def test_kernel_pid_against_a_hand_computed_sequence():
    state = np.zeros((2, 2))
    got = [_native._test_pid(k, e, f, 1e-3, 11.0, 55.0, 0.5, state, 0) for k, (e, f) in enumerate(zip(PID_ERRORS, PID_FFW))]
    np.testing.assert_allclose(got, PID_TORQUES, rtol=1e-14)
    assert state[_kernel.E_SUM, 0] == pytest.approx(sum(PID_ERRORS), rel=1e-15)
    np.testing.assert_array_equal(state[:, 1], 0.0)  # joint 2 untouched


def test_python_pid_against_the_hand_computed_sequence():
    gains = ControllerParameters.nominal().replace(Kp=(11.0, 11.0), Ki=(55.0, 55.0), Kd=(0.5, 0.5), ts=1e-3)
    pid = controllers.Pid(gains)
    got = [pid.update([e, 0.0], [0.0, 0.0], [f, 0.0])[0] for e, f in zip(PID_ERRORS, PID_FFW)]
    np.testing.assert_allclose(got, PID_TORQUES, rtol=1e-14)


def test_closed_loop_runs_the_hand_computed_pid():
    """The compiled loop's torques at its first samples, from its recorded measurements, by the same hand formula."""
    sc = flexarm.scenario("sim1", "A", seed=3)
    ds = flexarm.simulate(sc)
    g = sc.controller
    e = ds["qm_ref"].values - ds["qm_meas"].values
    de = np.diff(e, axis=0, prepend=e[:1])
    expected = ds["tau_ffw"].values + np.multiply(g.Kp, e) + np.multiply(g.Ki, np.cumsum(e, axis=0)) * g.ts \
        + np.multiply(g.Kd, de) / g.ts
    np.testing.assert_allclose(ds["tau_m"].values, expected, rtol=0, atol=1e-10)


@settings(max_examples=50, deadline=None)
@given(errors=st.lists(st.lists(st.floats(-1e-2, 1e-2), min_size=2, max_size=2), min_size=1, max_size=30))
def test_kernel_pid_is_the_python_pid(errors):
    gains = ControllerParameters.nominal()
    pid, state = controllers.Pid(gains), np.zeros((2, 2))
    for k, e in enumerate(errors):
        expected = pid.update(e, [0.0, 0.0], [0.5, -0.5])
        got = [_native._test_pid(k, e[i], (0.5, -0.5)[i], gains.ts, gains.Kp[i], gains.Ki[i], gains.Kd[i], state, i)
               for i in range(2)]
        np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-15)


def test_a_python_loop_on_observe_and_plant_sample_is_closed_loop():
    """The plant interface for a controller outside the kernel, driven by the Python PID, records the
    built-in loop's every row (the effects' ground truth too) and ends in its state, bit for bit."""
    sc = flexarm.scenario("sim2", flexarm.paths.cartesian_path([(1.30, 0.80), (1.35, 0.84)], [0.15], hold=(0.05, 0.05)),
                          motor_chirp=effects.MotorChirp(), tcp_force=effects.TcpForce(t_on=0.08, t_off=0.1705))
    prep = flexarm.simulation.prepare(sc)
    p = _kernel.pack_robot(prep.robot, sc.controller)
    e = _kernel.pack_effects(sc.torque_ripple, sc.resolver_ripple, sc.motor_chirp, sc.tcp_force, sc.path.duration)
    expected, status, n, x_end, _ = _kernel.closed_loop(p, e, prep.ff.qm_ref, prep.ff.tau_ffw, prep.qm_noise,
                                                         prep.x0, sc.ts, prep.n_sub)
    assert status == _kernel.OK and n == prep.sample.t.size
    out, x, pid = np.zeros((_kernel.N_OUT, n, 2)), prep.x0.copy(), controllers.Pid(sc.controller)
    for k in range(n):
        assert _kernel.observe(x, k, prep.qm_noise, p, e, out) == _kernel.OK
        tau = pid.update(prep.ff.qm_ref[k], out[_kernel.QM_MEAS, k], prep.ff.tau_ffw[k])
        _kernel.plant_sample(x, tau, k, sc.ts, prep.n_sub, p, e, out)
    for row in (_kernel.QM_RESOLVER, _kernel.TAU_RIPPLE, _kernel.TAU_CHIRP):
        assert np.abs(out[row]).max() > 0, row  # every effect is on
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(x, x_end)


# -- the arguments are checked: a ValueError that names the argument, never a crash -------------------


def test_wrong_arrays_are_refused_naming_the_argument():
    p, e = _kernel.pack_robot(P0), _kernel.pack_effects(None, None, None, None, 1.0)
    x, tau = np.zeros(8), np.zeros(2)
    with pytest.raises(ValueError, match=r"rk4_interval: x must be .*shape \(8,\)"):
        _native.rk4_interval(np.zeros(7), tau, 0.0, 1e-3, 3, p, e)
    with pytest.raises(ValueError, match=r"rk4_interval: x must be a C-contiguous, writable float64"):
        _native.rk4_interval(np.zeros(16)[::2], tau, 0.0, 1e-3, 3, p, e)
    with pytest.raises(ValueError, match=r"rk4_interval: x must be a C-contiguous, writable float64"):
        x_readonly = np.zeros(8)
        x_readonly.flags.writeable = False
        _native.rk4_interval(x_readonly, tau, 0.0, 1e-3, 3, p, e)
    with pytest.raises(ValueError, match=r"rk4_interval: tau_m must be a float64 array .* got format f"):
        _native.rk4_interval(x, np.zeros(2, dtype=np.float32), 0.0, 1e-3, 3, p, e)
    with pytest.raises(ValueError, match=r"rk4_interval: p \(the packed robot\)"):
        _native.rk4_interval(x, tau, 0.0, 1e-3, 3, p[:-1], e)
    with pytest.raises(ValueError, match=r"rk4_interval: n_sub must be positive"):
        _native.rk4_interval(x, tau, 0.0, 1e-3, 0, p, e)
    n = 5
    with pytest.raises(ValueError, match=r"closed_loop: qm_noise must be .*\(n, 2\), n as qm_ref's"):
        _kernel.closed_loop(p, e, np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n - 1, 2)), x, 1e-3, 3)
    with pytest.raises(ValueError, match=r"plant_sample: k = 5 is not a sample of the 5"):
        _kernel.plant_sample(x, tau, n, 1e-3, 3, p, e, np.zeros((_kernel.N_OUT, n, 2)))
    with pytest.raises(ValueError, match=r"filter_pass: ir = 8 leaves no room"):
        _kernel.filter_pass(p, e, np.zeros(_kernel.N_EKF), np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)),
                            np.zeros(10), np.ones(10), 1e-3, 3, -1, -1, -1, 8, False, np.zeros((n, 4, 0)))


def test_the_plant_iterator_ends_after_the_last_samples_torques():
    """One status per sample and one after the last sample's torques (the record complete), then the end."""
    sc = flexarm.scenario("sim1", flexarm.paths.cartesian_path([(1.30, 0.80), (1.301, 0.801)], [0.05], hold=(0.0, 0.0)))
    prep = flexarm.simulation.prepare(sc)
    n = prep.sample.t.size
    x, tau, out, meas = prep.x0.copy(), np.zeros(2), np.zeros((_kernel.N_OUT, n, 2)), np.zeros((n, 4))
    plant = _kernel.plant(x, tau, sc.ts, prep.n_sub, _kernel.pack_robot(prep.robot), _kernel.pack_effects(
        None, None, None, None, 1.0), _kernel.pack_sensor(None, P0.g), np.zeros((n, 6)), out, meas)
    assert list(plant) == [_kernel.OK] * (n + 1)
    assert next(plant, None) is None
    assert np.all(out[_kernel.QA_DDOT] != 0.0) and np.all(meas[:, _kernel.MEAS_ACC + 1] != 0.0)


# -- a cache that cannot go stale: kernels older than csrc/ are refused -------------------------------

ROOT = Path(__file__).resolve().parents[1]

#: closed_loop's record of a short run, printed as the repr of its sum (bits, not rounded).
_CLOSED_LOOP = """
import flexarm
from flexarm import _kernel, simulation
sc = flexarm.scenario("sim1", "A")
prep = simulation.prepare(sc)
out = _kernel.closed_loop(_kernel.pack_robot(prep.robot, sc.controller), _kernel.pack_effects(None, None, None, None, 1.0),
                          prep.ff.qm_ref, prep.ff.tau_ffw, prep.qm_noise, prep.x0, sc.ts, prep.n_sub)[0]
print(repr(float(out[_kernel.QA].sum())))
"""


def _build(tree: Path) -> None:
    subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--build-lib", "src", "--parallel", "2"], cwd=tree,
                   check=True, capture_output=True)


def _closed_loop(tree: Path) -> subprocess.CompletedProcess:
    env = {"PYTHONPATH": str(tree / "src"), "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-c", _CLOSED_LOOP], cwd=tree, capture_output=True, text=True, env=env)


_READ_ONLY_INSTALL = """
import flexarm
from flexarm.cli import main
for argv in (["--help"], ["info"]):
    try:
        status = main(argv)
    except SystemExit as exc:
        status = exc.code
    assert status == 0, (argv, status)
ds = flexarm.simulate(flexarm.scenario("sim1", "A"))
assert ds["P"].shape == (3301, 2)
print("ok")
"""


def test_a_read_only_install_without_a_home_runs_and_writes_nothing(tmp_path):
    """An installed copy where nothing can be written (here: files where the package's
    __pycache__ and the user's cache directory would go, which stops root too) imports, prints
    its help and its info and runs a simulation, saying nothing on stderr: the kernels were
    compiled when the package was built, and nothing is cached at run time."""
    import os

    site = tmp_path / "site"
    shutil.copytree(Path(flexarm.__file__).parent, site / "flexarm", ignore=shutil.ignore_patterns("__pycache__"))
    (site / "flexarm" / "__pycache__").write_text("not a directory")
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / ".cache").write_text("not a directory")
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_CACHE_HOME", "MPLCONFIGDIR")}
    env.update(HOME=str(tmp_path / "home"), PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1")
    done = subprocess.run([sys.executable, "-c", _READ_ONLY_INSTALL], capture_output=True, text=True, env=env,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.rstrip().endswith("ok")
    assert done.stderr == ""


def test_a_changed_callee_is_refused_until_rebuilt_then_changes_the_caller(tmp_path):
    """A scratch copy of the checkout, built in place: a change of the right-hand side (plant.c) that
    closed_loop (loop.c) calls makes the first kernel call refuse the old module in one line; rebuilt,
    closed_loop's record changes."""
    tree = tmp_path / "flexarm"
    shutil.copytree(ROOT / "csrc", tree / "csrc")
    shutil.copytree(ROOT / "src" / "flexarm", tree / "src" / "flexarm",
                    ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    shutil.copy(ROOT / "setup.py", tree)
    _build(tree)
    before = _closed_loop(tree)
    assert before.returncode == 0, before.stderr
    plant_c = tree / "csrc" / "plant.c"
    source = plant_c.read_text()
    assert source.count("double m11 = a - 2.0 * b * s2;") == 1
    plant_c.write_text(source.replace("double m11 = a - 2.0 * b * s2;", "double m11 = a - 2.5 * b * s2;"))
    # dated clearly after the build: the distutils of older setuptools compares whole seconds, and
    # an edit within the build's second would be taken for up to date (the check below still refuses)
    built = max(f.stat().st_mtime for f in (tree / "src" / "flexarm").glob("_native*"))
    os.utime(plant_c, (built + 2.0, built + 2.0))
    stale = _closed_loop(tree)
    assert stale.returncode != 0, stale.stdout
    assert stale.stderr.splitlines()[-1] == (
        f"flexarm.errors.FlexarmError: the compiled kernels are older than {tree / 'csrc'}: run pip install -e .")
    _build(tree)
    after = _closed_loop(tree)
    assert after.returncode == 0, after.stderr
    assert float(after.stdout) != float(before.stdout), (before.stdout, after.stdout)


def test_kernels_as_new_as_the_checkout_run():
    """This checkout's own module is as new as its csrc/ (else every kernel call would refuse)."""
    from flexarm._sources import source_hash

    if (ROOT / "csrc").is_dir():
        assert _native.SOURCE_HASH == source_hash(ROOT / "csrc")
    assert _kernel.native() is _native


def test_a_module_older_than_the_sources_is_one_flexarm_error(monkeypatch):
    monkeypatch.setattr(_kernel, "_native", None)
    monkeypatch.setattr(_kernel, "_CSRC", ROOT / "csrc")
    monkeypatch.setattr(_kernel, "source_hash", lambda csrc: "0" * 64)
    with pytest.raises(FlexarmError, match=r"^the compiled kernels are older than .*csrc: run pip install -e \.$"):
        _kernel.deflection_ode(np.zeros((2, 2)), np.zeros((2, 2)), _kernel.pack_robot(P0), 1e-3, 1)


def test_a_checkout_that_was_not_built_is_one_flexarm_error(monkeypatch):
    monkeypatch.setattr(_kernel, "_native", None)
    monkeypatch.setattr(_kernel, "_compiled", None)
    monkeypatch.setattr(_kernel, "_IMPORT_ERROR", ImportError("No module named 'flexarm._native'"), raising=False)
    with pytest.raises(FlexarmError, match=r"^the compiled kernels \(flexarm._native\) are not built .*: run pip install -e \.$"):
        _kernel.pack_robot(P0)

"""The compiled kernel: nothing compiles at import; a second process loads it from the disk cache."""

from __future__ import annotations

import subprocess
import sys

_IMPORT_ONLY = """
import flexarm, flexarm.estimators
from flexarm import _kernel, estimators
from numba.core.registry import CPUDispatcher
dispatchers = [v for m in (_kernel, estimators) for v in vars(m).values() if isinstance(v, CPUDispatcher)]
assert len(dispatchers) >= 8, dispatchers
assert all(not d.signatures for d in dispatchers), [d.__name__ for d in dispatchers if d.signatures]
print("ok")
"""

_SECOND_RUN = """
import flexarm
from flexarm import _kernel
flexarm.simulate(flexarm.scenario("sim1", "A"))
for d in (_kernel.closed_loop, _kernel.deflection_ode):
    assert sum(d.stats.cache_misses.values()) == 0, (d.__name__, d.stats)
    assert sum(d.stats.cache_hits.values()) >= 1, (d.__name__, d.stats)
print("ok")
"""


def run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout


def test_import_compiles_nothing():
    assert run(_IMPORT_ONLY).strip() == "ok"


def test_second_process_loads_the_cache():
    import flexarm

    flexarm.simulate(flexarm.scenario("sim1", "A"))  # compiled (or loaded) and cached here
    assert run(_SECOND_RUN).strip() == "ok"


# -- the kernel's shortcuts are exact to round-off (issue: no needless transcendental calls) ----------

import math  # noqa: E402

import pytest  # noqa: E402

import numpy as np  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import flexarm  # noqa: E402
from flexarm import _kernel, effects  # noqa: E402

#: Motor angles [rad]: near zero, and beyond the largest a run reaches (eta 220 times |qa| <= pi: ~700 rad).
angles = st.one_of(st.floats(-1.0, 1.0), st.floats(-1000.0, 1000.0))


def _values(e: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in e)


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
    got = _kernel.ripple_torque(qm, math.sin(th), math.cos(th), tau, _values(e))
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
        assert abs(_kernel.ripple_torque(qm, 0.0, 1.0, 2.5, _values(e)) - float(rip.torque(qm, 2.5))) < 1e-15


def test_ripple_harmonics_of_the_nominal_ripple():
    e = _kernel.pack_effects(effects.TorqueRipple(), None, None, None, 1.0)
    assert e[_kernel.RIPPLE_BASE] == 3.0
    assert list(e[_kernel.N_C : _kernel.N_T3 + 1]) == [1.0, 2.0, 4.0, 6.0]


@settings(max_examples=300, deadline=None)
@given(a=st.floats(-1000.0, 1000.0), d=st.floats(-_kernel._ROTATION_MAX, _kernel._ROTATION_MAX))
def test_rotated_sines_are_exact_to_round_off(a, d):
    """sin and cos of a + d from those of a (angle-sum identities, Taylor series of d) against 80-bit sines."""
    s, c = _kernel._rotated(math.sin(a), math.cos(a), d)
    x = np.longdouble(a) + np.longdouble(d)
    assert abs(s - float(np.sin(x))) < 6e-16
    assert abs(c - float(np.cos(x))) < 6e-16


@pytest.mark.crosscheck
def test_resolver_error_by_the_double_angle():
    res = effects.ResolverRipple()
    e = _values(_kernel.pack_effects(None, res, None, None, 1.0))
    for qm in np.linspace(-120.0, 120.0, 97):
        tol = 4 * np.finfo(float).eps * (res.A_r1 * (abs(qm) + 10.0) + res.A_r2 * (abs(2 * qm) + 10.0))
        assert abs(_kernel.resolver_error(qm, e) - float(res.error(qm))) <= tol


# -- a visible first use -------------------------------------------------------------------------

_COMPILE_SMALL_KERNELS = """
import numpy as np, flexarm
from flexarm import _kernel
p = _kernel.pack_robot(flexarm.RobotParameters.nominal())
_kernel.motor_reference(np.zeros((3, 3, 2)), np.zeros((3, 3, 2)), np.zeros((3, 2)), p)  # a first compile
_kernel.arm_torque_derivatives(np.zeros((5, 3, 2)), p)         # a second one: still one line
print("ok")
"""


def test_a_users_function_without_a_module_compiles_beside_flexarm():
    """The compile notice ignores what is not flexarm's, even a function made by exec() whose
    __module__ is None (it raised AttributeError inside numba's compile, failing the user's code)."""
    import numba

    namespace: dict = {}
    exec("def twice(x):\n    return 2.0 * x\n", namespace)
    assert namespace["twice"].__module__ is None
    assert numba.njit(namespace["twice"])(1.5) == 3.0


def test_compiling_says_so_once_and_loading_says_nothing(tmp_path):
    """With a fresh cache the first compile prints one line on stderr; a second process loads silently."""
    import os

    from flexarm._kernel import COMPILING_MESSAGE

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    first = subprocess.run([sys.executable, "-c", _COMPILE_SMALL_KERNELS], capture_output=True, text=True,
                           check=True, env=env)
    assert first.stdout.strip() == "ok"
    assert first.stderr.splitlines() == [COMPILING_MESSAGE]
    second = subprocess.run([sys.executable, "-c", _COMPILE_SMALL_KERNELS], capture_output=True, text=True,
                            check=True, env=env)
    assert second.stdout.strip() == "ok"
    assert second.stderr == ""


_READ_ONLY_INSTALL = """
import sys
from flexarm import _compiled
from flexarm.cli import main
assert _compiled.NO_DISK_CACHE
for argv in (["--help"], ["info"]):
    try:
        status = main(argv)
    except SystemExit as exc:
        status = exc.code
    assert status == 0, (argv, status)
""" + _COMPILE_SMALL_KERNELS


def test_a_read_only_install_without_a_home_compiles_without_a_disk_cache(tmp_path):
    """An install where neither the package's __pycache__ nor the user's cache directory can be
    made (here: files in their place, which stops root too) imports, prints its help and its
    info, and runs its kernels compiled for the process, saying so once with how to keep them."""
    import os
    import shutil

    import flexarm
    from flexarm._compiled import NO_DISK_CACHE_HINT

    site = tmp_path / "site"
    shutil.copytree(os.path.dirname(flexarm.__file__), site / "flexarm",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    (site / "flexarm" / "__pycache__").write_text("not a directory")
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / ".cache").write_text("not a directory")
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(HOME=str(tmp_path / "home"), PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1")
    done = subprocess.run([sys.executable, "-c", _READ_ONLY_INSTALL], capture_output=True, text=True, env=env,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.rstrip().endswith("ok")
    assert done.stderr.splitlines() == [f"flexarm: compiling the simulation kernels ({NO_DISK_CACHE_HINT})"]


# -- the kernel's stages against the readable model functions, at random states ------------------------

from flexarm import accelerometer, controllers, dynamics  # noqa: E402
from flexarm.parameters import ControllerParameters, RobotParameters  # noqa: E402
from roundoff import LIBRARY_ULPS, assert_within  # noqa: E402

P0 = RobotParameters.nominal()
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


def _robot_values(robot: RobotParameters) -> tuple[float, ...]:
    return tuple(float(v) for v in _kernel.pack_robot(robot).ravel())


@pytest.mark.crosscheck
@settings(max_examples=100, deadline=None)
@given(robot=robots(), dq=st.lists(st.floats(-8e-3, 8e-3), min_size=2, max_size=2))
def test_spring_is_tau_s(robot, dq):
    pt = _robot_values(robot)
    for i in range(2):
        expected = float(dynamics.tau_s(dq[i], robot, joint=i + 1))
        assert abs(_kernel.spring(dq[i], pt, i) - expected) <= 1e-12 * (abs(expected) + 1.0)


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
    pt = _robot_values(robot)
    expected = dynamics.motor_friction([w, w], robot)
    for i in range(2):
        assert abs(_kernel.friction(w, pt, i) - expected[i]) <= 1e-13 * (abs(expected[i]) + 1.0)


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
    """_angles_near (angle-sum identities from the sample's state) against _angles (sin and cos calls)."""
    p = _robot_values(P0)
    e = _values(_kernel.pack_effects(effects.TorqueRipple(), None, None, None, 1.0))
    x0 = tuple(x)
    xs = tuple(v + d for v, d in zip(x0, (*step, 0.0, 0.0, 0.0, 0.0)))
    near = _kernel._angles_near(xs, _kernel._angles(x0, p, e), p, e)
    direct = _kernel._angles(xs, p, e)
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
    x = (*qa, 0.0, 0.0, *rates, 0.0, 0.0)  # the motor side does not enter
    got = _kernel._specific_force(x, acc[0], acc[1], _robot_values(P0), _kernel.pack_sensor(mounting, P0.g))
    expected = accelerometer.specific_force(qa, rates, acc, P0, mounting)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * (np.abs(expected).max() + 1.0))


@pytest.mark.crosscheck
def test_specific_force_at_rest_is_gravity_in_the_sensor_frame():
    """Analytic case: at rest the reading is g rotated by phi = qa1 + qa2 (+ the mounting's dphi): (-g sin, g cos)."""
    for qa, mounting in (((0.3, -0.9), None), ((1.1, 0.4), accelerometer.Mounting(r=(0.004, -0.005), dphi=0.035))):
        phi = sum(qa) + (mounting.dphi if mounting else 0.0)
        got = _kernel._specific_force((*qa, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0, 0.0, _robot_values(P0),
                                      _kernel.pack_sensor(mounting, P0.g))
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
    got = [_kernel.pid(k, e, f, 1e-3, 11.0, 55.0, 0.5, state, 0) for k, (e, f) in enumerate(zip(PID_ERRORS, PID_FFW))]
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
        got = [_kernel.pid(k, e[i], (0.5, -0.5)[i], gains.ts, gains.Kp[i], gains.Ki[i], gains.Kd[i], state, i)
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

"""The front door: :func:`simulate` runs a :class:`~flexarm.scenarios.Scenario` and returns its signals.

Pipeline (one stage per module): path sampled at Ts (:mod:`flexarm.paths`) -> motor reference
and feed-forward (:mod:`flexarm.feedforward`) -> sampled closed loop with the effects, the robot
integrated between samples (:mod:`flexarm._kernel`, compiled; or the readable NumPy reference
loop of this module) -> sensors and signals as NumPy arrays (:func:`record`, a :class:`Record`)
-> an ``xarray.Dataset`` (:mod:`flexarm.dataset`; docs/model.md section 10).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np

from . import __version__, _kernel, dynamics
from .controllers import Pid
from .corrections import CORRECTION_SIGNALS, Corrections
from .errors import ParameterError, ScenarioError, SimulationError, shown
from .feedforward import FeedForward, feedforward, ode_substeps
from .parameters import RobotParameters
from .paths import PathSample
from .scenarios import TCP_ACCURACY, Scenario

if TYPE_CHECKING:
    import xarray as xr

__all__ = [
    "simulate", "SIGNALS", "STREAMS", "FRICTION_STEP", "SPRING_STEP", "ACCURACY_ORDER",
    "substeps", "MAX_SUBSTEPS", "step_count", "friction_rate", "spring_frequency", "prepare", "Prepared", "record", "Record", "COORDS",
]

#: The RK4 step at the default accuracy budget, in units of the motors' fastest time constant
#: ``1 / lambda_f`` (:func:`friction_rate`: the smoothed Coulomb friction's slope at zero speed
#: over the motor inertia, ~0.13 ms at the nominal parameters; RK4 is stable up to
#: ``h lambda = 2.785``). With the refinement of the samples where a friction switches
#: (flexarm._kernel.REFINE), this step is 1/3 ms at the nominal parameters (3 sub-steps per
#: 1 ms sample) and leaves, against runs with 64 sub-steps per 1 ms (converged to ~0.01 um, and
#: within 0.01 um of DOP853 at rtol 1e-12), a worst tcp error of 0.21 um over ideal, sim1, sim2 x
#: A-D, chirp, tcp force, Ts 0.5 and 2 ms, 4x stiffer and softer springs, seeds 1-3 and a CSV
#: path (benchmarks/RESULTS.md, accuracy): a margin of ~5 to the 1 um budget. Without the
#: refinement the same step leaves 1.5 um, and even 1/8 ms 0.45 um (the error comes from the
#: speed reversals, not from the smooth parts).
FRICTION_STEP = 2.6

#: The RK4 step in units of the period of the fastest spring mode over 2 pi (:func:`spring_frequency`).
#: At the nominal parameters the modes are 60 times slower than the friction and this never
#: binds; it guards very stiff springs (RK4's error per step on an oscillation ~ (omega h)^5 / 120).
SPRING_STEP = 0.5

#: Measured order of the worst tcp error in the step size, sub-steps 3-30 per 1 ms with the
#: refinement: a budget ``a`` tighter than 1 um takes steps ``(a / 1 um)^(1/3)`` times shorter.
ACCURACY_ORDER = 3

#: The most RK4 steps per sample period a run may take (:func:`substeps`, and the feed-forward's
#: deflection ODE, :func:`flexarm.feedforward.ode_substeps`). The nominal robot takes 3 at Ts = 1 ms
#: and 289 at the extremes accepted (Ts = 10 ms and a 1 nm budget). A step of the closed loop costs
#: 0.83 us per sample (sim1 on A, 29 against 3 steps per sample: 80 and 9.1 ms, 2026-12-24), so
#: 1000 steps per sample make path A's 3301 samples take 2.7 s instead of 9 ms, a 1000-run batch
#: 45 min. A scenario that needs more (springs or a friction far stiffer than any real robot's, a
#: motor far lighter; 1e16 N m/rad needs 1e5 steps, 1e308 overflows) is refused before anything
#: runs, naming the rate and its parameters.
MAX_SUBSTEPS = 1000

#: The run's random streams, spawned from its seed in this order (one per effect), so that the
#: motor-angle noise does not depend on the accelerometer settings, and vice versa.
STREAMS = ("qm_noise", "acc_noise", "drift_walk")

#: Recorded signals: name -> (second dimension, unit, description). Order as in docs/model.md section 10.
SIGNALS: dict[str, tuple[str, str, str]] = {
    "P_ref": ("axis", "m", "reference tcp position in {b}"),
    "P": ("axis", "m", "true tcp position in {b}"),
    "qa_ref": ("joint", "rad", "reference arm angles"),
    "qa": ("joint", "rad", "true arm angles"),
    "qa_dot": ("joint", "rad/s", "true arm angular rates"),
    "qa_ddot": ("joint", "rad/s^2", "true arm angular accelerations"),
    "qm_ref": ("joint", "rad", "motor angle reference, motor side"),
    "qm": ("joint", "rad", "true motor angles, motor side"),
    "qm_meas": ("joint", "rad", "measured motor angles, motor side"),
    "tau_ffw": ("joint", "N m", "feed-forward motor torque"),
    "tau_m": ("joint", "N m", "commanded motor torque (the controller's: feed-forward + PID by default)"),
    "u_m": ("joint", "N m", "applied motor torque (with ripple and disturbance)"),
    "acc": ("sensor_axis", "m/s^2", "true specific force at the nominal sensor point, nominal {s}"),
    "acc_meas": ("sensor_axis", "m/s^2", "accelerometer measurement"),
    # Ground truth of the disturbances (zero where an effect is off): what each adds, at the sample.
    "F_tcp": ("axis", "N", "tcp force disturbance acting, in {b}"),
    "qm_noise": ("joint", "rad", "motor-angle measurement noise in qm_meas"),
    "qm_resolver": ("joint", "rad", "resolver ripple in qm_meas (qm_meas = qm + qm_noise + qm_resolver)"),
    "tau_ripple": ("joint", "N m", "torque ripple in u_m"),
    "tau_chirp": ("joint", "N m", "motor torque disturbance (chirp) in u_m (u_m = tau_m + tau_ripple + tau_chirp)"),
    "acc_mount": ("sensor_axis", "m/s^2", "true specific force at the sensor's true mounting, in its true frame"),
    "acc_offset": ("sensor_axis", "m/s^2", "accelerometer offset (drift, and its walk) in acc_meas"),
    "acc_noise": ("sensor_axis", "m/s^2",
                  "accelerometer noise in acc_meas (acc_meas = acc_mount + acc_offset + acc_noise)"),
}
#: The labels of the second dimensions of :data:`SIGNALS`.
COORDS = {"axis": ["x", "z"], "joint": ["1", "2"], "sensor_axis": ["xs", "zs"]}


class Record(NamedTuple):
    """A run's signals as NumPy arrays: what :func:`simulate` returns as a dataset (:func:`record`)."""

    #: Sample times, shape (n,) [s].
    t: np.ndarray
    #: Each signal of ``meta``, shape (n, 2), in its unit.
    values: dict[str, np.ndarray]
    #: Signal name -> (second dimension, unit, description): :data:`SIGNALS`, and the
    #: corrections' signals (:data:`flexarm.corrections.CORRECTION_SIGNALS`) of a corrected run.
    meta: dict[str, tuple[str, str, str]]
    #: The dataset's attributes: scenario, path, seed, ts, controller, version, settings as JSON.
    attrs: dict[str, object]


#: The ``controller`` attribute of a run of the built-in PID (either engine).
BUILT_IN = "pid (built-in)"


def friction_rate(robot: RobotParameters) -> float:
    """The motors' fastest rate [1/s]: ``max_i (f_d + f_c alpha + d / eta^2) / jm`` at zero motor speed.

    The slope of the motor friction at zero speed (where the smoothed Coulomb term is steepest)
    and the gear damping reflected to the motor, over the motor inertia: the stiffest
    eigenvalue of the robot's equations (7.5e3 1/s at the nominal parameters).
    """
    eta, jm = np.asarray(robot.eta), np.asarray(robot.jm)
    with np.errstate(over="ignore", invalid="ignore"):  # extreme parameters give inf, refused by substeps
        slope = np.asarray(robot.f_d) + np.asarray(robot.f_c) * np.asarray(robot.alpha)
        return float(np.max((slope + np.asarray(robot.d) / eta**2) / jm))


def spring_frequency(robot: RobotParameters) -> float:
    """An upper bound of the spring modes' angular frequency [rad/s].

    ``omega^2 <= sum_i k_high_i (1 / lambda_min(M_a) + 1 / (jm_i eta_i^2))`` (each spring
    between its motor and the arm; ``M_a`` is affine in ``sin qa2``, so its smallest eigenvalue
    is smallest at ``sin qa2 = +-1``). 457 rad/s at the nominal parameters; inf or nan where
    extreme parameters overflow.
    """
    poses = [[0.0, -math.pi / 2], [0.0, math.pi / 2]]
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # inf or nan, refused by substeps
        try:
            lam = np.float64(min(_smallest_eigenvalue(m) for m in dynamics.arm_mass_matrix(poses, robot)))
        except OverflowError:  # Python's float power of a length of 1e308: the modes are unbounded too
            return math.inf  # (lam a NumPy float: 0 from round-off at lengths of 1e100 divides to inf)
        eta, jm = np.asarray(robot.eta), np.asarray(robot.jm)
        return float(np.sqrt(np.sum(np.asarray(robot.k_high) * (1.0 / lam + 1.0 / (jm * eta**2)))))


def _smallest_eigenvalue(m: np.ndarray) -> float:
    """Of a symmetric 2x2 matrix."""
    mean, half_diff = 0.5 * (m[0, 0] + m[1, 1]), 0.5 * (m[0, 0] - m[1, 1])
    return float(mean - math.hypot(half_diff, m[0, 1]))


def step_count(steps: float, why: Callable[[], str]) -> int:
    """``ceil(steps)`` (at least 1) RK4 steps per sample period, or a one-line refusal.

    ``steps`` is the exact (real) number the step rule asks for; ``why()`` says which rate forces
    it, with its value (called for the message only).

    Raises
    ------
    ParameterError
        More than :data:`MAX_SUBSTEPS` steps, or not a finite number (parameters so extreme that
        the rate overflows).
    """
    if not steps <= MAX_SUBSTEPS:  # also nan
        count = f"{steps:.3g}" if math.isfinite(steps) else "an unbounded number of"
        raise ParameterError(
            f"{why()} needs {count} RK4 steps per sample period, more than MAX_SUBSTEPS = {MAX_SUBSTEPS} "
            "(flexarm.simulation): far stiffer or faster than any real robot; check the parameters"
        )
    return max(1, math.ceil(steps))


@functools.lru_cache(maxsize=256)
def substeps(ts: float, robot: RobotParameters, *, tcp_accuracy: float = TCP_ACCURACY) -> int:
    """RK4 steps per sample period for a tcp accuracy budget [m] (docs/model.md section 8).

    The fewest steps with ``h * friction_rate <= FRICTION_STEP`` and ``h * spring_frequency
    <= SPRING_STEP``, both scaled by ``(tcp_accuracy / TCP_ACCURACY)^(1/ACCURACY_ORDER)``.
    3 at the nominal parameters and Ts = 1 ms; the kernel refines the samples where a motor's
    friction switches (:func:`flexarm._kernel.rk4_interval`). At most :data:`MAX_SUBSTEPS`.
    Cached: an integer that depends on the arguments' values only (the spring modes' bound costs
    0.07 ms of each run otherwise).

    Parameters
    ----------
    ts : float
        Sample period [s].
    robot : RobotParameters
        The integrated robot (model-complexity switches applied).
    tcp_accuracy : float
        Budget [m], :data:`~flexarm.scenarios.MIN_TCP_ACCURACY` to
        :data:`~flexarm.scenarios.TCP_ACCURACY` (the default, 1 um).

    Raises
    ------
    ParameterError
        More than :data:`MAX_SUBSTEPS` steps (names the rate that needs them, and its value).
    """
    scale = (tcp_accuracy / TCP_ACCURACY) ** (1.0 / ACCURACY_ORDER)
    friction, spring = friction_rate(robot), spring_frequency(robot)
    by_friction, by_spring = ts * (friction / FRICTION_STEP) / scale, ts * (spring / SPRING_STEP) / scale
    if math.isnan(by_friction) or (not math.isnan(by_spring) and by_friction >= by_spring):
        why = (f"the motors' friction_rate = {friction:.3g} 1/s ((f_d + f_c alpha + d / eta^2) / jm; "
               f"f_c = {_pair(robot.f_c)} N m, alpha = {_pair(robot.alpha)} s/rad, d = {_pair(robot.d)} N m s/rad, "
               f"jm = {_pair(robot.jm)} kg m^2)")
        steps = by_friction
    else:
        why = (f"the springs' spring_frequency = {spring:.3g} rad/s (k_high = {_pair(robot.k_high)} N m/rad "
               f"over the inertias, jm = {_pair(robot.jm)} kg m^2)")
        steps = by_spring
    return step_count(steps - 1e-9, lambda: f"{why} at Ts = {ts:g} s and tcp_accuracy = {tcp_accuracy:g} m")


def _pair(v: tuple[float, float]) -> str:
    return f"[{v[0]:.3g}, {v[1]:.3g}]"


@dataclass(frozen=True)
class Prepared:
    """Everything the closed loop needs, computed before it runs (useful to estimators too)."""

    scenario: Scenario
    robot: RobotParameters  # the true robot, complexity switches applied
    ffw_robot: RobotParameters  # the feed-forward's model, complexity switches applied
    sample: PathSample
    ff: FeedForward
    x0: np.ndarray
    qm_noise: np.ndarray
    acc_noise: np.ndarray
    acc_drift: np.ndarray  # the drift walk's offset (zeros without one)
    n_sub: int  # RK4 steps per sample period (substeps of the true robot and the scenario's budget)
    corrections: Corrections | None = None
    qm_ref: np.ndarray | None = None  # the motor reference the controller tracks (ff + corrections)
    tau_ffw: np.ndarray | None = None  # the feed-forward torque it adds (ff + corrections)


def _stream(seed: int, name: str) -> np.random.Generator:
    """The generator of the stream ``name`` of :data:`STREAMS`: child ``STREAMS.index(name)`` of the seed.

    ``SeedSequence(seed, spawn_key=(i,))`` is child ``i`` of ``SeedSequence(seed).spawn``, and
    ``Generator(PCG64(.))`` what ``default_rng`` makes of it: the same numbers, without the
    parent, the unused children and ``default_rng``'s dispatch (a tenth of a millisecond per run).
    Only the streams that are drawn are made.
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(STREAMS.index(name),))))


def prepare(
    sc: Scenario, corrections: Corrections | None = None, *, engine: Literal["compiled", "reference"] = "compiled"
) -> Prepared:
    """Sample the path, compute the feed-forward, the initial state and the noise streams.

    ``corrections`` (checked against the run's length) are added to the feed-forward's
    references to give the commanded ``qm_ref`` and ``tau_ffw``. ``engine`` as in
    :func:`simulate` (the path's and the feed-forward's derivatives compiled, or through the
    readable Taylor jets; equal to round-off).
    """
    robot = sc.complexity.apply(sc.robot)
    ffw_robot = sc.complexity.apply(sc.ffw_robot)
    ts = sc.ts
    try:  # first: a robot too stiff to integrate is refused before anything is computed (or compiled)
        n_sub = substeps(ts, robot, tcp_accuracy=sc.tcp_accuracy)
        ode_substeps(ts, ffw_robot)  # and so is a feed-forward's deflection ODE
    except ParameterError as exc:
        raise ParameterError(f"scenario {sc.name} on path {sc.path.name}: {exc}") from None
    sample = sc.path.sample(ffw_robot, ts, limits=sc.limits, engine=engine)
    ff = feedforward(sample, ffw_robot, ts, engine=engine)
    q0, _ = dynamics.static_equilibrium(sample.qa[0, 0], robot)
    x0 = np.concatenate((q0, np.zeros(4)))
    n = sample.t.size
    if sc.noise is not None:
        with np.errstate(over="ignore"):  # a sigma near 1e308: refused below, without NumPy's warning
            qm_noise = _stream(sc.seed, "qm_noise").standard_normal((n, 2)) * sc.noise.sigma_qm
            acc_noise = _stream(sc.seed, "acc_noise").standard_normal((n, 2)) * sc.noise.sigma_acc
        for name, drawn in (("sigma_qm", qm_noise), ("sigma_acc", acc_noise)):
            if not np.isfinite(drawn).all():
                raise ParameterError(f"scenario {sc.name} on path {sc.path.name}: MeasurementNoise.{name} = "
                                     f"{getattr(sc.noise, name):g} overflows the noise it draws")
    else:
        qm_noise = acc_noise = np.zeros((n, 2))
    qm_ref, tau_ffw = ff.qm_ref, ff.tau_ffw
    if corrections is not None:
        if not isinstance(corrections, Corrections):
            raise ParameterError(f"corrections = {shown(corrections)}: must be a flexarm.Corrections or None")
        corrections.check(n, f"scenario {sc.name} on path {sc.path.name}")
        qm_ref, tau_ffw = qm_ref + corrections.qm_ref, tau_ffw + corrections.tau_ffw
    if sc.drift_walk is not None:
        acc_drift = sc.drift_walk.offset(n, ts, _stream(sc.seed, "drift_walk"))
    else:
        acc_drift = np.zeros((n, 2))
    return Prepared(sc, robot, ffw_robot, sample, ff, x0, qm_noise, acc_noise, acc_drift, n_sub, corrections, qm_ref, tau_ffw)


def simulate(
    sc: Scenario,
    *,
    engine: Literal["compiled", "reference"] = "compiled",
    controller: object = None,
    corrections: Corrections | None = None,
) -> xr.Dataset:
    """Run a scenario and return its signals (docs/model.md section 10).

    Parameters
    ----------
    sc : Scenario
        From :func:`flexarm.scenario`.
    engine : {"compiled", "reference"}
        ``"compiled"`` (default) runs the compiled kernels (:mod:`flexarm._kernel`); ``"reference"`` the readable NumPy
        loop built from the public model functions, on a preparation through Taylor jets
        (slow: for testing and reading). The two agree to round-off; both run the built-in PID.
    controller : controller, str or None
        ``None`` (default): the built-in PID, compiled. Otherwise a controller of your own
        (an object with ``reset(ctx)`` and ``step(k, obs)``, a factory of one, or a
        ``"module:factory"`` string; :mod:`flexarm.controllers`) runs instead, on the
        compiled plant; ``"pid"`` is the built-in PID through that interface.
    corrections : Corrections, optional
        Per-sample corrections added to the motor reference and feed-forward torque
        (:mod:`flexarm.corrections`; learnt by :func:`flexarm.ilc`).

    Returns
    -------
    xarray.Dataset
        Dimensions ``t``, ``axis`` (x, z), ``joint`` ("1", "2"), ``sensor_axis`` (xs, zs); the
        signals of :data:`SIGNALS`; attributes ``scenario``, ``path``, ``seed``, ``ts``,
        ``flexarm_version`` and the full settings as JSON.

    Raises
    ------
    ScenarioError
        ``sc`` is not a Scenario.
    PathError
        The path leaves the workspace or exceeds its limits.
    SimulationError
        The run diverged (the message gives the time and the state).
    ControllerError
        The controller cannot be loaded, or failed in the loop (names it, the sample and the problem).
    ParameterError
        Bad ``engine`` or ``corrections`` (wrong type or length).
    """
    from .dataset import to_dataset

    return to_dataset(record(sc, engine=engine, controller=controller, corrections=corrections))


def record(
    sc: Scenario,
    *,
    engine: Literal["compiled", "reference"] = "compiled",
    controller: object = None,
    corrections: Corrections | None = None,
) -> Record:
    """:func:`simulate` up to its :class:`Record`: the signals as NumPy arrays, no xarray.

    What a batch's summary rows and ``flexarm run`` need (a dataset is
    made from it by :func:`flexarm.dataset.to_dataset`); arguments and errors as :func:`simulate`'s.
    """
    if not isinstance(sc, Scenario):
        raise ScenarioError(f"simulate({shown(sc)}): needs a Scenario, e.g. flexarm.scenario('sim1', 'A')")
    loops = {"compiled": _closed_loop_compiled, "reference": _closed_loop_reference}
    if engine not in loops:
        raise ParameterError(f"engine = {shown(engine)}: must be 'compiled' or 'reference'")
    if controller is not None:
        if engine != "compiled":
            raise ParameterError(f"engine = {shown(engine)} runs the built-in PID only; a controller runs on the compiled plant")
        from .stepping import run_controller

        return run_controller(sc, controller, corrections=corrections)
    prep = prepare(sc, corrections, engine=engine)
    return _signals(prep, *loops[engine](prep))


def _closed_loop_compiled(prep: Prepared) -> np.ndarray:
    sc = prep.scenario
    p = _kernel.pack_robot(prep.robot, sc.controller)
    e = _kernel.pack_effects(sc.torque_ripple, sc.resolver_ripple, sc.motor_chirp, sc.tcp_force,
                             sc.path.duration)
    out, status, k, x, _ = _kernel.closed_loop(
        p, e, prep.qm_ref, prep.tau_ffw, prep.qm_noise, prep.x0, sc.ts, prep.n_sub
    )
    if status != _kernel.OK:
        _diverged(sc, status, k, x)
    return out


def _diverged(sc: Scenario, status: int, k: int, x: np.ndarray) -> None:
    why = {
        _kernel.NON_FINITE: "the state is no longer finite",
        _kernel.DEFLECTION: f"a joint deflection exceeds {_kernel.MAX_DEFLECTION} rad",
    }[status]
    raise SimulationError(
        f"scenario {sc.name} on path {sc.path.name} diverged at t = {k * sc.ts:.4f} s: {why}; "
        f"q = [{', '.join(f'{v:.6g}' for v in x[:4])}] rad, "
        f"q' = [{', '.join(f'{v:.6g}' for v in x[4:])}] rad/s"
    )


def _closed_loop_reference(prep: Prepared) -> np.ndarray:
    """The sampled closed loop in plain NumPy, composed of the public model functions.

    Same scheme as the kernel: measure, PID, hold, then ``prep.n_sub`` RK4 steps of the
    continuous robot (ripple and chirp evaluated with the current state and time; steps split
    where the tcp force switches), the sample redone with ``_kernel.REFINE`` times as many steps
    where a motor's Coulomb friction switched (``tanh(alpha qm')`` moved by more than
    ``_kernel.FRICTION_SWITCH``).
    """
    sc = prep.scenario
    robot, ts, n_sub = prep.robot, sc.ts, prep.n_sub
    eta = np.asarray(robot.eta)
    coulomb = np.asarray(robot.f_c) != 0.0
    t_end = sc.path.duration
    n = prep.sample.t.size
    pid = Pid(sc.controller)
    out = np.zeros((_kernel.N_OUT, n, 2))

    def disturbances(x: np.ndarray, tau_m: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The torque ripple and the chirp at the state x and time t (zero when off)."""
        ripple = sc.torque_ripple.torque(eta * x[2:4], tau_m) if sc.torque_ripple is not None else np.zeros(2)
        chirp = sc.motor_chirp.torque(t, t_end) if sc.motor_chirp is not None else np.zeros(2)
        return ripple, chirp

    def applied(x: np.ndarray, tau_m: np.ndarray, t: float) -> np.ndarray:
        ripple, chirp = disturbances(x, tau_m, t)
        return tau_m + ripple + chirp

    def xdot(x: np.ndarray, tau_m: np.ndarray, t: float, t_force: float) -> np.ndarray:
        # The tcp force is taken at t_force: a step's midpoint, as in the kernel.
        force = sc.tcp_force.force(t_force) if sc.tcp_force is not None else None
        qdd = dynamics.forward_dynamics(x[:4], x[4:], applied(x, tau_m, t), robot, tcp_force=force)
        return np.concatenate((x[4:], qdd))

    def rk4(x: np.ndarray, tau_m: np.ndarray, t: float, t_stop: float, k1: np.ndarray | None) -> np.ndarray:
        h = t_stop - t
        tm = t + 0.5 * h
        k1 = xdot(x, tau_m, t, tm) if k1 is None else k1
        k2 = xdot(x + 0.5 * h * k1, tau_m, tm, tm)
        k3 = xdot(x + 0.5 * h * k2, tau_m, tm, tm)
        k4 = xdot(x + h * k3, tau_m, t_stop, tm)
        return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    switches = (sc.tcp_force.t_on, sc.tcp_force.t_off) if sc.tcp_force is not None else ()

    def steps(x: np.ndarray, tau_m: np.ndarray, t0: float, m: int, k1: np.ndarray) -> np.ndarray:
        """m steps over the sample period from t0; k1 = x' at (x, t0)."""
        h = ts / m
        for s in range(m):
            ti, t_stop = t0 + s * h, t0 + (s + 1) * h
            for switch in switches:  # split the step where the tcp force switches
                if ti < switch < t_stop:
                    x, k1 = rk4(x, tau_m, ti, switch, k1), None
                    ti = switch
            x, k1 = rk4(x, tau_m, ti, t_stop, k1), None
        return x

    def switched(x0: np.ndarray, x1: np.ndarray) -> bool:
        alpha = np.asarray(robot.alpha) * eta
        change = np.abs(np.tanh(alpha * x1[6:8]) - np.tanh(alpha * x0[6:8]))
        return bool(np.any(coulomb & (change > _kernel.FRICTION_SWITCH)))

    x = prep.x0.copy()
    for k in range(n):
        t = k * ts
        dq = x[:2] - x[2:4]
        if not np.all(np.isfinite(x)):
            _diverged(sc, _kernel.NON_FINITE, k, x)
        if np.any(np.abs(dq) > _kernel.MAX_DEFLECTION):
            _diverged(sc, _kernel.DEFLECTION, k, x)
        qm = eta * x[2:4]
        resolver = sc.resolver_ripple.error(qm) if sc.resolver_ripple is not None else np.zeros(2)
        qm_meas = qm + prep.qm_noise[k] + resolver
        tau_m = pid.update(prep.qm_ref[k], qm_meas, prep.tau_ffw[k])
        xd = xdot(x, tau_m, t, t)  # at the sample: recorded, and the first RK4 stage
        ripple, chirp = disturbances(x, tau_m, t)
        out[_kernel.QM, k], out[_kernel.QM_MEAS, k], out[_kernel.QM_RESOLVER, k] = qm, qm_meas, resolver
        out[_kernel.TAU_M, k], out[_kernel.U_M, k] = tau_m, tau_m + ripple + chirp
        out[_kernel.TAU_RIPPLE, k], out[_kernel.TAU_CHIRP, k] = ripple, chirp
        out[_kernel.QA, k], out[_kernel.QA_DOT, k], out[_kernel.QA_DDOT, k] = x[:2], x[4:6], xd[4:6]
        if k + 1 < n:
            x_next = steps(x, tau_m, t, n_sub, xd)
            if switched(x, x_next):
                x_next = steps(x, tau_m, t, n_sub * _kernel.REFINE, xd)
            x = x_next
    return out


def _signals(prep: Prepared, qa, qa_dot, qa_ddot, qm, qm_meas, tau_m, u_m, qm_resolver, tau_ripple,  # noqa: ANN001
             tau_chirp, controller: str = BUILT_IN) -> Record:
    """The run's signals from the closed loop's record: its rows QA ... TAU_CHIRP (flexarm._kernel), in order."""
    sc, robot = prep.scenario, prep.robot
    # kinematics.forward and accelerometer.specific_force, compiled (equal to the bit)
    tcp, acc, acc_true_mount = _kernel.sensor_record(qa, qa_dot, qa_ddot, _kernel.pack_robot(robot),
                                                     _kernel.pack_sensor(sc.mounting, robot.g))
    t = prep.sample.t
    off = np.zeros((t.size, 2))  # the ground truth of an effect that is off
    # the drift and its walk (the drift's row tiled: NumPy fills and adds a broadcast (2,) row slowly)
    acc_offset = np.tile(np.asarray(sc.drift, dtype=float), (t.size, 1)) + prep.acc_drift
    acc_meas = acc_true_mount + acc_offset + prep.acc_noise
    values = {
        "P_ref": prep.sample.P[0],
        "P": tcp,
        "qa_ref": prep.sample.qa[0],
        "qa": qa,
        "qa_dot": qa_dot,
        "qa_ddot": qa_ddot,
        "qm_ref": prep.ff.qm_ref,
        "qm": qm,
        "qm_meas": qm_meas,
        "tau_ffw": prep.ff.tau_ffw,
        "tau_m": tau_m,
        "u_m": u_m,
        "acc": acc,
        "acc_meas": acc_meas,
        "F_tcp": sc.tcp_force.force(t) if sc.tcp_force is not None else off,
        "qm_noise": prep.qm_noise,
        "qm_resolver": qm_resolver,
        "tau_ripple": tau_ripple,
        "tau_chirp": tau_chirp,
        "acc_mount": acc_true_mount,
        "acc_offset": acc_offset,
        "acc_noise": prep.acc_noise,
    }
    meta = SIGNALS
    if prep.corrections is not None:
        meta = {**SIGNALS, **{name: ("joint", unit, doc) for name, (_, unit, doc) in CORRECTION_SIGNALS.items()}}
        for name, (signal, _, _) in CORRECTION_SIGNALS.items():
            values[name] = np.asarray(getattr(prep.corrections, signal), dtype=float)
    attrs = {
        "title": f"flexarm simulation: scenario {sc.name}, path {sc.path.name}",
        "scenario": sc.name,
        "scenario_version": sc.version,
        "path": sc.path.name,
        "seed": sc.seed,
        "ts": sc.ts,
        "controller": controller,
        "flexarm_version": __version__,
        "platform": platform_json(),
        "settings": sc.settings_json,
    }
    return Record(t, values, meta, attrs)


#: The CPU's vector extensions that decide which math routines NumPy dispatches to (its
#: float64 sines, exponentials and powers use AVX-512 routines where ``avx512f`` is present):
#: recorded with every run (docs/formats.md, reproducibility). The compiled kernels are the
#: same machine code on every x86-64 CPU (setup.py: no -march, no -ffast-math).
CPU_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512vl")


@functools.cache
def platform_json() -> str:
    """Where a run was computed, as JSON: the Python and NumPy versions, the compiled kernels'
    sources (the first 16 hex digits of their hash), the machine, the CPU and its
    :data:`CPU_FLAGS`, and NPY_DISABLE_CPU_FEATURES where it changes NumPy's dispatch. Enough to
    tell whether two records can be equal to the bit (the same code on the same kind of
    machine) or to round-off only (docs/model.md, reproducibility)."""
    import json
    import os
    import platform

    cpu, flags = platform.processor(), set()
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:  # Linux; elsewhere the fields stay empty
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and not cpu:
                    cpu = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:
        pass
    info = {
        "python": platform.python_version(), "numpy": np.__version__, "kernels": _kernel.native().SOURCE_HASH[:16],
        "system": platform.system(), "machine": platform.machine(), "cpu": cpu,
        "cpu_flags": [flag for flag in CPU_FLAGS if flag in flags],
        **{name: os.environ[name] for name in ("NPY_DISABLE_CPU_FEATURES",) if name in os.environ},
    }
    return json.dumps(info)

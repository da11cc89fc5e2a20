"""The compiled kernels: the closed loop (PID, effects, RK4 per sample), the sensor, the preparation's hot loops and the estimators' passes.

This is the fast path of :func:`flexarm.simulate`: a thin wrapper over the C extension
``flexarm._native``, built at install time from ``csrc/`` (``plant.c``, ``loop.c``,
``sensor.c``, ``prepare.c``, ``deflection.c``, ``filter.c``; ``module.c`` the bindings). It
evaluates, in scalar form, exactly the formulas of :mod:`flexarm.dynamics`,
:mod:`flexarm.effects`, :mod:`flexarm.kinematics` and the PID of :mod:`flexarm.controllers`; the
readable reference engine (``engine="reference"``: NumPy loop of :mod:`flexarm.simulation`,
Taylor jets of :mod:`flexarm._jet`) composes those modules' functions, and the tests hold the
two against each other to round-off. This module packs the parameters, allocates the outputs
with NumPy and takes the packed layouts (rows and slots) from the compiled module, where
``csrc/flexarm.h`` is their single definition.

Plant interface (also for loops outside this module, e.g. a controller written in Python):

- :func:`observe` checks the state and measures the motor angles at sample k;
- :func:`plant_sample` records sample k under the held commanded torques and advances the robot
  over the sample period (:func:`rk4_interval`);
- :func:`closed_loop` is the built-in loop: ``observe``, the PID, ``plant_sample`` per sample;
- :func:`plant` is the plant for a controller outside the kernel (:class:`flexarm.Simulator`): an
  iterator that, resumed once per sample, runs ``plant_sample`` of sample k under the torques
  the caller wrote, then measures sample k + 1 (``observe`` and the accelerometer).

Integration between samples (:func:`rk4_interval`): ``n_sub`` classical RK4 steps (the count
comes from the accuracy rule :func:`flexarm.simulation.substeps`), split where the tcp force
switches, and redone with :data:`REFINE` times as many steps where a motor's Coulomb friction
switches within the sample (the motor speed crosses zero): there the friction changes by
``2 f_c`` within ~``2 / (alpha |qm''|)``, tens of microseconds, and an RK4 step across it leaves
an error of a few tenths of a micrometre at the tcp that no uniform step short of ~30 us removes.

Nothing compiles at run time, so nothing is cached and nothing can go stale: the module carries
the hash of the sources it was built from (``SOURCE_HASH``), and run from a source checkout the
first kernel call refuses, in one line, kernels older than ``csrc/`` (:func:`native`). The
kernels release the GIL, so threads can run simulations (and filter passes) in parallel.
"""

from __future__ import annotations

import functools
import math
from fractions import Fraction
from pathlib import Path

import numpy as np

from ._sources import source_hash
from .errors import FlexarmError
from .parameters import ControllerParameters, RobotParameters

try:
    from . import _native as _compiled
except ImportError as exc:  # a source checkout that was not built: said at the first kernel call
    _compiled, _IMPORT_ERROR = None, exc

#: The kernels' C sources when flexarm runs from a source checkout (src/flexarm/ beside csrc/).
_CSRC = Path(__file__).resolve().parents[2] / "csrc"

_native = None  # the compiled module once checked (native())


def native():  # noqa: ANN201
    """The compiled module ``flexarm._native``, checked at the first call against the sources.

    Run from a source checkout (``csrc/`` beside ``src/``), a module built from other sources is
    refused with one line: a change of any kernel file takes effect only through a rebuild.
    """
    global _native
    if _native is None:
        if _compiled is None:
            raise FlexarmError(f"the compiled kernels (flexarm._native) are not built ({_IMPORT_ERROR}): "
                               "run pip install -e .")
        if (_CSRC / "flexarm.h").is_file() and source_hash(_CSRC) != _compiled.SOURCE_HASH:
            raise FlexarmError(f"the compiled kernels are older than {_CSRC}: run pip install -e .")
        _native = _compiled
    return _native


def _layout(name: str) -> int | float:
    """A layout constant of csrc/flexarm.h (readable without the module: 0 then, for docs and imports)."""
    return getattr(_compiled, name) if _compiled is not None else 0


# -- packed robot: rows of a (N_ROBOT, 2) array, one column per joint --------------------------
# Row ARM holds the arm constants in pairs: (a, b), then row ARM+1 (c, g m2 xi2), ARM+2
# (g (m1 xi1 + m2 l1), 0); row INV_INERTIA 1 / (jm eta^2) per joint: the motor's inverse inertia, arm side.
(ETA, JM, K_LOW, K_HIGH, PSI, K3, M0, D, F_D, F_C, MU_K, BETA, ALPHA, L, KP, KI, KD, ARM, INV_INERTIA,
 N_ROBOT) = (_layout(n) for n in (
    "ETA", "JM", "K_LOW", "K_HIGH", "PSI", "K3", "M0", "D", "F_D", "F_C", "MU_K", "BETA", "ALPHA", "L", "KP", "KI",
    "KD", "ARM", "INV_INERTIA", "N_ROBOT"))

# -- packed effects: slots of a flat array (csrc/flexarm.h says what each holds) ----------------
(
    RIPPLE_ON, A_C, A_T1, A_T2, A_T3, C_RIP, T_1, T_2, T_3, PHI_C, PHI_T1, PHI_T2, PHI_T3,
    RESOLVER_ON, A_R1, A_R2, PHI_R2,
    CHIRP_ON, A_MD1, A_MD2, F0, F1, T_END,
    FORCE_ON, FX, FZ, T_ON, T_OFF,
    RIPPLE_HARMONIC, RIPPLE_BASE, N_C, N_T1, N_T2, N_T3,
    W_SIN_C, W_SIN_T1, W_SIN_T2, W_SIN_T3, W_COS_C, W_COS_T1, W_COS_T2, W_COS_T3,
    COS_PHI_R2, SIN_PHI_R2, N_EFFECTS,
) = (_layout(n) for n in (
    "RIPPLE_ON", "A_C", "A_T1", "A_T2", "A_T3", "C_RIP", "T_1", "T_2", "T_3", "PHI_C", "PHI_T1", "PHI_T2", "PHI_T3",
    "RESOLVER_ON", "A_R1", "A_R2", "PHI_R2",
    "CHIRP_ON", "A_MD1", "A_MD2", "F0", "F1", "T_END",
    "FORCE_ON", "FX", "FZ", "T_ON", "T_OFF",
    "RIPPLE_HARMONIC", "RIPPLE_BASE", "N_C", "N_T1", "N_T2", "N_T3",
    "W_SIN_C", "W_SIN_T1", "W_SIN_T2", "W_SIN_T3", "W_COS_C", "W_COS_T1", "W_COS_T2", "W_COS_T3",
    "COS_PHI_R2", "SIN_PHI_R2", "N_EFFECTS"))

# -- the recorded signals: rows of closed_loop's output, shape (N_OUT, n, 2) ------------------
# (the last three: the ground truth of the effects, as added into qm_meas and u_m)
QA, QA_DOT, QA_DDOT, QM, QM_MEAS, TAU_M, U_M, QM_RESOLVER, TAU_RIPPLE, TAU_CHIRP, N_OUT = (_layout(n) for n in (
    "QA", "QA_DOT", "QA_DDOT", "QM", "QM_MEAS", "TAU_M", "U_M", "QM_RESOLVER", "TAU_RIPPLE", "TAU_CHIRP", "N_OUT"))

# -- PID state, shape (2, 2): the error sum and the previous error per joint -------------------
E_SUM, E_PREV = _layout("E_SUM"), _layout("E_PREV")

#: Status codes of observe and closed_loop.
OK, NON_FINITE, DEFLECTION = _layout("OK"), _layout("NON_FINITE"), _layout("DEFLECTION")

#: Deflections [rad] beyond this are far outside any physical value: the run has diverged (csrc/flexarm.h).
MAX_DEFLECTION = _layout("MAX_DEFLECTION")
#: RK4 steps of a sample where a motor's friction switches, per step elsewhere (csrc/flexarm.h).
REFINE = _layout("REFINE")
#: A sample is refined when ``tanh(alpha qm')`` of a joint with Coulomb friction changes by more than this over it.
FRICTION_SWITCH = _layout("FRICTION_SWITCH")

#: The ripple's sines come from one sine and cosine of a base angle (exact multiple-angle
#: identities) when its multipliers are integer multiples, up to this, of a common base;
#: otherwise from one sine per term (csrc/plant.c: the harmonics up to 15 from 1, 2, 4, 8).
_MAX_HARMONIC = 15

#: Slots of the packed accelerometer (:func:`pack_sensor`): its true mounting and gravity.
S_RX, S_RZ, S_DPHI, S_G, N_SENSOR = (_layout(n) for n in ("S_RX", "S_RZ", "S_DPHI", "S_G", "N_SENSOR"))

#: Columns of the per-sample measurement inputs ``noise`` (n, 6) of :func:`plant`: the
#: motor-angle noise (2, rad), the accelerometer offset (2, m/s^2) and its noise (2, m/s^2).
QM_NOISE, ACC_OFFSET, ACC_NOISE = _layout("QM_NOISE"), _layout("ACC_OFFSET"), _layout("ACC_NOISE")
#: Columns of the measurement record ``meas`` (n, 4): qm_meas (2, rad), acc_meas (2, m/s^2).
MEAS_QM, MEAS_ACC = _layout("MEAS_QM"), _layout("MEAS_ACC")

def pack_robot(robot: RobotParameters, gains: ControllerParameters | None = None) -> np.ndarray:
    """The robot and controller parameters in the kernel's layout (gains zero if None)."""
    native()  # the layout is the compiled module's
    # one array from the rows, the derived rows in Python floats with the operations
    # dynamics._spring_constants does in NumPy (the same bits): 12 us against 29 us filling an
    # array row by row (three packs per run)
    rows: list[tuple[float, float]] = [(0.0, 0.0)] * N_ROBOT
    for row, name in (
        (ETA, "eta"), (JM, "jm"), (K_LOW, "k_low"), (K_HIGH, "k_high"), (PSI, "psi"), (D, "d"),
        (F_D, "f_d"), (F_C, "f_c"), (MU_K, "mu_k"), (BETA, "beta"), (ALPHA, "alpha"), (L, "l"),
    ):
        rows[row] = getattr(robot, name)
    if gains is not None:
        rows[KP], rows[KI], rows[KD] = gains.Kp, gains.Ki, gains.Kd
    k3, m0, inv_inertia = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
    for i in range(2):
        k_low, k_high, psi = float(robot.k_low[i]), float(robot.k_high[i]), float(robot.psi[i])
        k3[i] = (k_high - k_low) / (3.0 * (psi * psi))
        m0[i] = k_low * psi + k3[i] * psi**3
        eta = float(robot.eta[i])
        inv_inertia[i] = 1.0 / (float(robot.jm[i]) * (eta * eta))
    rows[K3], rows[M0], rows[INV_INERTIA] = tuple(k3), tuple(m0), tuple(inv_inertia)
    (m1, m2), (xi1, xi2), (j1, j2), l1, g = robot.m, robot.xi, robot.j, robot.l[0], robot.g
    rows[ARM] = (j1 + m1 * xi1**2 + j2 + m2 * (l1**2 + xi2**2), m2 * l1 * xi2)
    rows[ARM + 1] = (j2 + m2 * xi2**2, g * m2 * xi2)
    rows[ARM + 2] = (g * (m1 * xi1 + m2 * l1), 0.0)
    return np.array(rows, dtype=float)


@functools.lru_cache(maxsize=64)
def _harmonics(multipliers: tuple[float, ...]) -> tuple[float, tuple[int, ...]] | None:
    """``(b, n)`` with ``multipliers == n * b`` exactly, ``n`` integers, or None.

    ``b`` is the largest such base (the multipliers' rational gcd; floats are binary fractions,
    so the products are exact); None when a harmonic would exceed :data:`_MAX_HARMONIC`.
    Cached (a function of the values; its fractions cost more than the rest of a run's packing).
    """
    fractions = [Fraction(m) for m in multipliers]
    nonzero = [f for f in fractions if f != 0]
    if not nonzero:
        return 1.0, (0,) * len(fractions)
    den = math.lcm(*(f.denominator for f in nonzero))
    base = Fraction(math.gcd(*(int(f * den) for f in nonzero)), den)
    n = tuple(int(f / base) for f in fractions)
    if max(abs(v) for v in n) > _MAX_HARMONIC:
        return None
    return float(base), n


def pack_effects(ripple, resolver, chirp, force, t_end: float) -> np.ndarray:  # noqa: ANN001
    """The effects (each an object of :mod:`flexarm.effects` or None) in the kernel's layout."""
    native()
    e = np.zeros(N_EFFECTS)
    if ripple is not None:
        e[RIPPLE_ON] = 1.0
        e[A_C : A_T3 + 1] = amplitudes = (ripple.A_c, *ripple.A_t)
        e[C_RIP : T_3 + 1] = multipliers = (ripple.C, *ripple.T)
        e[PHI_C : PHI_T3 + 1] = phases = (ripple.phi_c, *ripple.phi_t)
        # a term without amplitude does not constrain the base
        harmonics = _harmonics(tuple(m if a != 0.0 else 0.0 for a, m in zip(amplitudes, multipliers)))
        if harmonics is not None:
            base, n = harmonics
            e[RIPPLE_HARMONIC], e[RIPPLE_BASE] = 1.0, base
            e[N_C : N_T3 + 1] = n
            e[W_SIN_C : W_SIN_T3 + 1] = np.multiply(amplitudes, np.cos(phases))
            e[W_COS_C : W_COS_T3 + 1] = np.multiply(amplitudes, np.sin(phases))
    if resolver is not None:
        e[RESOLVER_ON], e[A_R1], e[A_R2], e[PHI_R2] = 1.0, resolver.A_r1, resolver.A_r2, resolver.phi_r2
        e[COS_PHI_R2], e[SIN_PHI_R2] = math.cos(resolver.phi_r2), math.sin(resolver.phi_r2)
    if chirp is not None:
        e[CHIRP_ON], e[A_MD1], e[A_MD2], e[F0], e[F1] = 1.0, *chirp.A_md, chirp.f0, chirp.f1
        e[T_END] = t_end
    if force is not None:
        e[FORCE_ON] = 1.0
        e[FX], e[FZ] = force.A_F * math.cos(force.angle_F), force.A_F * math.sin(force.angle_F)
        e[T_ON], e[T_OFF] = force.t_on, force.t_off
    return e




def pack_sensor(mounting, g: float) -> np.ndarray:  # noqa: ANN001
    """The accelerometer's true mounting (an :class:`~flexarm.accelerometer.Mounting` or None) and gravity [m/s^2]."""
    native()
    s = np.zeros(N_SENSOR)
    if mounting is not None:
        s[S_RX], s[S_RZ], s[S_DPHI] = mounting.r[0], mounting.r[1], mounting.dphi
    s[S_G] = g
    return s




def _in(a: np.ndarray) -> np.ndarray:
    """An input array as the kernels read it: C-contiguous float64 (no copy when it is)."""
    return np.ascontiguousarray(a, dtype=float)


# -- the plant ---------------------------------------------------------------------------------------


def rhs(x: np.ndarray, tau_m: np.ndarray, t: float, force: bool, p: np.ndarray, e: np.ndarray,
        out: np.ndarray) -> None:
    """x' for the state x = (q, q') under held commanded torques tau_m at time t, into ``out`` (8,).

    ``force`` says whether the tcp force acts; the integrator decides it once per step, from
    the step's midpoint, and splits steps at the switching times, so that no RK4 stage sees a
    force that is switched within its step.
    """
    native().rhs(_in(x), _in(tau_m), t, force, p, e, out)


def rk4_interval(x: np.ndarray, tau_m: np.ndarray, t0: float, ts: float, n_sub: int,
                 p: np.ndarray, e: np.ndarray) -> bool:
    """Advance x (8,) in place from t0 over one sample period ts under the held torques tau_m.

    ``n_sub`` RK4 steps (split at tcp-force switches), redone with ``REFINE * n_sub`` steps if a
    motor's friction switched (``tanh(alpha qm')`` changed by more than :data:`FRICTION_SWITCH`);
    returns whether it was.
    """
    return native().rk4_interval(x, _in(tau_m), t0, ts, n_sub, p, e)


def observe(x: np.ndarray, k: int, qm_noise: np.ndarray, p: np.ndarray, e: np.ndarray,
            out: np.ndarray) -> int:
    """Check the state at sample k and record its motor angles ``out[QM, k]``, ``out[QM_MEAS, k]``.

    Also records the resolver ripple in the measurement, ``out[QM_RESOLVER, k]`` (0 when off).

    Returns OK, or NON_FINITE / DEFLECTION (then nothing is recorded): the run has diverged.
    """
    return native().observe(_in(x), k, _in(qm_noise), p, e, out)


def plant_sample(x: np.ndarray, tau_m: np.ndarray, k: int, ts: float, n_sub: int, p: np.ndarray,
                 e: np.ndarray, out: np.ndarray) -> bool:
    """Record sample k under the commanded torques tau_m, then advance x (in place) to sample k + 1.

    Records ``out[TAU_M, k]``, ``out[U_M, k]`` (and the torque ripple and chirp in it,
    ``out[TAU_RIPPLE, k]``, ``out[TAU_CHIRP, k]``), ``out[QA, k]``, ``out[QA_DOT, k]`` and
    ``out[QA_DDOT, k]``; the last sample (``k = out.shape[1] - 1``) is recorded, not advanced.
    Returns whether the interval was refined (:func:`rk4_interval`). The built-in loop
    (:func:`closed_loop`) runs the same code.
    """
    return native().plant_sample(x, _in(tau_m), k, ts, n_sub, p, e, out)


def closed_loop(p: np.ndarray, e: np.ndarray, qm_ref: np.ndarray, tau_ffw: np.ndarray,
                qm_noise: np.ndarray, x0: np.ndarray, ts: float, n_sub: int):  # noqa: ANN201
    """Run the sampled closed loop over all samples: :func:`observe`, the PID, :func:`plant_sample`.

    The PID of joint i at sample k for the error ``err = qm_ref - qm_meas`` (controllers.Pid):
    ``tau_ffw + Kp err + Ki ts sum(err) + Kd (err - err_prev) / ts``, ``err_prev = err`` at k = 0.

    Returns
    -------
    out : ndarray, shape (N_OUT, n, 2)
        qa, qa_dot, qa_ddot, qm, qm_meas, tau_m, u_m at every sample (rows QA ... U_M), and the
        effects' ground truth: the resolver ripple in qm_meas, the torque ripple and chirp in
        u_m (rows QM_RESOLVER, TAU_RIPPLE, TAU_CHIRP; 0 when off).
    status : int
        OK, NON_FINITE or DEFLECTION.
    k_fail : int
        The sample at which the run stopped (n if it completed).
    x : ndarray, shape (8,)
        The state at k_fail.
    refined : int
        How many sample periods were refined (:func:`rk4_interval`).
    """
    qm_ref = _in(qm_ref)
    out = np.zeros((N_OUT, qm_ref.shape[0], 2))
    x = np.empty(8)
    status, k_fail, refined = native().closed_loop(p, e, qm_ref, _in(tau_ffw), _in(qm_noise), _in(x0), ts, n_sub,
                                                   out, x)
    return out, status, k_fail, x, refined


def plant(x: np.ndarray, tau_m: np.ndarray, ts: float, n_sub: int, p: np.ndarray, e: np.ndarray, s: np.ndarray,
          noise: np.ndarray, out: np.ndarray, meas: np.ndarray):  # noqa: ANN201
    """The plant sample by sample for a controller outside the kernel: an iterator of statuses.

    The first ``next()`` measures sample 0; each further one holds the torques the caller has
    written into ``tau_m`` over the next sample k (:func:`plant_sample`) and measures sample
    k + 1 (:func:`observe`, and the accelerometer from the state's arm acceleration, which does
    not depend on the torques), one compiled call per sample. The iterator holds the arrays and
    the state between samples.

    Parameters
    ----------
    x : ndarray, shape (8,)
        The initial state (q [rad], q' [rad/s]); holds the current sample's state after every ``next()``.
    tau_m : ndarray, shape (2,)
        The commanded motor torques [N m] for the coming sample, written by the caller.
    p, e, s : ndarray
        :func:`pack_robot`, :func:`pack_effects`, :func:`pack_sensor`.
    noise : ndarray, shape (n, 6)
        Per sample: motor-angle noise [rad], accelerometer offset and noise [m/s^2] (columns
        QM_NOISE, ACC_OFFSET, ACC_NOISE).
    out : ndarray, shape (N_OUT, n, 2)
        The record, as :func:`closed_loop`'s.
    meas : ndarray, shape (n, 4)
        What a controller may see: qm_meas [rad] and acc_meas [m/s^2] (columns MEAS_QM,
        MEAS_ACC); row k is written when sample k is measured.

    Yields
    ------
    int
        OK, or NON_FINITE / DEFLECTION when the sample just measured has diverged (the run
        then ends); after the last sample's torques, OK.
    """
    return native().plant(x, tau_m, ts, n_sub, p, e, s, _in(noise), out, meas)


# -- the sensor ------------------------------------------------------------------------------------


def sensor_record(qa: np.ndarray, qa_dot: np.ndarray, qa_ddot: np.ndarray, p: np.ndarray, s: np.ndarray):  # noqa: ANN201
    """The tcp position and the accelerometer's specific force along a record, at the nominal and the true mounting.

    kinematics.forward and accelerometer.specific_force (nominal, and at the mounting ``s``),
    their operations in their order, with one sine and cosine of ``qa1`` and ``qa1 + qa2`` per sample.

    Parameters
    ----------
    qa, qa_dot, qa_ddot : ndarray, shape (n, 2)
        Arm angles [rad], rates [rad/s] and accelerations [rad/s^2].
    p : ndarray
        The packed robot (:func:`pack_robot`).
    s : ndarray, shape (N_SENSOR,)
        The true mounting and gravity (:func:`pack_sensor`).

    Returns
    -------
    P : ndarray, shape (n, 2)
        Tcp position in {b} [m].
    acc, acc_mount : ndarray, shape (n, 2)
        Specific force at the nominal sensor point in the nominal {s}, and at the true mounting
        in its true frame [m/s^2]; ``acc_mount`` is ``acc`` when ``s`` is the nominal mounting.
    """
    qa = _in(qa)
    n = qa.shape[0]
    tcp, acc = np.empty((n, 2)), np.empty((n, 2))
    mounted = s[S_RX] != 0.0 or s[S_RZ] != 0.0 or s[S_DPHI] != 0.0
    acc_mount = np.empty((n, 2)) if mounted else acc
    native().sensor_record(qa, _in(qa_dot), _in(qa_ddot), p, s, tcp, acc, acc_mount)
    return tcp, acc, acc_mount


# -- the preparation -------------------------------------------------------------------------------


def deflection_ode(tau: np.ndarray, tau_dot: np.ndarray, p: np.ndarray, ts: float, n_sub: int) -> np.ndarray:
    """Integrate the feed-forward's deflection ODE ``d dq' = -tau_arm - tau_s(dq)`` per damped joint.

    It starts from the static deflection, ``tau_s(dq) = -tau_arm`` at the first sample.
    ``tau_arm`` between samples is the cubic Hermite interpolant of its values and rates at the
    samples (exact to O(h^4)); each sample period takes ``n_sub`` RK4 steps. At the samples,
    ``dq'`` from the ODE and ``dq'' = -(tau_arm' + tau_s'(dq) dq') / d`` from differentiating it
    (the slope ``tau_s'`` as dynamics.spring_stiffness).

    Returns
    -------
    ndarray, shape (3, n, 2)
        ``dq``, ``dq'`` and ``dq''`` [rad/s^k]; zero in the column of an undamped joint.
    """
    tau = _in(tau)
    out = np.zeros((3, tau.shape[0], 2))
    native().deflection_ode(tau, _in(tau_dot), p, ts, n_sub, out)
    return out


def inverse_kinematics_taylor(P: np.ndarray, l1: float, l2: float, sign: float,
                              min_manipulability: float):  # noqa: ANN201
    """Taylor coefficients of the arm angles from those of the tcp path (kinematics.forward inverted).

    Order 0 is kinematics.inverse, its operations in its order, after a check that the point
    lies in the reachable annulus (paths._in_annulus: squared distances). The sines and cosines
    of ``q1`` and ``q12 = q1 + q2`` follow from the same triangle without a call:
    ``q2 = atan2(s2, c2)``, ``q1 = pi/2 - atan2(sg, cg) - atan2(z, x)``, so
    ``sin q1 = (cg x - sg z) / r``, ``cos q1 = (sg x + cg z) / r`` and ``q12``'s by the angle
    sum (equal to round-off to the sines of the angles). Then order by order: the k-th
    coefficient of ``P = (l1 sin q1 + l2 cos q12, l1 cos q1 - l2 sin q12)`` is ``J qa_k`` plus
    terms of the lower orders (the sine and cosine recurrences of
    :meth:`flexarm._jet.Jet.sin_cos`), solved for ``qa_k`` with ``det J = -l1 l2 cos q2``.

    Parameters
    ----------
    P : ndarray, shape (n, 2, K + 1)
        Normalised Taylor coefficients ``P^(k) / k!`` of the tcp position [m/s^k].
    sign : float
        1.0 for elbow-up, -1.0 for elbow-down.
    min_manipulability : float
        Smallest ``|det J| / (l1 l2) = |cos q2|`` accepted.

    Returns
    -------
    qa : ndarray, shape (n, 2, K + 1)
        ``qa^(k) / k!`` [rad/s^k] (filled only before a point refused).
    unreachable, singular : int
        The first point outside the annulus (or not finite), the first below
        ``min_manipulability``; -1 for none. The pass stops at the first of either.
    wraps : bool
        Whether an angle steps by pi or more between samples, where atan2 wraps (the caller
        unwraps ``qa[..., 0]``); else each angle after the first has had 0.0 added, as
        np.unwrap does.
    """
    P = _in(P)
    qa = np.empty(P.shape)
    unreachable, singular, wraps = native().inverse_kinematics_taylor(P, l1, l2, sign, min_manipulability, qa)
    return qa, unreachable, singular, wraps


def motor_reference(qa: np.ndarray, dq: np.ndarray, tau_arm: np.ndarray, p: np.ndarray):  # noqa: ANN201
    """Steps 3 and 4 of the feed-forward (flexarm.feedforward): motor reference and torque.

    ``qm_ref = eta (qa - dq)``, ``qm_ref' = eta (qa' - dq')`` and
    ``tau_ffw = jm eta (qa'' - dq'') + tau_arm / eta + f_m(qm_ref') / eta``, per sample and joint,
    with NumPy's operations in NumPy's order (the same bits as the readable engine's arrays).

    Parameters
    ----------
    qa : ndarray, shape (K + 1, n, 2), K >= 2
        The arm-angle reference and its derivatives [rad/s^k].
    dq : ndarray, shape (3, n, 2)
        The deflection and its first two derivatives [rad/s^k].
    tau_arm : ndarray, shape (n, 2)
        Arm torque [N m], arm side.

    Returns
    -------
    qm_ref, qm_ref_dot, tau_ffw : ndarray, shape (n, 2)
        [rad], [rad/s], [N m] motor side.
    """
    tau_arm = _in(tau_arm)
    n = tau_arm.shape[0]
    qm_ref, qm_ref_dot, tau_ffw = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    native().motor_reference(_in(qa), _in(dq), tau_arm, p, qm_ref, qm_ref_dot, tau_ffw)
    return qm_ref, qm_ref_dot, tau_ffw


def arm_torque_derivatives(qa: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The rigid-arm torque along a reference and its first two time derivatives (dynamics.arm_torque).

    ``tau_arm = M_a(qa) qa'' + C_a(qa, qa') + G_a(qa)`` on second-order Taylor polynomials of
    ``qa``, ``qa'`` and ``qa''``, as the reference engine does through :class:`flexarm._jet.Jet`.

    Parameters
    ----------
    qa : ndarray, shape (>= 5, n, 2)
        The arm angles' time derivatives 0..4 [rad/s^k].
    p : ndarray
        The packed robot (:func:`pack_robot`).

    Returns
    -------
    ndarray, shape (3, n, 2)
        ``tau_arm`` and its first two derivatives [N m/s^k], arm side.
    """
    qa = _in(qa)
    out = np.empty((3, qa.shape[1], 2))
    native().arm_torque_derivatives(qa, p, out)
    return out


def time_law(tau: np.ndarray, law: np.ndarray, duration_powers: np.ndarray, out: np.ndarray) -> None:
    """The time law's derivatives ``d^k s / dt^k``, k = 0..4, at the normalised times ``tau`` (n,) into ``out`` (5, n).

    ``tau`` clipped to [0, 1]; Horner in ``tau``, the five derivatives side by side; ``law`` (5,
    degree + 1) the k-th derivative's coefficients in row k (increasing powers),
    ``duration_powers`` ``duration ** k`` (flexarm.paths).
    """
    native().time_law(_in(tau), _in(law), _in(duration_powers), out)


def line_coefficients(t: np.ndarray, t0: float, duration: float, a: np.ndarray, b: np.ndarray, law: np.ndarray,
                      duration_powers: np.ndarray, inv_factorial: np.ndarray, out: np.ndarray) -> None:
    """A straight segment's Taylor coefficients (paths._Line.jet, the same operations in the same order) into ``out``.

    ``t`` (n,) are the sample times [s] of the segment that starts at ``t0`` [s]; ``a``, ``b``
    its end points [m]; ``law``, ``duration_powers`` as :func:`time_law`, ``inv_factorial``
    ``1 / k!`` for ``k = 0..4``. ``out`` (n, 2, 5) receives the normalised Taylor coefficients
    of the tcp position [m/s^k].
    """
    native().line_coefficients(_in(t), t0, duration, _in(a), _in(b), _in(law), _in(duration_powers),
                               _in(inv_factorial), out)


def jet_derivatives(c: np.ndarray, factorials: np.ndarray) -> np.ndarray:
    """``out[k, e] = c[e, k] * k!``: derivatives (K + 1, m) from Taylor coefficients ``c`` (m, K + 1)."""
    c = _in(c)
    out = np.empty((c.shape[1], c.shape[0]))
    native().jet_derivatives(c, _in(factorials), out)
    return out


def jet_sin_cos(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Taylor coefficients of ``sin u`` and ``cos u`` from those of ``u`` (m, K + 1), per row.

    ``s_0 = sin u_0``, ``c_0 = cos u_0`` and, for ``k >= 1``,
    ``s_k = (1/k) sum_{j=1..k} j u_j c_{k-j}``, ``c_k = -(1/k) sum_{j=1..k} j u_j s_{k-j}``
    (from ``s' = u' c``, ``c' = -u' s``); the sums in increasing ``j``.
    """
    u = _in(u)
    s, c = np.empty(u.shape), np.empty(u.shape)
    native().jet_sin_cos(u, s, c)
    return s, c


# == The estimators' compiled passes ================================================================
#
# The extended Kalman filter and the Rauch-Tung-Striebel smoother of flexarm.estimators (kalman.py
# and learners.py drive them), csrc/filter.c; the filter integrates with the plant's rk4_interval.

# -- packed filter settings: slots of a flat array ---------------------------------------------
(EKF_R_QM, EKF_R_ACC, EKF_Q_TORQUE, EKF_Q_TORQUE_REL, EKF_Q_ARM, EKF_G, EKF_JM_ETA1, EKF_JM_ETA2, EKF_Q_OFFSET,
 EKF_Q_DISTURBANCE, N_EKF) = (_layout(n) for n in (
    "EKF_R_QM", "EKF_R_ACC", "EKF_Q_TORQUE", "EKF_Q_TORQUE_REL", "EKF_Q_ARM", "EKF_G", "EKF_JM_ETA1", "EKF_JM_ETA2",
    "EKF_Q_OFFSET", "EKF_Q_DISTURBANCE", "N_EKF"))

# Finite-difference steps of the dynamics' Jacobian: angles [rad], rates [rad/s], motor torque
# [N m]. Forward differences: the truncation error h f''/2 is ~1e-5 relative for the spring
# (k3 dq at 1 mrad) and <1 % for the friction's tanh(alpha eta w) (argument change ~0.01);
# round-off ~1e-9 relative. The sensor's kinematic part is differentiated with the same steps.
FD_ANGLE, FD_RATE, FD_TORQUE = _layout("FD_ANGLE"), _layout("FD_RATE"), _layout("FD_TORQUE")
#: RK4 steps of the transition matrix of the linearised dynamics over one sample (a power of 2:
#: repeated squaring), whatever the integrator's sub-steps: with 8 steps of 1 ms the stiffest
#: eigenvalue (the motor friction's slope at rest, ~7.5e3 1/s nominal, 1.1e4 with 50 % more
#: friction) is resolved with ``h lambda <= 1.4``, where RK4's amplification is within 3 % of
#: ``exp(h lambda)``; with the integrator's 3 steps it would be 0.75 against 0.07 (or unstable).
EKF_PHI_STEPS = _layout("EKF_PHI_STEPS")
#: Steps of the sensor's Jacobian in the arm accelerations [rad/s^2] and the mounting position
#: [m]: the reading is linear in both, so any step is exact up to round-off.
FD_ACCEL, FD_MOUNT = _layout("FD_ACCEL"), _layout("FD_MOUNT")


def filter_pass(p: np.ndarray, e: np.ndarray, settings: np.ndarray, qm_meas: np.ndarray,
                acc_meas: np.ndarray, tau_m: np.ndarray, x0: np.ndarray, p0: np.ndarray, ts: float,
                n_sub: int, idm: int, ib: int, im: int, ir: int, store: bool,
                jw: np.ndarray):  # noqa: ANN201
    """Extended Kalman filter over all samples.

    State: the robot ``x[0:8] = (q, q')``; the motor-torque disturbance ``x[idm:idm+2]`` (a
    random walk, part of the dynamic block ``x[0:nd]``); then constant or random-walk states
    that only enter the measurements: the accelerometer offset ``x[ib:ib+2]`` (random walk),
    its mounting ``x[im:im+3] = (dphi, rx, rz)`` and the resolver harmonics ``x[ir:ir+8]``
    (four per joint: sin, cos of qm and of 2 qm). An index -1 leaves the block out.

    Per sample k: the measurement update of the prior at t_k (sequential scalar updates, R
    diagonal, linearised at the prior), then the prediction to t_{k+1}: the dynamic block by
    the simulator's integrator (:func:`rk4_interval`, ``n_sub`` sub-steps), its covariance by
    ``Phi``, the transition matrix of :data:`EKF_PHI_STEPS` RK4 steps of the linearised
    dynamics ``A`` (forward differences, at the prior: the same Jacobian gives the
    measurement's), ``Q = (Phi Qc Phi^T + Qc) ts / 2``; the other blocks constant.

    With ``jw`` of shape (n, 4, p), p > 0 (the sensitivities of the whitened innovations to p
    parameters, as a fit's Jacobian), the pass also returns the covariance of the score
    ``sum_k,m jw[k, m] white[k, m]`` that the measurement noise alone gives it (the noise the
    filter assumes, ``R``, drawn afresh; no process noise), to first order about this pass:
    the filter's error ``e`` (a change of the measurements moves the state estimate) and the
    score ``s`` are a linear system driven by the noise, whose joint covariance ``C`` is
    propagated with the filter's own gains and transitions (from ``C = 0``): at each scalar
    update ``m`` with row ``h``, gain ``g = P h / S`` and ``u = (g, jw[k, m] / sqrt(S))``,
    ``C <- C - u a^T - a u^T + (h^T a_e + r_m) u u^T`` with ``a = C (h, 0)``; at each
    prediction ``e <- Phi e`` on the dynamic block.

    Returns
    -------
    xs, xps : ndarray, shape (n, nx)
        Posterior and prior states.
    Ps, Pps : ndarray, shape (n, nx, nx), or (1, nx, nx) unless ``store``
        Posterior and prior covariances.
    Phis : ndarray, shape (n, nd, nd), or (1, nd, nd) unless ``store``
        Transition matrices of the dynamic block from sample k to k+1.
    white : ndarray, shape (n, 4)
        Innovations divided by their standard deviation (sequential: each given the previous).
    logdet : float
        Sum of the logarithms of the innovation variances.
    k_fail : int
        The sample at which the filter failed (non-finite state, a non-positive variance), or n.
    score_cov : ndarray, shape (p, p)
        The score's covariance under the measurement noise (zeros where p = 0 or it failed).
    """
    qm_meas, x0 = _in(qm_meas), _in(x0)
    n, nx, nd = qm_meas.shape[0], x0.shape[0], 10 if idm >= 0 else 8
    ns = n if store else 1
    jw = _in(jw)
    npar = jw.shape[2] if jw.ndim == 3 else 0
    xs, xps, white = np.zeros((n, nx)), np.zeros((n, nx)), np.zeros((n, 4))
    Ps, Pps, Phis = np.zeros((ns, nx, nx)), np.zeros((ns, nx, nx)), np.zeros((ns, nd, nd))
    score_cov = np.zeros((npar, npar))
    logdet, k_fail = native().filter_pass(p, e, _in(settings), qm_meas, _in(acc_meas), _in(tau_m), x0, _in(p0), ts,
                                          n_sub, idm, ib, im, ir, store, jw, xs, xps, Ps, Pps, Phis, white, score_cov)
    return xs, xps, Ps, Pps, Phis, white, logdet, k_fail, score_cov


def rts_pass(xs: np.ndarray, xps: np.ndarray, Ps: np.ndarray, Pps: np.ndarray,
             Phis: np.ndarray):  # noqa: ANN201
    """Rauch-Tung-Striebel backward pass over the stored output of :func:`filter_pass`.

    ``C_k = P_k Phi_k^T P_{k+1|k}^-1``, ``x_k^s = x_k + C_k (x_{k+1}^s - x_{k+1|k})``,
    ``P_k^s = P_k + C_k (P_{k+1}^s - P_{k+1|k}) C_k^T``, with ``Phi_k`` the identity outside the
    dynamic block; ``P_{k+1|k}`` is scaled to unit diagonal before its Cholesky factorisation
    (the states' variances span many decades).

    Returns
    -------
    xm : ndarray, shape (n, nx)
    Pm : ndarray, shape (n, nx, nx)
    k_fail : int
        The sample at which a prior covariance was not positive definite, or n.
    """
    xs, Ps = _in(xs), _in(Ps)
    xm, Pm = xs.copy(), Ps.copy()
    k_fail = native().rts_pass(xs, _in(xps), Ps, _in(Pps), _in(Phis), xm, Pm)
    return xm, Pm, k_fail

"""The compiled kernels (numba): the closed loop (PID, effects, RK4 per sample) and the preparation's hot loops.

This is the fast path of :func:`flexarm.simulate`. It evaluates, in scalar form, exactly the
formulas of :mod:`flexarm.dynamics`, :mod:`flexarm.effects`, :mod:`flexarm.kinematics` and the
PID of :mod:`flexarm.controllers`; the readable reference engine (``engine="reference"``:
NumPy loop of :mod:`flexarm.simulation`, Taylor jets of :mod:`flexarm._jet`) composes those
modules' functions, and the tests hold the two against each other to round-off.

Plant interface (also for loops outside this module, e.g. a controller written in Python):

- :func:`observe` checks the state and measures the motor angles at sample k;
- :func:`plant_sample` records sample k under the held commanded torques and advances the robot
  over the sample period (:func:`rk4_interval`);
- :func:`closed_loop` is the built-in loop: ``observe``, :func:`pid`, ``plant_sample`` per sample;
- :func:`plant` is the plant for a controller outside the kernel (:class:`flexarm.Simulator`): a
  generator that, resumed once per sample, runs ``plant_sample`` of sample k under the torques
  the caller wrote, then measures sample k + 1 (``observe`` and the accelerometer).

Integration between samples (:func:`rk4_interval`): ``n_sub`` classical RK4 steps (the count
comes from the accuracy rule :func:`flexarm.simulation.substeps`), split where the tcp force
switches, and redone with :data:`REFINE` times as many steps where a motor's Coulomb friction
switches within the sample (the motor speed crosses zero): there the friction changes by
``2 f_c`` within ~``2 / (alpha |qm''|)``, tens of microseconds, and an RK4 step across it leaves
an error of a few tenths of a micrometre at the tcp that no uniform step short of ~30 us removes.

Parameters reach the kernels packed in float arrays (:func:`pack_robot`, :func:`pack_effects`);
the row and slot names below are the single definition of that layout. Functions compile on
first call and are cached on disk (``cache=True``), so importing flexarm compiles nothing; the
entry points release the GIL (``nogil=True``), so threads can run simulations in parallel.
"""

from __future__ import annotations

import functools
import math
import sys
import threading
from fractions import Fraction

import numpy as np
from numba import njit
from numba.core import event
from numba.np.unsafe.ndarray import to_fixed_tuple

from . import _compiled
from .parameters import ControllerParameters, RobotParameters

#: Said once per process on stderr when flexarm's compiled functions really compile (first use,
#: or after a change of their source); loading them from numba's disk cache says nothing.
COMPILING_MESSAGE = "flexarm: compiling the simulation kernels (first use, about a minute; cached for later runs)"


class _CompileNotice(event.Listener):
    """Listens to numba's "numba:compile" event, which it broadcasts on a cache miss only."""

    def __init__(self) -> None:
        self._said = False
        self._lock = threading.Lock()

    def on_start(self, ev: event.Event) -> None:
        dispatcher = ev.data["dispatcher"]
        # (a function made by exec() without __name__ in its globals has __module__ None)
        if (getattr(dispatcher.py_func, "__module__", None) or "").partition(".")[0] != "flexarm":
            return
        with self._lock:
            if self._said:
                return
            self._said = True
        message = COMPILING_MESSAGE
        if _compiled.NO_DISK_CACHE:
            message = message.partition(" (")[0] + f" ({_compiled.NO_DISK_CACHE_HINT})"
        print(message, file=sys.stderr, flush=True)

    def on_end(self, ev: event.Event) -> None:
        pass


event.register("numba:compile", _CompileNotice())

# -- packed robot: rows of a (N_ROBOT, 2) array, one column per joint --------------------------
(ETA, JM, K_LOW, K_HIGH, PSI, K3, M0, D, F_D, F_C, MU_K, BETA, ALPHA, L, KP, KI, KD, ARM) = range(18)
N_ROBOT = 18
# Row ARM holds the arm constants in pairs: (a, b), then row ARM+1 (c, g m2 xi2), ARM+2 (g (m1 xi1 + m2 l1), 0).
N_ROBOT += 2
#: Row of 1 / (jm eta^2) per joint: the motor's inverse inertia, arm side.
INV_INERTIA = N_ROBOT
N_ROBOT += 1

# -- packed effects: slots of a flat array -----------------------------------------------------
(
    # the ripple's four terms (load-dependent, then the three harmonics) in consecutive slots
    RIPPLE_ON, A_C, A_T1, A_T2, A_T3, C_RIP, T_1, T_2, T_3, PHI_C, PHI_T1, PHI_T2, PHI_T3,
    RESOLVER_ON, A_R1, A_R2, PHI_R2,
    CHIRP_ON, A_MD1, A_MD2, F0, F1, T_END,
    FORCE_ON, FX, FZ, T_ON, T_OFF,
    # the ripple as harmonics of one base angle: sin(n b qm + phi) from sin/cos(b qm)
    RIPPLE_HARMONIC, RIPPLE_BASE, N_C, N_T1, N_T2, N_T3,
    # A sin(n th + phi) = (A cos phi) sin(n th) + (A sin phi) cos(n th): the weights per term
    W_SIN_C, W_SIN_T1, W_SIN_T2, W_SIN_T3, W_COS_C, W_COS_T1, W_COS_T2, W_COS_T3,
    COS_PHI_R2, SIN_PHI_R2,
) = range(44)
N_EFFECTS = 44

# -- the recorded signals: rows of closed_loop's output, shape (N_OUT, n, 2) ------------------
# (the last three: the ground truth of the effects, as added into qm_meas and u_m)
QA, QA_DOT, QA_DDOT, QM, QM_MEAS, TAU_M, U_M, QM_RESOLVER, TAU_RIPPLE, TAU_CHIRP = range(10)
N_OUT = 10

# -- PID state, shape (2, 2): the error sum and the previous error per joint -------------------
E_SUM, E_PREV = range(2)

#: Length of the packed robot as a flat tuple (rows of two, joint last): :func:`_at`.
N_P = 2 * N_ROBOT

#: Deflections beyond this are far outside any physical value (the nominal springs reach a
#: few mrad at full load; 0.1 rad would need ~1e5 N m): the run has diverged.
MAX_DEFLECTION = 0.1

#: RK4 steps of a sample where a motor's friction switches, per step elsewhere. Measured worst
#: tcp error at the default step (1/3 ms, refined to 42 us): 0.21 um (benchmarks/RESULTS.md, accuracy).
REFINE = 8

#: A sample is refined when ``tanh(alpha qm')`` of a joint with Coulomb friction changes by more
#: than this over it (its range is -1..1). Rest with measurement noise moves it by < 0.1; a
#: reversal under load by ~2. Measured: 0.25 and 1.0 give the same worst error within 30 %.
FRICTION_SWITCH = 0.5

#: ``tanh(x)`` rounds to +-1 for ``|x| >= 20`` (``1 - tanh(20) = 8.5e-18``, below half an ulp of 1).
_TANH_SATURATION = 20.0

#: For ``|x| >= 40``, ``sech(x) < 8.5e-18``: the Stribeck factor ``mu_k + (1 - mu_k) sech`` is
#: ``mu_k`` to round-off of the friction torque.
_SECH_NEGLIGIBLE = 40.0

#: The ripple's sines come from one sine and cosine of a base angle (exact multiple-angle
#: identities) when its multipliers are integer multiples, up to this, of a common base;
#: otherwise from one sine per term.
_MAX_HARMONIC = 15

# Status codes of observe and closed_loop.
OK, NON_FINITE, DEFLECTION = 0, 1, 2


def pack_robot(robot: RobotParameters, gains: ControllerParameters | None = None) -> np.ndarray:
    """The robot and controller parameters in the kernel's layout (gains zero if None)."""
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


# -- the hot path works on values: the packed parameters, the state and its rate as tuples ------
# (no reference counting, no memory traffic: the compiler keeps them in registers). The entry
# points take arrays and convert them once (:func:`_values`). A sample's functions (_observe,
# _plant_sample, _interval, _rhs) are inlined into the loops that call them: a call passes the
# packed parameters by value (86 floats copied), which took a fifth of the closed loop's time at
# five calls per sample. The price is compile time (first use only): numba copies an inlined
# function's IR at every call site and every level it is inlined through, so the nesting is
# kept shallow and the plant interface's entry points share one compiled copy of a sample
# (:func:`_plant_sample_called`).


@njit(cache=True, inline="always")
def _robot_values(p: np.ndarray):  # noqa: ANN202
    """The packed robot as a flat tuple (:func:`_at`)."""
    return to_fixed_tuple(np.ascontiguousarray(p).ravel(), N_P)


@njit(cache=True, inline="always")
def _values(p: np.ndarray, e: np.ndarray):  # noqa: ANN202
    """The packed robot and effects as tuples."""
    return _robot_values(p), to_fixed_tuple(e, N_EFFECTS)


@njit(cache=True, inline="always")
def _at(p, row: int, i: int) -> float:  # noqa: ANN001
    """Row ``row``, joint ``i`` of the packed robot ``p`` (a flat tuple)."""
    return p[2 * row + i]


@njit(cache=True, inline="always")
def _axpy(x, a: float, k):  # noqa: ANN001, ANN202
    """x + a k for 8-tuples."""
    return (x[0] + a * k[0], x[1] + a * k[1], x[2] + a * k[2], x[3] + a * k[3],
            x[4] + a * k[4], x[5] + a * k[5], x[6] + a * k[6], x[7] + a * k[7])


# -- model terms (p, e: tuples) --------------------------------------------------------------------


@njit(cache=True, inline="always")
def _spring(dq: float, k_low: float, k3: float, psi: float, m0: float, k_high: float) -> float:
    a = abs(dq)
    if a <= psi:
        return k_low * dq + k3 * dq * dq * dq
    return math.copysign(m0 + k_high * (a - psi), dq)


@njit(cache=True, inline="always")
def _spring_slope(dq: float, k_low: float, k3: float, psi: float, k_high: float) -> float:
    """d tau_s / d dq (dynamics.spring_stiffness, its operations in its order)."""
    if abs(dq) <= psi:
        return k_low + 3.0 * k3 * (dq * dq)
    return k_high + 0.0 * dq


@njit(cache=True, inline="always")
def _spring_inverse(tau: float, k_low: float, k3: float, psi: float, m0: float, k_high: float) -> float:
    """``dq`` with ``tau_s(dq) = tau`` (dynamics.tau_s_inverse, its operations in its order)."""
    a = abs(tau)
    if a > m0:
        return math.copysign(psi + (a - m0) / k_high, tau)
    if k3 > 0:
        p = k_low / k3
        r = math.sqrt(p / 3.0)
        cubic = 2.0 * r * math.sinh(math.asinh(1.5 * tau / (k3 * r * p)) / 3.0)
    else:
        cubic = tau / k_low
    return cubic - (k_low * cubic + k3 * cubic**3.0 - tau) / (k_low + 3.0 * k3 * (cubic * cubic))


@njit(cache=True, inline="always")
def spring(dq: float, p, i: int) -> float:  # noqa: ANN001
    """tau_s of joint i (dynamics.tau_s)."""
    return _spring(dq, _at(p, K_LOW, i), _at(p, K3, i), _at(p, PSI, i), _at(p, M0, i), _at(p, K_HIGH, i))


@njit(cache=True)
def _sech(x: float) -> float:
    e = math.exp(-abs(x))
    return 2.0 * e / (1.0 + e * e)


@njit(cache=True)
def _coulomb(x: float) -> float:
    """tanh(x), without the call where it is +-1 in floating point."""
    if abs(x) < _TANH_SATURATION:
        return math.tanh(x)
    return math.copysign(1.0, x)


@njit(cache=True, inline="always")
def friction(qm_dot: float, p, i: int) -> float:  # noqa: ANN001
    """f_m of joint i, arm side (dynamics.motor_friction)."""
    mu = _at(p, MU_K, i)
    y = _at(p, BETA, i) * qm_dot
    stribeck = mu + (1.0 - mu) * _sech(y) if abs(y) < _SECH_NEGLIGIBLE else mu
    return _at(p, ETA, i) * (_at(p, F_D, i) * qm_dot
                             + _at(p, F_C, i) * stribeck * _coulomb(_at(p, ALPHA, i) * qm_dot))


@njit(cache=True, inline="always")
def _times(s: float, c: float, sa: float, ca: float):  # noqa: ANN202
    """sin and cos of x + a from those of x and a."""
    return s * ca + c * sa, c * ca - s * sa


@njit(cache=True, inline="always")
def _harmonic(m: float, s1: float, c1: float, s2: float, c2: float, s4: float, c4: float,
              s8: float, c8: float):  # noqa: ANN202
    """sin and cos of m th for an integer m (as float), |m| <= 15, from those of th, 2 th, 4 th, 8 th."""
    n = int(abs(m))
    s, c = 0.0, 1.0
    if n & 1:
        s, c = s1, c1
    if n & 2:
        s, c = _times(s, c, s2, c2)
    if n & 4:
        s, c = _times(s, c, s4, c4)
    if n & 8:
        s, c = _times(s, c, s8, c8)
    return (-s if m < 0.0 else s), c


@njit(cache=True, inline="always")
def ripple_torque(qm: float, s1: float, c1: float, tau_m: float, e) -> float:  # noqa: ANN001
    """TorqueRipple.torque at the motor angle qm.

    Packed as harmonics: from ``s1, c1`` = sin, cos of the base angle ``RIPPLE_BASE * qm``
    (:func:`_angles`) by multiple-angle identities; otherwise term by term from qm.
    """
    if e[RIPPLE_HARMONIC] != 0.0:
        s2, c2 = 2.0 * s1 * c1, (c1 - s1) * (c1 + s1)  # double-angle identities
        s4, c4 = 2.0 * s2 * c2, (c2 - s2) * (c2 + s2)
        s8, c8 = 2.0 * s4 * c4, (c4 - s4) * (c4 + s4)
        sc, cc = _harmonic(e[N_C], s1, c1, s2, c2, s4, c4, s8, c8)
        sa, ca = _harmonic(e[N_T1], s1, c1, s2, c2, s4, c4, s8, c8)
        sb, cb = _harmonic(e[N_T2], s1, c1, s2, c2, s4, c4, s8, c8)
        sd, cd = _harmonic(e[N_T3], s1, c1, s2, c2, s4, c4, s8, c8)
        return ((e[W_SIN_C] * sc + e[W_COS_C] * cc) * tau_m
                + e[W_SIN_T1] * sa + e[W_COS_T1] * ca
                + e[W_SIN_T2] * sb + e[W_COS_T2] * cb
                + e[W_SIN_T3] * sd + e[W_COS_T3] * cd)
    return (e[A_C] * math.sin(e[C_RIP] * qm + e[PHI_C]) * tau_m
            + e[A_T1] * math.sin(e[T_1] * qm + e[PHI_T1])
            + e[A_T2] * math.sin(e[T_2] * qm + e[PHI_T2])
            + e[A_T3] * math.sin(e[T_3] * qm + e[PHI_T3]))


@njit(cache=True, inline="always")
def resolver_error(qm: float, e) -> float:  # noqa: ANN001
    """ResolverRipple.error, sin(2 qm + phi) from sin/cos of qm."""
    s, c = math.sin(qm), math.cos(qm)
    s2, c2 = 2.0 * s * c, (c - s) * (c + s)
    return e[A_R1] * s + e[A_R2] * (s2 * e[COS_PHI_R2] + c2 * e[SIN_PHI_R2])


@njit(cache=True, inline="always")
def chirp_sine(t: float, e) -> float:  # noqa: ANN001
    """sin of the chirp's phase at time t (MotorChirp.torque / A_md); 0 when off."""
    if e[CHIRP_ON] == 0.0:
        return 0.0
    return math.sin(2.0 * math.pi * (e[F0] * t + (e[F1] - e[F0]) * t * t / (2.0 * e[T_END])))


@njit(cache=True, inline="always")
def _applied_parts(qm: float, s_base: float, c_base: float, tau_m: float, chirp: float, a_md: float,
                   e):  # noqa: ANN001, ANN202
    """(u_m, ripple, chirp torque) of one joint: :func:`applied_torque` and the two terms it adds (0 when off)."""
    u, ripple, disturbance = tau_m, 0.0, 0.0
    if e[RIPPLE_ON] != 0.0:
        ripple = ripple_torque(qm, s_base, c_base, tau_m, e)
        u += ripple
    if e[CHIRP_ON] != 0.0:
        disturbance = a_md * chirp
        u += disturbance
    return u, ripple, disturbance


@njit(cache=True, inline="always")
def applied_torque(qm: float, s_base: float, c_base: float, tau_m: float, chirp: float, a_md: float,
                   e) -> float:  # noqa: ANN001
    """u_m = tau_m + ripple + chirp of one joint.

    ``s_base, c_base``: the ripple's base angle (:func:`ripple_torque`); ``chirp`` from
    :func:`chirp_sine`, ``a_md`` its amplitude for this joint.
    """
    return _applied_parts(qm, s_base, c_base, tau_m, chirp, a_md, e)[0]


@njit(cache=True, inline="always")
def force_active(t: float, e) -> bool:  # noqa: ANN001
    """Whether the tcp force acts at time t (TcpForce.force)."""
    return e[FORCE_ON] != 0.0 and e[T_ON] <= t < e[T_OFF]


#: Angle changes within an RK4 step up to this [rad] take their sines and cosines from the step's
#: start by the angle-sum identities with a Taylor series of the change (next terms below 1e-18,
#: so exact to round-off); larger ones call sin and cos. A motor at 500 rad/s turns the ripple's
#: base angle (3 qm) by 0.5 rad in a step of 1/3 ms.
_ROTATION_MAX = 0.5

#: Below these [rad] the rotation's series stop at d^5 and d^4, or at d^9 and d^8 (next terms
#: below 1e-18 and 3e-20).
_SMALL_ANGLE = 3e-3
_MEDIUM_ANGLE = 0.05


@njit(cache=True, inline="always")
def _rotated(s: float, c: float, d: float):  # noqa: ANN202
    """sin and cos of a + d from s = sin a, c = cos a, for |d| <= _ROTATION_MAX (angle-sum identities)."""
    d2 = d * d
    a = abs(d)
    if a <= _SMALL_ANGLE:
        sin_d = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)))
        cos_d1 = -0.5 * d2 * (1.0 - d2 * (1.0 / 12.0))  # cos d - 1
    elif a <= _MEDIUM_ANGLE:
        sin_d = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0) * (
            1.0 - d2 * (1.0 / 72.0)))))
        cos_d1 = -0.5 * d2 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0))))
    else:  # to d^15 and d^14 (next terms: 2e-20 and 7e-19 at 0.5 rad)
        sin_d = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0) * (
            1.0 - d2 * (1.0 / 72.0) * (1.0 - d2 * (1.0 / 110.0) * (1.0 - d2 * (1.0 / 156.0) * (
                1.0 - d2 * (1.0 / 210.0))))))))
        cos_d1 = -0.5 * d2 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0) * (
            1.0 - d2 * (1.0 / 90.0) * (1.0 - d2 * (1.0 / 132.0) * (1.0 - d2 * (1.0 / 182.0)))))))
    return s + (s * cos_d1 + c * sin_d), c + (c * cos_d1 - s * sin_d)


@njit(cache=True, inline="always")
def _sin_cos_near(th: float, th0: float, s0: float, c0: float):  # noqa: ANN202
    """sin and cos of th, from those of a nearby th0 when |th - th0| <= _ROTATION_MAX."""
    d = th - th0
    if abs(d) <= _ROTATION_MAX:
        return _rotated(s0, c0, d)
    return math.sin(th), math.cos(th)


@njit(cache=True, inline="always")
def _angles(x, p, e):  # noqa: ANN001, ANN202
    """The angles of the state x the right-hand side needs, with their sines and cosines.

    ``(qa1, s, c, qa2, s, c, th1, s, c, th2, s, c)``: the arm angles, and the ripple's base
    angles ``th_i = RIPPLE_BASE * eta_i * x[2 + i]`` when it is packed as harmonics (else 0).
    """
    qa1, qa2 = x[0], x[1]
    th1 = th2 = s3 = s4 = 0.0
    c3 = c4 = 1.0
    if e[RIPPLE_HARMONIC] != 0.0:
        th1 = e[RIPPLE_BASE] * (_at(p, ETA, 0) * x[2])
        th2 = e[RIPPLE_BASE] * (_at(p, ETA, 1) * x[3])
        s3, c3, s4, c4 = math.sin(th1), math.cos(th1), math.sin(th2), math.cos(th2)
    return (qa1, math.sin(qa1), math.cos(qa1), qa2, math.sin(qa2), math.cos(qa2),
            th1, s3, c3, th2, s4, c4)


@njit(cache=True, inline="always")
def _angles_near(xs, a0, p, e):  # noqa: ANN001, ANN202
    """:func:`_angles` of xs from those of a nearby state (``a0``), by rotation."""
    s1, c1 = _sin_cos_near(xs[0], a0[0], a0[1], a0[2])
    s2, c2 = _sin_cos_near(xs[1], a0[3], a0[4], a0[5])
    th1 = th2 = s3 = s4 = 0.0
    c3 = c4 = 1.0
    if e[RIPPLE_HARMONIC] != 0.0:
        th1 = e[RIPPLE_BASE] * (_at(p, ETA, 0) * xs[2])
        th2 = e[RIPPLE_BASE] * (_at(p, ETA, 1) * xs[3])
        s3, c3 = _sin_cos_near(th1, a0[6], a0[7], a0[8])
        s4, c4 = _sin_cos_near(th2, a0[9], a0[10], a0[11])
    return (xs[0], s1, c1, xs[1], s2, c2, th1, s3, c3, th2, s4, c4)


@njit(cache=True, inline="always")
def _rhs(x, trig, u1: float, u2: float, chirp: float, force: bool, p, e):  # noqa: ANN001, ANN202
    """:func:`rhs` on values: x' (8-tuple) under the commanded torques u1, u2 and the chirp's sine.

    ``trig`` = :func:`_angles` of x.
    """
    qa1, qa2 = x[0], x[1]
    w1, w2, w3, w4 = x[4], x[5], x[6], x[7]
    s1, c1, s2, c2 = trig[1], trig[2], trig[4], trig[5]
    s12, c12 = s1 * c2 + c1 * s2, c1 * c2 - s1 * s2
    a, b, c = _at(p, ARM, 0), _at(p, ARM, 1), _at(p, ARM + 1, 0)
    m11 = a - 2.0 * b * s2
    m12 = c - b * s2
    ts1, ts2 = spring(qa1 - x[2], p, 0), spring(qa2 - x[3], p, 1)
    dd1, dd2 = _at(p, D, 0) * (w1 - w3), _at(p, D, 1) * (w2 - w4)
    g2 = _at(p, ARM + 1, 1)
    r1 = b * (2.0 * w1 * w2 + w2 * w2) * c2 + _at(p, ARM + 2, 0) * s1 + g2 * c12 - ts1 - dd1
    r2 = -b * w1 * w1 * c2 + g2 * c12 - ts2 - dd2
    if force:
        l1, l2 = _at(p, L, 0), _at(p, L, 1)
        fx, fz = e[FX], e[FZ]
        # Q_ext = J^T F
        r1 += (l1 * c1 - l2 * s12) * fx + (-l1 * s1 - l2 * c12) * fz
        r2 += -l2 * s12 * fx - l2 * c12 * fz
    inv_det = 1.0 / (m11 * c - m12 * m12)
    eta1, eta2 = _at(p, ETA, 0), _at(p, ETA, 1)
    um1 = applied_torque(eta1 * x[2], trig[7], trig[8], u1, chirp, e[A_MD1], e)
    um2 = applied_torque(eta2 * x[3], trig[10], trig[11], u2, chirp, e[A_MD2], e)
    return (w1, w2, w3, w4,
            (c * r1 - m12 * r2) * inv_det,
            (m11 * r2 - m12 * r1) * inv_det,
            (ts1 + dd1 - friction(eta1 * w3, p, 0) + eta1 * um1) * _at(p, INV_INERTIA, 0),
            (ts2 + dd2 - friction(eta2 * w4, p, 1) + eta2 * um2) * _at(p, INV_INERTIA, 1))


@njit(cache=True, nogil=True)
def rhs(x: np.ndarray, tau_m: np.ndarray, t: float, force: bool, p: np.ndarray, e: np.ndarray,
        out: np.ndarray) -> None:
    """x' for the state x = (q, q') under held commanded torques tau_m at time t, into ``out``.

    ``force`` says whether the tcp force acts; the integrator decides it once per step, from
    the step's midpoint, and splits steps at the switching times, so that no RK4 stage sees a
    force that is switched within its step.
    """
    pt, et = _values(p, e)
    xt = to_fixed_tuple(x, 8)
    xd = _rhs(xt, _angles(xt, pt, et), tau_m[0], tau_m[1], chirp_sine(t, et), force, pt, et)
    for j in range(8):
        out[j] = xd[j]


# -- integration -----------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def friction_switched(x_start, x_end, p) -> bool:  # noqa: ANN001
    """Whether a motor's Coulomb friction switched between two states (:data:`FRICTION_SWITCH`)."""
    for i in range(2):
        if _at(p, F_C, i) != 0.0:
            a = _at(p, ALPHA, i) * _at(p, ETA, i)
            if abs(_coulomb(a * x_end[6 + i]) - _coulomb(a * x_start[6 + i])) > FRICTION_SWITCH:
                return True
    return False


@njit(cache=True, inline="always")
def _interval(x, trig, u1: float, u2: float, t0: float, ts: float, n_sub: int, chirp: float, k1, p, e):  # noqa: ANN001, ANN202
    """:func:`rk4_interval` on values: trig = :func:`_angles` of x, k1 = x' at (x, t0), chirp = its sine at t0.

    Returns the state at t0 + ts and whether the interval was refined. Three loops in one
    function: the refinement (at most two turns: ``n_sub`` steps, then ``REFINE * n_sub``), the
    RK4 steps over the sample (step s from t0 + s h to t0 + (s + 1) h; a step split by a tcp-force
    switch takes two turns), the stages of a step (one call site of the inlined right-hand side).
    Not three functions: numba copies an inlined callee's whole IR at every level it is inlined
    through (merging the three cut closed_loop's first compile from 74 s to 60 s of CPU).
    """
    m = n_sub
    while True:
        h = ts / m
        x_end, chirp_0, have_k1 = x, chirp, True
        s, t = 0, t0
        while s < m:
            t_stop = t0 + (s + 1) * h
            stop = t_stop
            if e[FORCE_ON] != 0.0:
                for switch in (e[T_ON], e[T_OFF]):
                    if t < switch < stop:
                        stop = switch
            # one classical RK4 step from t to stop, chirp_0 = the chirp's sine at t: the tcp force
            # decided at the step's midpoint (steps never straddle a switch), every stage's sines
            # and cosines rotated from the sample's (trig), k1 the first stage of the first step
            hs = stop - t
            tm = t + 0.5 * hs
            force = force_active(tm, e)
            chirp_m = chirp_sine(tm, e)
            chirp_1 = chirp_sine(stop, e)
            k = acc = k1
            for stage in range(0 if not have_k1 else 1, 4):
                if stage == 0:
                    xs, c_s = x_end, chirp_0
                else:
                    xs, c_s = _axpy(x_end, 0.5 * hs if stage < 3 else hs, k), (chirp_m if stage < 3 else chirp_1)
                k = _rhs(xs, _angles_near(xs, trig, p, e), u1, u2, c_s, force, p, e)
                acc = k if stage == 0 else _axpy(acc, 2.0 if stage < 3 else 1.0, k)
            x_end, chirp_0, have_k1 = _axpy(x_end, hs / 6.0, acc), chirp_1, False
            if stop == t_stop:
                s += 1
            t = stop
        if m != n_sub or not friction_switched(x, x_end, p):
            return x_end, m != n_sub
        m = n_sub * REFINE


@njit(cache=True, nogil=True)
def rk4_interval(x: np.ndarray, tau_m: np.ndarray, t0: float, ts: float, n_sub: int,
                 p: np.ndarray, e: np.ndarray) -> bool:
    """Advance x in place from t0 over one sample period ts under the held torques tau_m.

    ``n_sub`` RK4 steps (split at tcp-force switches), redone with ``REFINE * n_sub`` steps if a
    motor's friction switched (:func:`friction_switched`); returns whether it was.
    """
    pt, et = _values(p, e)
    xt = to_fixed_tuple(x, 8)
    trig = _angles(xt, pt, et)
    chirp = chirp_sine(t0, et)
    k1 = _rhs(xt, trig, tau_m[0], tau_m[1], chirp, force_active(t0, et), pt, et)
    x_end, refined = _interval(xt, trig, tau_m[0], tau_m[1], t0, ts, n_sub, chirp, k1, pt, et)
    for j in range(8):
        x[j] = x_end[j]
    return refined


# -- the sampled loop --------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _observe(x, k: int, qm_noise: np.ndarray, p, e, out: np.ndarray) -> int:  # noqa: ANN001
    for i in range(2):
        if not (math.isfinite(x[i]) and math.isfinite(x[2 + i])
                and math.isfinite(x[4 + i]) and math.isfinite(x[6 + i])):
            return NON_FINITE
        if abs(x[i] - x[2 + i]) > MAX_DEFLECTION:
            return DEFLECTION
    for i in range(2):
        qm = _at(p, ETA, i) * x[2 + i]
        meas = qm + qm_noise[k, i]
        resolver = 0.0
        if e[RESOLVER_ON] != 0.0:
            resolver = resolver_error(qm, e)
            meas += resolver
        out[QM, k, i] = qm
        out[QM_MEAS, k, i] = meas
        out[QM_RESOLVER, k, i] = resolver
    return OK


@njit(cache=True, nogil=True)
def observe(x: np.ndarray, k: int, qm_noise: np.ndarray, p: np.ndarray, e: np.ndarray,
            out: np.ndarray) -> int:
    """Check the state at sample k and record its motor angles ``out[QM, k]``, ``out[QM_MEAS, k]``.

    Also records the resolver ripple in the measurement, ``out[QM_RESOLVER, k]`` (0 when off).

    Returns OK, or NON_FINITE / DEFLECTION (then nothing is recorded): the run has diverged.
    """
    pt, et = _values(p, e)
    return _observe(to_fixed_tuple(x, 8), k, qm_noise, pt, et, out)


@njit(cache=True, inline="always")
def _plant_sample(x, u1: float, u2: float, k: int, ts: float, n_sub: int, p, e, out: np.ndarray):  # noqa: ANN001, ANN202
    t = k * ts
    chirp = chirp_sine(t, e)
    trig = _angles(x, p, e)
    xd = _rhs(x, trig, u1, u2, chirp, force_active(t, e), p, e)  # at the sample: the first RK4 stage too
    for i in range(2):
        u = u1 if i == 0 else u2
        out[TAU_M, k, i] = u
        out[U_M, k, i], out[TAU_RIPPLE, k, i], out[TAU_CHIRP, k, i] = _applied_parts(
            _at(p, ETA, i) * x[2 + i], trig[7 + 3 * i], trig[8 + 3 * i], u, chirp, e[A_MD1 + i], e)
        out[QA, k, i] = x[i]
        out[QA_DOT, k, i] = x[4 + i]
        out[QA_DDOT, k, i] = xd[4 + i]
    if k + 1 < out.shape[1]:
        return _interval(x, trig, u1, u2, t, ts, n_sub, chirp, xd, p, e)
    return x, False


@njit(cache=True, nogil=True)
def plant_sample(x: np.ndarray, tau_m: np.ndarray, k: int, ts: float, n_sub: int, p: np.ndarray,
                 e: np.ndarray, out: np.ndarray) -> bool:
    """Record sample k under the commanded torques tau_m, then advance x (in place) to sample k + 1.

    Records ``out[TAU_M, k]``, ``out[U_M, k]`` (and the torque ripple and chirp in it,
    ``out[TAU_RIPPLE, k]``, ``out[TAU_CHIRP, k]``), ``out[QA, k]``, ``out[QA_DOT, k]`` and
    ``out[QA_DDOT, k]``; the last sample (``k = out.shape[1] - 1``) is recorded, not advanced.
    Returns whether the interval was refined (:func:`rk4_interval`). The built-in loop
    (:func:`closed_loop`) runs the same code on values.
    """
    pt, et = _values(p, e)
    x_next, refined = _plant_sample_called(to_fixed_tuple(x, 8), tau_m[0], tau_m[1], k, ts, n_sub, pt, et, out)
    for j in range(8):
        x[j] = x_next[j]
    return refined


@njit(cache=True)
def _plant_sample_called(x, u1: float, u2: float, k: int, ts: float, n_sub: int, p, e, out: np.ndarray):  # noqa: ANN001, ANN202
    """:func:`_plant_sample` compiled once, as a function of its own, for the plant interface.

    :func:`plant_sample` and :func:`plant` call it, so that the sample's integration is compiled
    once for both (each inlined copy took a minute or more); the built-in loop inlines
    :func:`_plant_sample` instead. The call per sample is lost in the caller's Python per sample.
    """
    return _plant_sample(x, u1, u2, k, ts, n_sub, p, e, out)


@njit(cache=True, inline="always")
def pid(k: int, err: float, tau_ffw: float, ts: float, kp: float, ki: float, kd: float,
        state: np.ndarray, i: int) -> float:
    """The PID of joint i at sample k for the error ``err = qm_ref - qm_meas`` (controllers.Pid).

    ``state`` (2, 2): ``state[E_SUM, i]``, ``state[E_PREV, i]``, updated; zero before sample 0.
    """
    if k == 0:
        state[E_PREV, i] = err
    state[E_SUM, i] += err
    tau = tau_ffw + kp * err + ki * state[E_SUM, i] * ts + kd * (err - state[E_PREV, i]) / ts
    state[E_PREV, i] = err
    return tau


@njit(cache=True, nogil=True)
def closed_loop(p: np.ndarray, e: np.ndarray, qm_ref: np.ndarray, tau_ffw: np.ndarray,
                qm_noise: np.ndarray, x0: np.ndarray, ts: float, n_sub: int):  # noqa: ANN201
    """Run the sampled closed loop over all samples: :func:`observe`, :func:`pid`, :func:`plant_sample`.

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
    n = qm_ref.shape[0]
    out = np.zeros((N_OUT, n, 2))
    pt, et = _values(p, e)
    x = to_fixed_tuple(x0, 8)
    state = np.zeros((2, 2))
    refined = 0
    for k in range(n):
        status = _observe(x, k, qm_noise, pt, et, out)
        if status != OK:
            return out, status, k, np.array(x), refined
        u1 = pid(k, qm_ref[k, 0] - out[QM_MEAS, k, 0], tau_ffw[k, 0], ts,
                 _at(pt, KP, 0), _at(pt, KI, 0), _at(pt, KD, 0), state, 0)
        u2 = pid(k, qm_ref[k, 1] - out[QM_MEAS, k, 1], tau_ffw[k, 1], ts,
                 _at(pt, KP, 1), _at(pt, KI, 1), _at(pt, KD, 1), state, 1)
        x, r = _plant_sample(x, u1, u2, k, ts, n_sub, pt, et, out)
        refined += r
    return out, OK, n, np.array(x), refined


# -- the plant for a controller outside the kernel (flexarm.Simulator) --------------------------------
# One compiled resumption per sample: the held torques over sample k (_plant_sample), then the
# measurements of sample k + 1 (_observe and the accelerometer), so that a controller written in
# Python costs one ``next()`` per sample and no Python per RK4 sub-step. A generator, because the
# parameters' conversion to values (_values) costs more than a sample's integration: it is done
# once per run, and the state stays in the generator between samples.

#: Slots of the packed accelerometer (:func:`pack_sensor`): its true mounting and gravity.
S_RX, S_RZ, S_DPHI, S_G = range(4)
N_SENSOR = 4

#: Columns of the per-sample measurement inputs ``noise`` (n, 6) of :func:`plant`: the
#: motor-angle noise (2, rad), the accelerometer offset (2, m/s^2) and its noise (2, m/s^2).
QM_NOISE, ACC_OFFSET, ACC_NOISE = 0, 2, 4
#: Columns of the measurement record ``meas`` (n, 4): qm_meas (2, rad), acc_meas (2, m/s^2).
MEAS_QM, MEAS_ACC = 0, 2


def pack_sensor(mounting, g: float) -> np.ndarray:  # noqa: ANN001
    """The accelerometer's true mounting (an :class:`~flexarm.accelerometer.Mounting` or None) and gravity [m/s^2]."""
    s = np.zeros(N_SENSOR)
    if mounting is not None:
        s[S_RX], s[S_RZ], s[S_DPHI] = mounting.r[0], mounting.r[1], mounting.dphi
    s[S_G] = g
    return s


@njit(cache=True, inline="always")
def _specific_force(x, a1: float, a2: float, p, s):  # noqa: ANN001, ANN202
    """accelerometer.specific_force at the true mounting (``s``) of the state x with arm accelerations a1, a2."""
    phi = x[0] + x[1]
    return _specific_force_at(x, a1, a2, math.sin(x[0]), math.cos(x[0]), phi, math.sin(phi), math.cos(phi), p, s)


@njit(cache=True, inline="always")
def _specific_force_at(x, a1: float, a2: float, s1: float, c1: float, phi: float, s12: float, c12: float,  # noqa: ANN001, ANN202
                       p, s):
    """:func:`_specific_force` given the sines and cosines of ``qa1`` and ``phi = qa1 + qa2``.

    The operations of accelerometer.specific_force in its order (``J qa''``, then ``+ J' qa'``,
    the mounting's terms, ``+ G_b``, the rotation), so that the two agree to the bit.
    """
    l1, l2 = _at(p, L, 0), _at(p, L, 1)
    w1, w = x[4], x[4] + x[5]
    # P'' = J qa'' + J' qa'
    ax = ((l1 * c1 - l2 * s12) * a1 - l2 * s12 * a2) + (-l1 * s1 * (w1 * w1) - l2 * c12 * (w * w))
    az = ((-l1 * s1 - l2 * c12) * a1 - l2 * c12 * a2) + (-l1 * c1 * (w1 * w1) + l2 * s12 * (w * w))
    rx, rz = s[S_RX], s[S_RZ]
    if rx != 0.0 or rz != 0.0:  # the sensor point P + R(phi)^T r: tangential and centripetal terms
        alpha = a1 + a2
        ax = ax + alpha * (-s12 * rx + c12 * rz) - (w * w) * (c12 * rx + s12 * rz)
        az = az + alpha * (-c12 * rx - s12 * rz) - (w * w) * (-s12 * rx + c12 * rz)
    ax, az = ax + 0.0, az + s[S_G]  # + G_b = (0, g), as the reference adds it (-0.0 + 0.0 is 0.0)
    if s[S_DPHI] == 0.0:
        sp, cp = s12, c12
    else:
        ph = phi + s[S_DPHI]
        sp, cp = math.sin(ph), math.cos(ph)
    return cp * ax - sp * az, sp * ax + cp * az


@njit(cache=True, nogil=True)
def sensor_record(qa: np.ndarray, qa_dot: np.ndarray, qa_ddot: np.ndarray, p: np.ndarray, s: np.ndarray):  # noqa: ANN201
    """The tcp position and the accelerometer's specific force along a record, at the nominal and the true mounting.

    kinematics.forward and accelerometer.specific_force (nominal, and at the mounting ``s``),
    equal to them to the bit, with one sine and cosine of ``qa1`` and ``qa1 + qa2`` per sample.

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
        in its true frame [m/s^2]; ``acc_mount`` shares ``acc``'s memory when ``s`` is the nominal mounting.
    """
    pt = _robot_values(p)
    l1, l2 = _at(pt, L, 0), _at(pt, L, 1)
    nominal = np.zeros(N_SENSOR)
    nominal[S_G] = s[S_G]
    mounted = s[S_RX] != 0.0 or s[S_RZ] != 0.0 or s[S_DPHI] != 0.0
    n = qa.shape[0]
    tcp, acc = np.empty((n, 2)), np.empty((n, 2))
    acc_mount = np.empty((n, 2)) if mounted else acc
    for k in range(n):
        x = (qa[k, 0], qa[k, 1], 0.0, 0.0, qa_dot[k, 0], qa_dot[k, 1], 0.0, 0.0)
        phi = x[0] + x[1]
        s1, c1, s12, c12 = math.sin(x[0]), math.cos(x[0]), math.sin(phi), math.cos(phi)
        tcp[k, 0], tcp[k, 1] = l1 * s1 + l2 * c12, l1 * c1 - l2 * s12
        acc[k, 0], acc[k, 1] = _specific_force_at(x, qa_ddot[k, 0], qa_ddot[k, 1], s1, c1, phi, s12, c12, pt, nominal)
        if mounted:
            acc_mount[k, 0], acc_mount[k, 1] = _specific_force_at(x, qa_ddot[k, 0], qa_ddot[k, 1], s1, c1, phi, s12,
                                                                  c12, pt, s)
    return tcp, acc, acc_mount


@njit(cache=True)
def _measure(x, k: int, ts: float, noise: np.ndarray, p, e, s, out: np.ndarray, meas: np.ndarray) -> int:  # noqa: ANN001
    """:func:`_observe` of sample k and the accelerometer reading, into ``meas[k]``; the status."""
    status = _observe(x, k, noise, p, e, out)
    if status != OK:
        return status
    # the arm rows of x' do not depend on the motor torques (nor on the chirp): zero for the
    # torques of sample k, which the controller computes from these measurements
    t = k * ts
    xd = _rhs(x, _angles(x, p, e), 0.0, 0.0, 0.0, force_active(t, e), p, e)
    acc_x, acc_z = _specific_force(x, xd[4], xd[5], p, s)
    meas[k, MEAS_QM] = out[QM_MEAS, k, 0]
    meas[k, MEAS_QM + 1] = out[QM_MEAS, k, 1]
    meas[k, MEAS_ACC] = acc_x + noise[k, ACC_OFFSET] + noise[k, ACC_NOISE]
    meas[k, MEAS_ACC + 1] = acc_z + noise[k, ACC_OFFSET + 1] + noise[k, ACC_NOISE + 1]
    return OK


@njit(cache=True, nogil=True)
def plant(x: np.ndarray, tau_m: np.ndarray, ts: float, n_sub: int, p: np.ndarray, e: np.ndarray, s: np.ndarray,
          noise: np.ndarray, out: np.ndarray, meas: np.ndarray):  # noqa: ANN201
    """The plant sample by sample for a controller outside the kernel: a generator of statuses.

    The first ``next()`` measures sample 0; each further one holds the torques the caller has
    written into ``tau_m`` over the next sample k (:func:`plant_sample`) and measures sample
    k + 1 (:func:`observe`, and the accelerometer from the state's arm acceleration, which does
    not depend on the torques), one compiled resumption per sample. The parameters are
    converted to values once per run, the state stays in the generator between samples.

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
    pt, et = _values(p, e)
    xt = to_fixed_tuple(x, 8)
    for k in range(out.shape[1]):  # one call site of _measure, k an int64 (no literal 0: one signature)
        status = _measure(xt, k, ts, noise, pt, et, s, out, meas)
        yield status
        if status != OK:
            return
        xt, _ = _plant_sample_called(xt, tau_m[0], tau_m[1], k, ts, n_sub, pt, et, out)
        for j in range(8):
            x[j] = xt[j]
    yield OK


# -- the feed-forward's deflection ODE -----------------------------------------------------------


@njit(cache=True, inline="always")
def _deflection_rate(x: float, f: float, a: float, b: float, psi: float, m0: float, k_high: float) -> float:
    """``(-tau_arm - tau_s(x)) / d`` with ``f = -tau_arm / d`` and the spring's constants divided by
    ``d`` (``a = k_low / d``, ``b = k3 / d``, ``m0``, ``k_high`` likewise).

    An RK4 step is one chain of four of these, so the cubic is ``(b x) x^2 + a x``, two
    multiplications deep, and 1/d is in the constants (written as tau_s is, then times 1/d, the
    chain is longer; with the joints in scalars and the Hermite values once per sample, the
    deflection ODE of sim1 on A went from 0.67 to 0.59 ms, 2026-12-22, equal to round-off).
    """
    ax = abs(x)
    if ax <= psi:
        return f - ((b * x) * (x * x) + a * x)
    return f - math.copysign(m0 + k_high * (ax - psi), x)


@njit(cache=True, inline="always")
def _deflection_step(y: float, f0: float, fm: float, f1: float, a: float, b: float, psi: float,
                     m0: float, k_high: float, h: float) -> float:
    """One RK4 step of length ``h`` of ``dq' = f(t) - tau_s(dq) / d``, ``f`` at its start, middle and end."""
    g1 = _deflection_rate(y, f0, a, b, psi, m0, k_high)
    g2 = _deflection_rate(y + 0.5 * h * g1, fm, a, b, psi, m0, k_high)
    g3 = _deflection_rate(y + 0.5 * h * g2, fm, a, b, psi, m0, k_high)
    partial = y + h / 6.0 * (g1 + 2.0 * g2 + 2.0 * g3)
    g4 = _deflection_rate(y + h * g3, f1, a, b, psi, m0, k_high)
    return partial + h / 6.0 * g4


@njit(cache=True, nogil=True)
def deflection_ode(tau: np.ndarray, tau_dot: np.ndarray, p: np.ndarray, ts: float, n_sub: int):  # noqa: ANN201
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
    n = tau.shape[0]
    out = np.zeros((3, n, 2))
    dq, dq_dot, dq_ddot = out[0], out[1], out[2]
    h = ts / n_sub
    pt = _robot_values(p)
    # Hermite basis at the stage times (fractions s/n, (s + 1/2)/n, (s + 1)/n of the period)
    basis = np.empty((2 * n_sub + 1, 4))
    for j in range(2 * n_sub + 1):
        u = j / (2.0 * n_sub)
        u2 = u * u
        u3 = u2 * u
        basis[j, 0] = 2 * u3 - 3 * u2 + 1
        basis[j, 1] = u3 - 2 * u2 + u
        basis[j, 2] = -2 * u3 + 3 * u2
        basis[j, 3] = u3 - u2
    # the two joints side by side in scalars (independent chains the processor overlaps); an
    # undamped joint's constants are zero, so its rate is zero and it stays at 0 (not recorded)
    inv_d = np.zeros(2)
    sp = np.zeros((5, 2))  # the springs' constants over d: k_low / d, k3 / d, psi, m0 / d, k_high / d
    for i in range(2):
        d = _at(pt, D, i)
        if d > 0.0:  # undamped: the algebraic inverse applies (feedforward.py)
            inv_d[i] = 1.0 / d
            sp[0, i], sp[1, i], sp[2, i] = _at(pt, K_LOW, i) / d, _at(pt, K3, i) / d, _at(pt, PSI, i)
            sp[3, i], sp[4, i] = _at(pt, M0, i) / d, _at(pt, K_HIGH, i) / d
            dq[0, i] = _spring_inverse(-tau[0, i], _at(pt, K_LOW, i), _at(pt, K3, i), _at(pt, PSI, i),
                                       _at(pt, M0, i), _at(pt, K_HIGH, i))
            dq_dot[0, i] = (-tau[0, i] - spring(dq[0, i], pt, i)) * inv_d[i]
    a1, b1, psi1, m01, kh1 = sp[0, 0], sp[1, 0], sp[2, 0], sp[3, 0], sp[4, 0]
    a2, b2, psi2, m02, kh2 = sp[0, 1], sp[1, 1], sp[2, 1], sp[3, 1], sp[4, 1]
    r1, r2 = inv_d[0], inv_d[1]
    y1, y2 = dq[0, 0], dq[0, 1]
    f = np.empty((2 * n_sub + 1, 2))  # -tau_arm / d at the sample period's stage times
    for k in range(n - 1):
        # Hermite in the ends' values and rates (times ts)
        v01, v11 = -tau[k, 0] * r1, -tau[k + 1, 0] * r1
        w01, w11 = -tau_dot[k, 0] * (ts * r1), -tau_dot[k + 1, 0] * (ts * r1)
        v02, v12 = -tau[k, 1] * r2, -tau[k + 1, 1] * r2
        w02, w12 = -tau_dot[k, 1] * (ts * r2), -tau_dot[k + 1, 1] * (ts * r2)
        for j in range(2 * n_sub + 1):
            f[j, 0] = basis[j, 0] * v01 + basis[j, 1] * w01 + basis[j, 2] * v11 + basis[j, 3] * w11
            f[j, 1] = basis[j, 0] * v02 + basis[j, 1] * w02 + basis[j, 2] * v12 + basis[j, 3] * w12
        for s in range(n_sub):
            j = 2 * s
            y1 = _deflection_step(y1, f[j, 0], f[j + 1, 0], f[j + 2, 0], a1, b1, psi1, m01, kh1, h)
            y2 = _deflection_step(y2, f[j, 1], f[j + 1, 1], f[j + 2, 1], a2, b2, psi2, m02, kh2, h)
        for i in range(2):
            if inv_d[i] != 0.0:
                dq[k + 1, i] = y1 if i == 0 else y2
                dq_dot[k + 1, i] = (-tau[k + 1, i] - spring(dq[k + 1, i], pt, i)) * inv_d[i]
    for i in range(2):
        if inv_d[i] != 0.0:
            d = _at(pt, D, i)
            for k in range(n):
                slope = _spring_slope(dq[k, i], _at(pt, K_LOW, i), _at(pt, K3, i), _at(pt, PSI, i), _at(pt, K_HIGH, i))
                dq_ddot[k, i] = (-tau_dot[k, i] - slope * dq_dot[k, i]) / d
    return out


# -- the preparation: Taylor coefficients of the path's inverse kinematics and arm torque ----------


@njit(cache=True, nogil=True)
def inverse_kinematics_taylor(P: np.ndarray, l1: float, l2: float, sign: float,
                              min_manipulability: float):  # noqa: ANN201
    """Taylor coefficients of the arm angles from those of the tcp path (kinematics.forward inverted).

    Order 0 is kinematics.inverse, its operations in its order (the same bits), after a check
    that the point lies in the reachable annulus (paths._in_annulus: squared distances). The
    sines and cosines of ``q1`` and ``q12 = q1 + q2`` follow from the same triangle without a
    call: ``q2 = atan2(s2, c2)``, ``q1 = pi/2 - atan2(sg, cg) - atan2(z, x)``, so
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
    n, order = P.shape[0], P.shape[2] - 1
    qa = np.empty((n, 2, order + 1))
    u = np.zeros((order + 1, 2))  # Taylor coefficients (order first) of q1 and q12, and of their sin, cos
    s = np.zeros((order + 1, 2))
    c = np.zeros((order + 1, 2))
    inv_k = np.empty(order + 1)
    for k in range(1, order + 1):
        inv_k[k] = 1.0 / k
    inner, outer = abs(l1 - l2), l1 + l2
    wraps = False
    for i in range(n):
        x, z = P[i, 0, 0], P[i, 1, 0]
        lp2 = x * x + z * z
        if not (math.isfinite(lp2) and lp2 <= outer * outer and lp2 >= inner * inner and lp2 > 0):
            return qa, i, -1, wraps
        lp = math.sqrt(lp2)
        s2 = min(max((l1 * l1 + l2 * l2 - lp2) / (2.0 * l1 * l2), -1.0), 1.0)
        c2 = sign * math.sqrt(1.0 - s2 * s2)
        if abs(c2) < min_manipulability:
            return qa, -1, i, wraps
        cg = min(max((l1 * l1 + lp2 - l2 * l2) / (2.0 * l1 * lp), -1.0), 1.0)
        sg = sign * math.sqrt(1.0 - cg * cg)
        q1 = math.pi / 2 - math.atan2(sg, cg) - math.atan2(z, x)
        q2 = math.atan2(s2, c2)
        if i > 0:
            wraps = wraps or abs(q1 - qa[i - 1, 0, 0]) >= math.pi or abs(q2 - qa[i - 1, 1, 0]) >= math.pi
            q1, q2 = q1 + 0.0, q2 + 0.0
        qa[i, 0, 0], qa[i, 1, 0] = q1, q2
        s[0, 0], c[0, 0] = (cg * x - sg * z) / lp, (sg * x + cg * z) / lp
        s[0, 1], c[0, 1] = s[0, 0] * c2 + c[0, 0] * s2, c[0, 0] * c2 - s[0, 0] * s2
        inv_det = 1.0 / (-l1 * l2 * c2)
        for k in range(1, order + 1):
            ps0 = ps1 = pc0 = pc1 = 0.0  # the recurrences' terms of the lower orders
            for j in range(1, k):
                ps0 += j * u[j, 0] * c[k - j, 0]
                ps1 += j * u[j, 1] * c[k - j, 1]
                pc0 -= j * u[j, 0] * s[k - j, 0]
                pc1 -= j * u[j, 1] * s[k - j, 1]
            ps0, ps1, pc0, pc1 = ps0 * inv_k[k], ps1 * inv_k[k], pc0 * inv_k[k], pc1 * inv_k[k]
            bx = P[i, 0, k] - (l1 * ps0 + l2 * pc1)
            bz = P[i, 1, k] - (l1 * pc0 - l2 * ps1)
            u1 = (-l2 * c[0, 1] * bx + l2 * s[0, 1] * bz) * inv_det
            u12 = (l1 * s[0, 0] * bx + l1 * c[0, 0] * bz) * inv_det
            u[k, 0], u[k, 1] = u1, u12
            s[k, 0], c[k, 0] = u1 * c[0, 0] + ps0, -u1 * s[0, 0] + pc0
            s[k, 1], c[k, 1] = u12 * c[0, 1] + ps1, -u12 * s[0, 1] + pc1
            qa[i, 0, k], qa[i, 1, k] = u1, u12 - u1
    return qa, -1, -1, wraps


@njit(cache=True, nogil=True)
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
    pt = _robot_values(p)
    n = tau_arm.shape[0]
    qm_ref, qm_ref_dot, tau_ffw = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    for i in range(2):
        eta = _at(pt, ETA, i)
        jm_eta = _at(pt, JM, i) * eta
        for k in range(n):
            qm_ref[k, i] = eta * (qa[0, k, i] - dq[0, k, i])
            rate = eta * (qa[1, k, i] - dq[1, k, i])
            qm_ref_dot[k, i] = rate
            tau_ffw[k, i] = (jm_eta * (qa[2, k, i] - dq[2, k, i]) + tau_arm[k, i] / eta
                             + friction(rate, pt, i) / eta)
    return qm_ref, qm_ref_dot, tau_ffw


# second-order Taylor polynomials (c0, c1, c2) as tuples: the arm torque's derivatives


@njit(cache=True)
def _mul2(x, y):  # noqa: ANN001, ANN202
    """Product of two second-order Taylor polynomials, truncated."""
    return x[0] * y[0], x[0] * y[1] + x[1] * y[0], x[0] * y[2] + x[1] * y[1] + x[2] * y[0]


@njit(cache=True)
def _sin_cos2(u):  # noqa: ANN001, ANN202
    """sin and cos of a second-order Taylor polynomial (the recurrences of Jet.sin_cos)."""
    s0, c0 = math.sin(u[0]), math.cos(u[0])
    s1, c1 = u[1] * c0, -u[1] * s0
    s2 = (u[1] * c1 + 2.0 * u[2] * c0) / 2.0
    c2 = -(u[1] * s1 + 2.0 * u[2] * s0) / 2.0
    return (s0, s1, s2), (c0, c1, c2)


@njit(cache=True, nogil=True)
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
    n = qa.shape[1]
    out = np.empty((3, n, 2))
    a, b, c = p[ARM, 0], p[ARM, 1], p[ARM + 1, 0]
    g1c, g2c = p[ARM + 2, 0], p[ARM + 1, 1]
    for k in range(n):
        q1 = (qa[0, k, 0], qa[1, k, 0], qa[2, k, 0] / 2.0)
        q2 = (qa[0, k, 1], qa[1, k, 1], qa[2, k, 1] / 2.0)
        w1 = (qa[1, k, 0], qa[2, k, 0], qa[3, k, 0] / 2.0)
        w2 = (qa[1, k, 1], qa[2, k, 1], qa[3, k, 1] / 2.0)
        a1 = (qa[2, k, 0], qa[3, k, 0], qa[4, k, 0] / 2.0)
        a2 = (qa[2, k, 1], qa[3, k, 1], qa[4, k, 1] / 2.0)
        s1 = _sin_cos2(q1)[0]
        s2, c2 = _sin_cos2(q2)
        c12 = _sin_cos2((q1[0] + q2[0], q1[1] + q2[1], q1[2] + q2[2]))[1]
        ww = _mul2(w1, w2)
        w22 = _mul2(w2, w2)
        w11 = _mul2(w1, w1)
        s2a = _mul2(s2, (2.0 * a1[0] + a2[0], 2.0 * a1[1] + a2[1], 2.0 * a1[2] + a2[2]))
        c_1 = _mul2((2.0 * ww[0] + w22[0], 2.0 * ww[1] + w22[1], 2.0 * ww[2] + w22[2]), c2)
        c_2 = _mul2(w11, c2)
        s2a1 = _mul2(s2, a1)
        for j in range(3):
            t1 = a * a1[j] + c * a2[j] - b * s2a[j] - b * c_1[j] - (g1c * s1[j] + g2c * c12[j])
            t2 = c * (a1[j] + a2[j]) - b * s2a1[j] + b * c_2[j] - g2c * c12[j]
            scale = 2.0 if j == 2 else 1.0  # j! to derivatives
            out[j, k, 0] = t1 * scale
            out[j, k, 1] = t2 * scale
    return out


# == The estimators' compiled passes ================================================================
#
# The extended Kalman filter and the Rauch-Tung-Striebel smoother of flexarm.estimators (kalman.py
# and learners.py drive them). They live in this file, not beside their Python drivers, because
# the filter calls rhs and rk4_interval, and numba's disk cache is kept per file: a compiled
# caller in another file keeps running the old callee after the callee changes, until the cache
# is cleared. Here, a change of rhs recompiles the filters with it.

# -- packed filter settings: slots of a flat array ---------------------------------------------
(EKF_R_QM, EKF_R_ACC, EKF_Q_TORQUE, EKF_Q_TORQUE_REL, EKF_Q_ARM, EKF_G, EKF_JM_ETA1, EKF_JM_ETA2, EKF_Q_OFFSET,
 EKF_Q_DISTURBANCE) = range(10)
N_EKF = 10

# Finite-difference steps of the dynamics' Jacobian: angles [rad], rates [rad/s], motor torque
# [N m]. Forward differences: the truncation error h f''/2 is ~1e-5 relative for the spring
# (k3 dq at 1 mrad) and <1 % for the friction's tanh(alpha eta w) (argument change ~0.01);
# round-off ~1e-9 relative. The sensor's kinematic part is differentiated with the same steps.
FD_ANGLE = 1e-8
FD_RATE = 1e-6
FD_TORQUE = 1e-4
#: RK4 steps of the transition matrix of the linearised dynamics over one sample (a power of 2:
#: repeated squaring), whatever the integrator's sub-steps: with 8 steps of 1 ms the stiffest
#: eigenvalue (the motor friction's slope at rest, ~7.5e3 1/s nominal, 1.1e4 with 50 % more
#: friction) is resolved with ``h lambda <= 1.4``, where RK4's amplification is within 3 % of
#: ``exp(h lambda)``; with the integrator's 3 steps it would be 0.75 against 0.07 (or unstable).
EKF_PHI_STEPS = 8
#: Steps of the sensor's Jacobian in the arm accelerations [rad/s^2] and the mounting position
#: [m]: the reading is linear in both, so any step is exact up to round-off.
FD_ACCEL = 1e-3
FD_MOUNT = 1e-6


@njit(cache=True)
def _matmul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    n, m, r = a.shape[0], a.shape[1], b.shape[1]
    for i in range(n):
        for j in range(r):
            s = 0.0
            for k in range(m):
                s += a[i, k] * b[k, j]
            out[i, j] = s


@njit(cache=True)
def _rk4_transition(a: np.ndarray, ts: float, n_sub: int, out: np.ndarray, t1: np.ndarray) -> None:
    """out = R(a h)^n_sub, h = ts / n_sub, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24.

    The transition matrix of n_sub classical RK4 steps of the linear system x' = a x: the
    linearisation of the state prediction (exact for the linear part, as accurate as expm(a ts)
    where the sub-steps resolve the dynamics). Repeated squaring when n_sub is a power of 2.
    """
    n = a.shape[0]
    h = ts / n_sub
    for i in range(n):
        for j in range(n):
            out[i, j] = (1.0 if i == j else 0.0) + a[i, j] * h / 4.0
    for k in range(3, 0, -1):
        _matmul(a, out, t1)
        for i in range(n):
            for j in range(n):
                out[i, j] = (1.0 if i == j else 0.0) + t1[i, j] * h / k
    m = n_sub
    if m & (m - 1) == 0:
        while m > 1:
            _matmul(out, out, t1)
            out[:, :] = t1
            m //= 2
    else:
        step = out.copy()
        for _ in range(m - 1):
            _matmul(step, out, t1)
            out[:, :] = t1


@njit(cache=True)
def _filter_dynamics(x: np.ndarray, tau_m: np.ndarray, nd: int, idm: int, p: np.ndarray, e: np.ndarray,
              u: np.ndarray, xd: np.ndarray) -> None:
    """Rates of the dynamic states: the robot (8) under tau_m plus the motor-torque disturbance
    x[idm:idm+2] (if idm >= 0; a random walk, so its own rates are zero)."""
    u[0], u[1] = tau_m[0], tau_m[1]
    if idm >= 0:
        u[0] += x[idm]
        u[1] += x[idm + 1]
    # no tcp force in the filter's effects: False, but computed, not the literal (a literal
    # argument compiles rhs for a signature of its own, beside the one of rhs's other callers)
    rhs(x, u, 0.0, force_active(0.0, e), p, e, xd)
    for j in range(8, nd):
        xd[j] = 0.0


@njit(cache=True)
def _filter_sensor(kin: np.ndarray, x: np.ndarray, ib: int, im: int, pt, sensor: np.ndarray,  # noqa: ANN001
                   xk: np.ndarray, out: np.ndarray) -> None:
    """The accelerometer reading (docs/model.md section 4): :func:`_specific_force` at the arm
    angles, rates and accelerations ``kin = (qa1, qa2, qa1', qa2', qa1'', qa2'')``.

    With the mounting states x[im:im+3] = (dphi, rx, rz) (if im >= 0, written into ``sensor``,
    packed as :func:`pack_sensor`) and the offset x[ib:ib+2] (if ib >= 0); otherwise the
    sensor's own mounting (the nominal one at the tcp: zeros). ``pt``: the packed robot as a
    flat tuple (:func:`_robot_values`); ``xk`` (8) is scratch.
    """
    xk[0], xk[1], xk[4], xk[5] = kin[0], kin[1], kin[2], kin[3]
    if im >= 0:
        sensor[S_DPHI], sensor[S_RX], sensor[S_RZ] = x[im], x[im + 1], x[im + 2]
    out[0], out[1] = _specific_force(xk, kin[4], kin[5], pt, sensor)
    if ib >= 0:
        out[0] += x[ib]
        out[1] += x[ib + 1]


@njit(cache=True)
def _filter_resolver(x: np.ndarray, ir: int, p: np.ndarray, i: int) -> float:
    """Measured motor angle of joint i: eta x[2+i] plus the resolver harmonics x[ir+4i : ir+4i+4]."""
    qm = p[ETA, i] * x[2 + i]
    if ir < 0:
        return qm
    j = ir + 4 * i
    return qm + (x[j] * math.sin(qm) + x[j + 1] * math.cos(qm)
                 + x[j + 2] * math.sin(2.0 * qm) + x[j + 3] * math.cos(2.0 * qm))


@njit(cache=True, nogil=True)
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
    r_qm, r_acc = settings[EKF_R_QM], settings[EKF_R_ACC]
    q_tc, q_tr, q_arm, g = settings[EKF_Q_TORQUE], settings[EKF_Q_TORQUE_REL], settings[EKF_Q_ARM], settings[EKF_G]
    q_b, q_d = settings[EKF_Q_OFFSET], settings[EKF_Q_DISTURBANCE]
    nd = 10 if idm >= 0 else 8
    nx = x0.shape[0]
    n = qm_meas.shape[0]
    ns = n if store else 1
    xs = np.zeros((n, nx))
    xps = np.zeros((n, nx))
    Ps = np.zeros((ns, nx, nx))
    Pps = np.zeros((ns, nx, nx))
    Phis = np.zeros((ns, nd, nd))
    white = np.zeros((n, 4))
    logdet = 0.0
    x = x0.copy()
    P = np.diag(p0)
    xps[0] = x
    if store:
        Pps[0] = P
    pt = _robot_values(p)
    sensor = np.zeros(N_SENSOR)
    sensor[S_G] = g
    xk = np.zeros(8)
    u = np.zeros(2)
    tau = np.zeros(2)
    fa = np.zeros(nd)
    fb = np.zeros(nd)
    xq = np.empty(nx)
    A = np.zeros((nd, nd))
    Phi = np.empty((nd, nd))
    T1 = np.empty((nd, nd))
    T2 = np.empty((nd, nd))
    Qc = np.zeros((nd, nd))
    PC = np.empty((nd, nx))
    H = np.zeros((4, nx))
    hx = np.empty(4)
    sa = np.empty(2)
    sb = np.empty(2)
    dk = np.empty((2, 6))  # d acc / d (qa1, qa2, w1, w2, a1, a2)
    kin = np.empty(6)
    kv = np.empty(6)
    kin_steps = np.array([FD_ANGLE, FD_ANGLE, FD_RATE, FD_RATE, FD_ACCEL, FD_ACCEL])
    mount_steps = np.array([FD_ANGLE, FD_MOUNT, FD_MOUNT])
    z = np.empty(4)
    rr = np.array([r_qm, r_qm, r_acc, r_acc])
    ph = np.empty(nx)
    dx = np.zeros(nx)
    steps = np.empty(nd)
    for j in range(nd):
        steps[j] = FD_ANGLE if j < 4 else (FD_RATE if j < 8 else FD_TORQUE)
    a_arm, b_arm, c_arm = p[ARM, 0], p[ARM, 1], p[ARM + 1, 0]
    jm_eta = (settings[EKF_JM_ETA1], settings[EKF_JM_ETA2])
    npar = jw.shape[2]
    na = nx + npar
    score_cov = np.zeros((npar, npar))
    C = np.zeros((na, na))  # joint covariance of the filter's error and the score (npar > 0)
    CT = np.empty((nd, na))
    ua = np.empty(na)
    aa = np.empty(na)
    for k in range(n):
        tau[0], tau[1] = tau_m[k, 0], tau_m[k, 1]
        # -- Jacobian of the dynamics at the prior --
        _filter_dynamics(x, tau, nd, idm, p, e, u, fa)
        for j in range(nd):
            xq[:] = x
            xq[j] += steps[j]
            _filter_dynamics(xq, tau, nd, idm, p, e, u, fb)
            for i in range(nd):
                A[i, j] = (fb[i] - fa[i]) / steps[j]
        # -- predicted measurements and their Jacobian --
        kin[0], kin[1], kin[2], kin[3], kin[4], kin[5] = x[0], x[1], x[4], x[5], fa[4], fa[5]
        _filter_sensor(kin, x, ib, im, pt, sensor, xk, sa)
        for j in range(6):
            kv[:] = kin
            kv[j] += kin_steps[j]
            _filter_sensor(kv, x, ib, im, pt, sensor, xk, sb)
            dk[0, j] = (sb[0] - sa[0]) / kin_steps[j]
            dk[1, j] = (sb[1] - sa[1]) / kin_steps[j]
        H[:, :] = 0.0
        for r in range(2):  # acc rows: kinematic part, plus qa'' through the dynamics
            H[2 + r, 0] = dk[r, 0]
            H[2 + r, 1] = dk[r, 1]
            H[2 + r, 4] = dk[r, 2]
            H[2 + r, 5] = dk[r, 3]
            for j in range(nd):
                H[2 + r, j] += dk[r, 4] * A[4, j] + dk[r, 5] * A[5, j]
        if ib >= 0:
            H[2, ib] = 1.0
            H[3, ib + 1] = 1.0
        if im >= 0:  # the mounting, by differences too (the reading is linear in r)
            for j in range(3):
                xq[:] = x
                xq[im + j] += mount_steps[j]
                _filter_sensor(kin, xq, ib, im, pt, sensor, xk, sb)
                H[2, im + j] = (sb[0] - sa[0]) / mount_steps[j]
                H[3, im + j] = (sb[1] - sa[1]) / mount_steps[j]
        for i in range(2):  # motor-angle rows
            hx[i] = _filter_resolver(x, ir, p, i)
            qm = p[ETA, i] * x[2 + i]
            slope = 1.0
            if ir >= 0:
                j = ir + 4 * i
                s1, c1, s2, c2 = math.sin(qm), math.cos(qm), math.sin(2.0 * qm), math.cos(2.0 * qm)
                slope += x[j] * c1 - x[j + 1] * s1 + 2.0 * (x[j + 2] * c2 - x[j + 3] * s2)
                H[i, j], H[i, j + 1], H[i, j + 2], H[i, j + 3] = s1, c1, s2, c2
            H[i, 2 + i] = p[ETA, i] * slope
        hx[2], hx[3] = sa[0], sa[1]
        z[0], z[1] = qm_meas[k, 0], qm_meas[k, 1]
        z[2], z[3] = acc_meas[k, 0], acc_meas[k, 1]
        # -- sequential scalar updates (R diagonal), linearised at the prior --
        dx[:] = 0.0
        for m in range(4):
            nu = z[m] - hx[m]
            for j in range(nx):
                nu -= H[m, j] * dx[j]
            for i in range(nx):
                s_ = 0.0
                for j in range(nx):
                    s_ += P[i, j] * H[m, j]
                ph[i] = s_
            sv = rr[m]
            for j in range(nx):
                sv += H[m, j] * ph[j]
            if not sv > 0.0:
                return xs, xps, Ps, Pps, Phis, white, logdet, k, score_cov
            white[k, m] = nu / math.sqrt(sv)
            logdet += math.log(sv)
            if npar > 0:
                _score_update(C, H[m], ph, sv, rr[m], jw[k, m], nx, ua, aa)
            for i in range(nx):
                ki = ph[i] / sv
                dx[i] += ki * nu
                for j in range(i + 1):
                    P[i, j] -= ki * ph[j]
                    P[j, i] = P[i, j]
        for i in range(nx):
            x[i] += dx[i]
            if not (math.isfinite(x[i]) and P[i, i] > 0.0):
                return xs, xps, Ps, Pps, Phis, white, logdet, k, score_cov
        xs[k] = x
        if store:
            Ps[k] = P
        if k + 1 == n:
            break
        # -- prediction to t_{k+1} --
        _rk4_transition(A, ts, EKF_PHI_STEPS, Phi, T1)
        Qc[:, :] = 0.0
        s2 = math.sin(x[1])
        m11, m12, m22 = a_arm - 2.0 * b_arm * s2, c_arm - b_arm * s2, c_arm
        det = m11 * m22 - m12 * m12
        i11, i12, i22 = m22 / det, -m12 / det, m11 / det
        # held torque errors as white noise of density var * ts on the accelerations
        Qc[4, 4] = q_arm * (i11 * i11 + i12 * i12) * ts
        Qc[4, 5] = Qc[5, 4] = q_arm * (i11 * i12 + i12 * i22) * ts
        Qc[5, 5] = q_arm * (i12 * i12 + i22 * i22) * ts
        for i in range(2):
            var = q_tc + q_tr * tau[i] * tau[i]
            Qc[6 + i, 6 + i] = var / (jm_eta[i] * jm_eta[i]) * ts
        if idm >= 0:
            Qc[idm, idm] = Qc[idm + 1, idm + 1] = q_d
        # P_dd = Phi P_dd Phi^T + (Phi Qc Phi^T + Qc) ts / 2; P_dc = Phi P_dc; P_cc unchanged
        for i in range(nd):
            for j in range(nd):
                T2[i, j] = P[i, j] + 0.5 * ts * Qc[i, j]
        _matmul(Phi, T2, T1)
        for i in range(nd):
            for j in range(i + 1):
                s_ = 0.5 * ts * Qc[i, j]
                for m in range(nd):
                    s_ += T1[i, m] * Phi[j, m]
                P[i, j] = s_
                P[j, i] = s_
        for i in range(nd):
            for j in range(nd, nx):
                s_ = 0.0
                for m in range(nd):
                    s_ += Phi[i, m] * P[m, j]
                PC[i, j] = s_
        for i in range(nd):
            for j in range(nd, nx):
                P[i, j] = PC[i, j]
                P[j, i] = PC[i, j]
        if ib >= 0:  # random walk of the offset
            P[ib, ib] += q_b * ts
            P[ib + 1, ib + 1] += q_b * ts
        u[0], u[1] = tau[0], tau[1]
        if idm >= 0:
            u[0] += x[idm]
            u[1] += x[idm + 1]
        rk4_interval(x, u, 0.0, ts, n_sub, p, e)
        if npar > 0:  # the error's transition e <- Phi e on the dynamic block: C <- T C T^T
            _matmul(Phi, C[:nd, :], CT)  # rows
            _matmul(CT[:, :nd], Phi.T, C[:nd, :nd])  # columns of the dynamic block
            C[:nd, nd:] = CT[:, nd:]
            C[nd:, :nd] = CT[:, nd:].T  # the rest by symmetry
        xps[k + 1] = x
        if store:
            Phis[k] = Phi
            Pps[k + 1] = P
    score_cov[:, :] = C[nx:, nx:]
    return xs, xps, Ps, Pps, Phis, white, logdet, n, score_cov


@njit(cache=True)
def _score_update(C: np.ndarray, h: np.ndarray, ph: np.ndarray, sv: float, r: float, jrow: np.ndarray,
                  nx: int, u: np.ndarray, a: np.ndarray) -> None:
    """One scalar update of :func:`filter_pass`'s joint covariance ``C`` (na x na) of the filter's
    error ``e`` (the first ``nx``) and the score (the rest), for the measurement row ``h`` (nx,),
    ``ph = P h`` and innovation variance ``sv`` of the filter, noise variance ``r`` and the
    score's sensitivities ``jrow`` (na - nx,) to this whitened innovation: ``y <- y + u (dz -
    h^T e)`` with ``u = (ph / sv, jrow / sqrt(sv))`` and ``dz`` of variance ``r``. ``u``, ``a``:
    work arrays (na,)."""
    na = C.shape[0]
    w = 1.0 / math.sqrt(sv)
    for i in range(nx):
        u[i] = ph[i] / sv
    for i in range(nx, na):
        u[i] = jrow[i - nx] * w
    for i in range(na):
        s_ = 0.0
        for j in range(nx):
            s_ += C[i, j] * h[j]
        a[i] = s_
    c = r
    for j in range(nx):
        c += h[j] * a[j]
    for i in range(na):
        for j in range(i + 1):
            v = C[i, j] - u[i] * a[j] - a[i] * u[j] + c * u[i] * u[j]
            C[i, j] = v
            C[j, i] = v


@njit(cache=True)
def _scaled_cholesky_solve(S: np.ndarray, B: np.ndarray, X: np.ndarray, d: np.ndarray) -> bool:
    """X = B S^-1 for a symmetric positive definite S (m x m), B (r x m); S is overwritten.

    S is scaled to unit diagonal before the Cholesky factorisation (the states' variances span
    many decades). Returns False if S is not positive definite.
    """
    m = S.shape[0]
    for i in range(m):
        if not S[i, i] > 0.0:
            return False
        d[i] = math.sqrt(S[i, i])
    for i in range(m):
        for j in range(m):
            S[i, j] /= d[i] * d[j]
    for j in range(m):
        v = S[j, j]
        for k in range(j):
            v -= S[j, k] * S[j, k]
        if not v > 0.0:
            return False
        v = math.sqrt(v)
        S[j, j] = v
        for i in range(j + 1, m):
            w = S[i, j]
            for k in range(j):
                w -= S[i, k] * S[j, k]
            S[i, j] = w / v
    for r in range(B.shape[0]):  # x (D L L^T D) = b, row by row
        for i in range(m):
            w = B[r, i] / d[i]
            for k in range(i):
                w -= S[i, k] * X[r, k]
            X[r, i] = w / S[i, i]
        for i in range(m - 1, -1, -1):
            w = X[r, i]
            for k in range(i + 1, m):
                w -= S[k, i] * X[r, k]
            X[r, i] = w / S[i, i]
        for i in range(m):
            X[r, i] /= d[i]
    return True


@njit(cache=True, nogil=True)
def rts_pass(xs: np.ndarray, xps: np.ndarray, Ps: np.ndarray, Pps: np.ndarray,
             Phis: np.ndarray):  # noqa: ANN201
    """Rauch-Tung-Striebel backward pass over the stored output of :func:`filter_pass`.

    ``C_k = P_k Phi_k^T P_{k+1|k}^-1``, ``x_k^s = x_k + C_k (x_{k+1}^s - x_{k+1|k})``,
    ``P_k^s = P_k + C_k (P_{k+1}^s - P_{k+1|k}) C_k^T``, with ``Phi_k`` the identity outside the
    dynamic block.

    Returns
    -------
    xm : ndarray, shape (n, nx)
    Pm : ndarray, shape (n, nx, nx)
    k_fail : int
        The sample at which a prior covariance was not positive definite, or n.
    """
    n, nx = xs.shape
    nd = Phis.shape[1]
    xm = xs.copy()
    Pm = Ps.copy()
    B = np.empty((nx, nx))
    C = np.empty((nx, nx))
    S = np.empty((nx, nx))
    T = np.empty((nx, nx))
    U = np.empty((nx, nx))
    d = np.empty(nx)
    dxs = np.empty(nx)
    for k in range(n - 2, -1, -1):
        P = Ps[k]
        Phi = Phis[k]
        for i in range(nx):  # B = P Phi^T
            for j in range(nx):
                if j < nd:
                    s_ = 0.0
                    for m in range(nd):
                        s_ += P[i, m] * Phi[j, m]
                    B[i, j] = s_
                else:
                    B[i, j] = P[i, j]
        S[:, :] = Pps[k + 1]
        if not _scaled_cholesky_solve(S, B, C, d):
            return xm, Pm, k
        for i in range(nx):
            dxs[i] = xm[k + 1, i] - xps[k + 1, i]
        for i in range(nx):
            s_ = 0.0
            for j in range(nx):
                s_ += C[i, j] * dxs[j]
            xm[k, i] = xs[k, i] + s_
        for i in range(nx):
            for j in range(nx):
                T[i, j] = Pm[k + 1, i, j] - Pps[k + 1, i, j]
        _matmul(C, T, U)
        for i in range(nx):
            for j in range(i + 1):
                s_ = P[i, j]
                for m in range(nx):
                    s_ += U[i, m] * C[j, m]
                Pm[k, i, j] = s_
                Pm[k, j, i] = s_
    return xm, Pm, n

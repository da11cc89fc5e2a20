"""The compiled closed loop (numba): PID, effects and RK4 integration of the robot per sample.

This is the fast path of :func:`flexarm.simulate`. It evaluates, in scalar form, exactly the
formulas of :mod:`flexarm.dynamics`, :mod:`flexarm.effects` and the PID of
:mod:`flexarm.controller`; the readable NumPy reference loop in :mod:`flexarm.simulation`
composes those modules' functions, and the tests hold the two against each other to round-off.

Parameters reach the kernel packed in float arrays (:func:`pack_robot`, :func:`pack_effects`);
the row and slot names below are the single definition of that layout. Functions compile on
first call and are cached on disk (``cache=True``), so importing flexarm compiles nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .parameters import ControllerParameters, RobotParameters

# -- packed robot: rows of a (N_ROBOT, 2) array, one column per joint --------------------------
(ETA, JM, K_LOW, K_HIGH, PSI, K3, M0, D, F_D, F_C, MU_K, BETA, ALPHA, L, KP, KI, KD, ARM) = range(18)
N_ROBOT = 18
# Row ARM holds the arm constants in pairs: (a, b), then row ARM+1 (c, g m2 xi2), ARM+2 (g (m1 xi1 + m2 l1), 0).
N_ROBOT += 2

# -- packed effects: slots of a flat array -----------------------------------------------------
(
    RIPPLE_ON, A_C, C_RIP, PHI_C, A_T1, A_T2, A_T3, T_1, T_2, T_3, PHI_T1, PHI_T2, PHI_T3,
    RESOLVER_ON, A_R1, A_R2, PHI_R2,
    CHIRP_ON, A_MD1, A_MD2, F0, F1, T_END,
    FORCE_ON, FX, FZ, T_ON, T_OFF,
) = range(28)
N_EFFECTS = 28

#: Deflections beyond this are far outside any physical value (the nominal springs reach a
#: few mrad at full load; 0.1 rad would need ~1e5 N m): the run has diverged.
MAX_DEFLECTION = 0.1

# Status codes of closed_loop.
OK, NON_FINITE, DEFLECTION = 0, 1, 2


def pack_robot(robot: RobotParameters, gains: ControllerParameters | None = None) -> np.ndarray:
    """The robot and controller parameters in the kernel's layout (gains zero if None)."""
    p = np.zeros((N_ROBOT, 2))
    for row, name in (
        (ETA, "eta"), (JM, "jm"), (K_LOW, "k_low"), (K_HIGH, "k_high"), (PSI, "psi"), (D, "d"),
        (F_D, "f_d"), (F_C, "f_c"), (MU_K, "mu_k"), (BETA, "beta"), (ALPHA, "alpha"), (L, "l"),
    ):
        p[row] = getattr(robot, name)
    if gains is not None:
        p[KP], p[KI], p[KD] = gains.Kp, gains.Ki, gains.Kd
    p[K3] = (p[K_HIGH] - p[K_LOW]) / (3.0 * p[PSI] ** 2)
    p[M0] = p[K_LOW] * p[PSI] + p[K3] * p[PSI] ** 3
    (m1, m2), (xi1, xi2), (j1, j2), l1, g = robot.m, robot.xi, robot.j, robot.l[0], robot.g
    p[ARM] = (j1 + m1 * xi1**2 + j2 + m2 * (l1**2 + xi2**2), m2 * l1 * xi2)
    p[ARM + 1] = (j2 + m2 * xi2**2, g * m2 * xi2)
    p[ARM + 2] = (g * (m1 * xi1 + m2 * l1), 0.0)
    return p


def pack_effects(ripple, resolver, chirp, force, t_end: float) -> np.ndarray:  # noqa: ANN001
    """The effects (each an object of :mod:`flexarm.effects` or None) in the kernel's layout."""
    e = np.zeros(N_EFFECTS)
    if ripple is not None:
        e[RIPPLE_ON], e[A_C], e[C_RIP], e[PHI_C] = 1.0, ripple.A_c, ripple.C, ripple.phi_c
        e[A_T1 : A_T3 + 1], e[T_1 : T_3 + 1], e[PHI_T1 : PHI_T3 + 1] = ripple.A_t, ripple.T, ripple.phi_t
    if resolver is not None:
        e[RESOLVER_ON], e[A_R1], e[A_R2], e[PHI_R2] = 1.0, resolver.A_r1, resolver.A_r2, resolver.phi_r2
    if chirp is not None:
        e[CHIRP_ON], e[A_MD1], e[A_MD2], e[F0], e[F1] = 1.0, *chirp.A_md, chirp.f0, chirp.f1
        e[T_END] = t_end
    if force is not None:
        e[FORCE_ON] = 1.0
        e[FX], e[FZ] = force.A_F * math.cos(force.angle_F), force.A_F * math.sin(force.angle_F)
        e[T_ON], e[T_OFF] = force.t_on, force.t_off
    return e


@njit(cache=True, inline="always")
def spring(dq: float, p: np.ndarray, i: int) -> float:
    """tau_s of joint i (dynamics.tau_s)."""
    a = abs(dq)
    if a <= p[PSI, i]:
        return p[K_LOW, i] * dq + p[K3, i] * dq * dq * dq
    return math.copysign(p[M0, i] + p[K_HIGH, i] * (a - p[PSI, i]), dq)


@njit(cache=True, inline="always")
def _sech(x: float) -> float:
    e = math.exp(-abs(x))
    return 2.0 * e / (1.0 + e * e)


@njit(cache=True, inline="always")
def friction(qm_dot: float, p: np.ndarray, i: int) -> float:
    """f_m of joint i, arm side (dynamics.motor_friction)."""
    mu = p[MU_K, i]
    return p[ETA, i] * (
        p[F_D, i] * qm_dot
        + p[F_C, i] * (mu + (1.0 - mu) * _sech(p[BETA, i] * qm_dot)) * math.tanh(p[ALPHA, i] * qm_dot)
    )


@njit(cache=True, inline="always")
def ripple_torque(qm: float, tau_m: float, e: np.ndarray) -> float:
    """TorqueRipple.torque."""
    return (
        e[A_C] * math.sin(e[C_RIP] * qm + e[PHI_C]) * tau_m
        + e[A_T1] * math.sin(e[T_1] * qm + e[PHI_T1])
        + e[A_T2] * math.sin(e[T_2] * qm + e[PHI_T2])
        + e[A_T3] * math.sin(e[T_3] * qm + e[PHI_T3])
    )


@njit(cache=True, inline="always")
def applied_torque(qm: float, tau_m: float, t: float, i: int, e: np.ndarray) -> float:
    """u_m = tau_m + ripple + chirp for joint i."""
    u = tau_m
    if e[RIPPLE_ON] != 0.0:
        u += ripple_torque(qm, tau_m, e)
    if e[CHIRP_ON] != 0.0:
        phase = 2.0 * math.pi * (e[F0] * t + (e[F1] - e[F0]) * t * t / (2.0 * e[T_END]))
        u += e[A_MD1 + i] * math.sin(phase)
    return u


@njit(cache=True, inline="always")
def force_active(t: float, e: np.ndarray) -> bool:
    """Whether the tcp force acts at time t (TcpForce.force)."""
    return e[FORCE_ON] != 0.0 and e[T_ON] <= t < e[T_OFF]


@njit(cache=True)
def rhs(x: np.ndarray, tau_m: np.ndarray, t: float, force: bool, p: np.ndarray, e: np.ndarray,
        out: np.ndarray) -> None:
    """x' for the state x = (q, q') under held commanded torques tau_m at time t.

    ``force`` says whether the tcp force acts; the integrator decides it once per step, from
    the step's midpoint, and splits steps at the switching times, so that no RK4 stage sees a
    force that is switched within its step.
    """
    qa1, qa2 = x[0], x[1]
    w1, w2, w3, w4 = x[4], x[5], x[6], x[7]
    s2, c2 = math.sin(qa2), math.cos(qa2)
    s1 = math.sin(qa1)
    q12 = qa1 + qa2
    s12, c12 = math.sin(q12), math.cos(q12)
    a, b, c = p[ARM, 0], p[ARM, 1], p[ARM + 1, 0]
    m11 = a - 2.0 * b * s2
    m12 = c - b * s2
    dq1, dq2 = qa1 - x[2], qa2 - x[3]
    ts1, ts2 = spring(dq1, p, 0), spring(dq2, p, 1)
    dd1, dd2 = p[D, 0] * (w1 - w3), p[D, 1] * (w2 - w4)
    r1 = b * (2.0 * w1 * w2 + w2 * w2) * c2 + p[ARM + 2, 0] * s1 + p[ARM + 1, 1] * c12 - ts1 - dd1
    r2 = -b * w1 * w1 * c2 + p[ARM + 1, 1] * c12 - ts2 - dd2
    if force:
        l1, l2 = p[L, 0], p[L, 1]
        fx, fz = e[FX], e[FZ]
        # Q_ext = J^T F
        r1 += (l1 * math.cos(qa1) - l2 * s12) * fx + (-l1 * s1 - l2 * c12) * fz
        r2 += -l2 * s12 * fx - l2 * c12 * fz
    det = m11 * c - m12 * m12
    out[0], out[1], out[2], out[3] = w1, w2, w3, w4
    out[4] = (c * r1 - m12 * r2) / det
    out[5] = (m11 * r2 - m12 * r1) / det
    for i in range(2):
        eta = p[ETA, i]
        qm = eta * x[2 + i]
        qm_dot = eta * x[6 + i]
        um = applied_torque(qm, tau_m[i], t, i, e)
        tsi = ts1 if i == 0 else ts2
        ddi = dd1 if i == 0 else dd2
        out[6 + i] = (tsi + ddi - friction(qm_dot, p, i) + eta * um) / (p[JM, i] * eta * eta)


@njit(cache=True)
def rk4_step(x: np.ndarray, tau_m: np.ndarray, t: float, h: float, p: np.ndarray, e: np.ndarray,
             k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray, xs: np.ndarray) -> None:
    """One classical RK4 step of length h from time t, x advanced in place."""
    force = force_active(t + 0.5 * h, e)
    rhs(x, tau_m, t, force, p, e, k1)
    for j in range(8):
        xs[j] = x[j] + 0.5 * h * k1[j]
    rhs(xs, tau_m, t + 0.5 * h, force, p, e, k2)
    for j in range(8):
        xs[j] = x[j] + 0.5 * h * k2[j]
    rhs(xs, tau_m, t + 0.5 * h, force, p, e, k3)
    for j in range(8):
        xs[j] = x[j] + h * k3[j]
    rhs(xs, tau_m, t + h, force, p, e, k4)
    for j in range(8):
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True)
def rk4_interval(x: np.ndarray, tau_m: np.ndarray, t0: float, ts: float, n_sub: int,
                 p: np.ndarray, e: np.ndarray, k1: np.ndarray, k2: np.ndarray, k3: np.ndarray,
                 k4: np.ndarray, xs: np.ndarray) -> None:
    """Advance x in place over one sample period with n_sub RK4 steps (split at force switches)."""
    h = ts / n_sub
    for s in range(n_sub):
        t = t0 + s * h
        t_end = t + h
        if e[FORCE_ON] != 0.0:
            for switch in (e[T_ON], e[T_OFF]):
                if t < switch < t_end:
                    rk4_step(x, tau_m, t, switch - t, p, e, k1, k2, k3, k4, xs)
                    t = switch
        rk4_step(x, tau_m, t, t_end - t, p, e, k1, k2, k3, k4, xs)


@njit(cache=True)
def closed_loop(p: np.ndarray, e: np.ndarray, qm_ref: np.ndarray, tau_ffw: np.ndarray,
                qm_noise: np.ndarray, x0: np.ndarray, ts: float, n_sub: int):  # noqa: ANN201
    """Run the sampled closed loop over all samples.

    Returns
    -------
    out : ndarray, shape (7, n, 2)
        qa, qa_dot, qa_ddot, qm, qm_meas, tau_m, u_m at every sample.
    status : int
        OK, NON_FINITE or DEFLECTION.
    k_fail : int
        The sample at which the run stopped (n if it completed).
    x : ndarray, shape (8,)
        The state at k_fail.
    """
    n = qm_ref.shape[0]
    out = np.zeros((7, n, 2))
    x = x0.copy()
    xd = np.empty(8)
    k1, k2, k3, k4, xs = np.empty(8), np.empty(8), np.empty(8), np.empty(8), np.empty(8)
    tau_m = np.zeros(2)
    e_sum = np.zeros(2)
    e_prev = np.zeros(2)
    for k in range(n):
        t = k * ts
        for i in range(2):
            dq = x[i] - x[2 + i]
            if not (math.isfinite(x[i]) and math.isfinite(x[2 + i])
                    and math.isfinite(x[4 + i]) and math.isfinite(x[6 + i])):
                return out, NON_FINITE, k, x
            if abs(dq) > MAX_DEFLECTION:
                return out, DEFLECTION, k, x
        for i in range(2):
            qm = p[ETA, i] * x[2 + i]
            meas = qm + qm_noise[k, i]
            if e[RESOLVER_ON] != 0.0:
                meas += e[A_R1] * math.sin(qm) + e[A_R2] * math.sin(2.0 * qm + e[PHI_R2])
            err = qm_ref[k, i] - meas
            if k == 0:
                e_prev[i] = err
            e_sum[i] += err
            tau_m[i] = (tau_ffw[k, i] + p[KP, i] * err + p[KI, i] * e_sum[i] * ts
                        + p[KD, i] * (err - e_prev[i]) / ts)
            e_prev[i] = err
            out[3, k, i] = qm
            out[4, k, i] = meas
            out[5, k, i] = tau_m[i]
            out[6, k, i] = applied_torque(qm, tau_m[i], t, i, e)
        rhs(x, tau_m, t, force_active(t, e), p, e, xd)
        for i in range(2):
            out[0, k, i] = x[i]
            out[1, k, i] = x[4 + i]
            out[2, k, i] = xd[4 + i]
        if k + 1 < n:
            rk4_interval(x, tau_m, t, ts, n_sub, p, e, k1, k2, k3, k4, xs)
    return out, OK, n, x


@njit(cache=True)
def deflection_ode(tau: np.ndarray, tau_dot: np.ndarray, dq0: np.ndarray, p: np.ndarray,
                   ts: float, n_sub: int):  # noqa: ANN201
    """Integrate the feed-forward's deflection ODE ``d dq' = -tau_arm - tau_s(dq)`` per damped joint.

    ``tau_arm`` between samples is the cubic Hermite interpolant of its values and rates at the
    samples (exact to O(h^4)); each sample period takes ``n_sub`` RK4 steps.

    Returns
    -------
    dq, dq_dot : ndarray, shape (n, 2)
    """
    n = tau.shape[0]
    dq = np.empty((n, 2))
    dq_dot = np.empty((n, 2))
    h = ts / n_sub
    dq[:] = 0.0
    dq_dot[:] = 0.0
    for i in range(2):
        d = p[D, i]
        if d <= 0.0:  # undamped: the algebraic inverse applies (feedforward.py)
            continue
        y = dq0[i]
        dq[0, i] = y
        dq_dot[0, i] = (-tau[0, i] - spring(y, p, i)) / d
        for k in range(n - 1):
            y0, y1 = tau[k, i], tau[k + 1, i]
            m0, m1 = tau_dot[k, i] * ts, tau_dot[k + 1, i] * ts
            for s in range(n_sub):
                # stage times as fractions of the sample period
                u0 = s / n_sub
                um = (s + 0.5) / n_sub
                u1 = (s + 1.0) / n_sub
                f0 = _hermite(y0, y1, m0, m1, u0)
                fm = _hermite(y0, y1, m0, m1, um)
                f1 = _hermite(y0, y1, m0, m1, u1)
                g1 = (-f0 - spring(y, p, i)) / d
                g2 = (-fm - spring(y + 0.5 * h * g1, p, i)) / d
                g3 = (-fm - spring(y + 0.5 * h * g2, p, i)) / d
                g4 = (-f1 - spring(y + h * g3, p, i)) / d
                y += h / 6.0 * (g1 + 2.0 * g2 + 2.0 * g3 + g4)
            dq[k + 1, i] = y
            dq_dot[k + 1, i] = (-tau[k + 1, i] - spring(y, p, i)) / d
    return dq, dq_dot


@njit(cache=True, inline="always")
def _hermite(y0: float, y1: float, m0: float, m1: float, u: float) -> float:
    u2 = u * u
    u3 = u2 * u
    return ((2 * u3 - 3 * u2 + 1) * y0 + (u3 - 2 * u2 + u) * m0
            + (-2 * u3 + 3 * u2) * y1 + (u3 - u2) * m1)

/* The plant's terms: the effects (torque ripple, resolver ripple, chirp, tcp force), the
 * rotation of sines and cosines within an RK4 step, and the two-link right-hand side
 * (flexarm.dynamics, flexarm.effects: the same formulas in scalar form). */
#include <math.h>
#include "flexarm.h"
#include "model.h"

/* sin and cos of x + a from those of x and a */
static inline void times(double *s, double *c, double sa, double ca)
{
    double s0 = *s, c0 = *c;
    *s = s0 * ca + c0 * sa;
    *c = c0 * ca - s0 * sa;
}

/* sin and cos of m th for an integer m (as float), |m| <= 15, from those of th, 2 th, 4 th, 8 th */
static inline void harmonic(double m, const double *sn, const double *cn, double *s_out, double *c_out)
{
    int64_t n = (int64_t)fabs(m);
    double s = 0.0, c = 1.0;
    if (n & 1) {
        s = sn[0];
        c = cn[0];
    }
    if (n & 2)
        times(&s, &c, sn[1], cn[1]);
    if (n & 4)
        times(&s, &c, sn[2], cn[2]);
    if (n & 8)
        times(&s, &c, sn[3], cn[3]);
    *s_out = m < 0.0 ? -s : s;
    *c_out = c;
}

/* TorqueRipple.torque at the motor angle qm. Packed as harmonics: from s1, c1 = sin, cos of
 * the base angle RIPPLE_BASE * qm (fl_angles) by multiple-angle identities; otherwise term by
 * term from qm. */
double fl_ripple_torque(double qm, double s1, double c1, double tau_m, const double *e)
{
    if (e[RIPPLE_HARMONIC] != 0.0) {
        double sn[4], cn[4], sc, cc, sa, ca, sb, cb, sd, cd;
        sn[0] = s1;
        cn[0] = c1;
        for (int j = 1; j < 4; j++) { /* double-angle identities */
            sn[j] = 2.0 * sn[j - 1] * cn[j - 1];
            cn[j] = (cn[j - 1] - sn[j - 1]) * (cn[j - 1] + sn[j - 1]);
        }
        harmonic(e[N_C], sn, cn, &sc, &cc);
        harmonic(e[N_T1], sn, cn, &sa, &ca);
        harmonic(e[N_T2], sn, cn, &sb, &cb);
        harmonic(e[N_T3], sn, cn, &sd, &cd);
        return ((e[W_SIN_C] * sc + e[W_COS_C] * cc) * tau_m
                + e[W_SIN_T1] * sa + e[W_COS_T1] * ca
                + e[W_SIN_T2] * sb + e[W_COS_T2] * cb
                + e[W_SIN_T3] * sd + e[W_COS_T3] * cd);
    }
    return (e[A_C] * sin(e[C_RIP] * qm + e[PHI_C]) * tau_m
            + e[A_T1] * sin(e[T_1] * qm + e[PHI_T1])
            + e[A_T2] * sin(e[T_2] * qm + e[PHI_T2])
            + e[A_T3] * sin(e[T_3] * qm + e[PHI_T3]));
}

/* ResolverRipple.error, sin(2 qm + phi) from sin/cos of qm */
double fl_resolver_error(double qm, const double *e)
{
    double s = sin(qm), c = cos(qm);
    double s2 = 2.0 * s * c, c2 = (c - s) * (c + s);
    return e[A_R1] * s + e[A_R2] * (s2 * e[COS_PHI_R2] + c2 * e[SIN_PHI_R2]);
}

/* sin of the chirp's phase at time t (MotorChirp.torque / A_md); 0 when off */
double fl_chirp_sine(double t, const double *e)
{
    if (e[CHIRP_ON] == 0.0)
        return 0.0;
    return sin(2.0 * M_PI * (e[F0] * t + (e[F1] - e[F0]) * t * t / (2.0 * e[T_END])));
}

double fl_applied_parts(double qm, double s_base, double c_base, double tau_m, double chirp, double a_md,
                        const double *e, double *ripple, double *disturbance)
{
    double u = tau_m, r = 0.0, d = 0.0;
    if (e[RIPPLE_ON] != 0.0) {
        r = fl_ripple_torque(qm, s_base, c_base, tau_m, e);
        u += r;
    }
    if (e[CHIRP_ON] != 0.0) {
        d = a_md * chirp;
        u += d;
    }
    if (ripple)
        *ripple = r;
    if (disturbance)
        *disturbance = d;
    return u;
}

/* whether the tcp force acts at time t (TcpForce.force) */
int fl_force_active(double t, const double *e)
{
    return e[FORCE_ON] != 0.0 && e[T_ON] <= t && t < e[T_OFF];
}

/* Angle changes within an RK4 step up to this [rad] take their sines and cosines from the
 * step's start by the angle-sum identities with a Taylor series of the change (next terms
 * below 1e-18, so exact to round-off); larger ones call sin and cos. A motor at 500 rad/s
 * turns the ripple's base angle (3 qm) by 0.5 rad in a step of 1/3 ms. */
#define ROTATION_MAX 0.5
/* Below these [rad] the rotation's series stop at d^5 and d^4, or at d^9 and d^8 (next terms
 * below 1e-18 and 3e-20). */
#define SMALL_ANGLE 3e-3
#define MEDIUM_ANGLE 0.05

/* sin and cos of a + d from s = sin a, c = cos a, for |d| <= ROTATION_MAX (angle-sum identities) */
void fl_rotated(double s, double c, double d, double *s_out, double *c_out)
{
    double d2 = d * d, a = fabs(d), sin_d, cos_d1; /* cos_d1 = cos d - 1 */
    if (a <= SMALL_ANGLE) {
        sin_d = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)));
        cos_d1 = -0.5 * d2 * (1.0 - d2 * (1.0 / 12.0));
    } else if (a <= MEDIUM_ANGLE) {
        sin_d = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0) * (
            1.0 - d2 * (1.0 / 72.0)))));
        cos_d1 = -0.5 * d2 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0))));
    } else { /* to d^15 and d^14 (next terms: 2e-20 and 7e-19 at 0.5 rad) */
        sin_d = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0) * (
            1.0 - d2 * (1.0 / 72.0) * (1.0 - d2 * (1.0 / 110.0) * (1.0 - d2 * (1.0 / 156.0) * (
                1.0 - d2 * (1.0 / 210.0))))))));
        cos_d1 = -0.5 * d2 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0) * (
            1.0 - d2 * (1.0 / 90.0) * (1.0 - d2 * (1.0 / 132.0) * (1.0 - d2 * (1.0 / 182.0)))))));
    }
    *s_out = s + (s * cos_d1 + c * sin_d);
    *c_out = c + (c * cos_d1 - s * sin_d);
}

/* sin and cos of th, from those of a nearby th0 when |th - th0| <= ROTATION_MAX */
static inline void sin_cos_near(double th, double th0, double s0, double c0, double *s, double *c)
{
    double d = th - th0;
    if (fabs(d) <= ROTATION_MAX) {
        fl_rotated(s0, c0, d, s, c);
    } else {
        *s = sin(th);
        *c = cos(th);
    }
}

/* The angles of the state x the right-hand side needs, with their sines and cosines, into a
 * (N_ANGLES): the arm angles, and the ripple's base angles th_i = RIPPLE_BASE * eta_i * x[2 + i]
 * when it is packed as harmonics (else 0). */
void fl_angles(const double *x, const double *p, const double *e, double *a)
{
    double th1 = 0.0, th2 = 0.0, s3 = 0.0, s4 = 0.0, c3 = 1.0, c4 = 1.0;
    if (e[RIPPLE_HARMONIC] != 0.0) {
        th1 = e[RIPPLE_BASE] * (FL_AT(p, ETA, 0) * x[2]);
        th2 = e[RIPPLE_BASE] * (FL_AT(p, ETA, 1) * x[3]);
        s3 = sin(th1);
        c3 = cos(th1);
        s4 = sin(th2);
        c4 = cos(th2);
    }
    a[0] = x[0];
    a[1] = sin(x[0]);
    a[2] = cos(x[0]);
    a[3] = x[1];
    a[4] = sin(x[1]);
    a[5] = cos(x[1]);
    a[6] = th1, a[7] = s3, a[8] = c3;
    a[9] = th2, a[10] = s4, a[11] = c4;
}

/* fl_angles of xs from those of a nearby state (a0), by rotation */
void fl_angles_near(const double *xs, const double *a0, const double *p, const double *e, double *a)
{
    double th1 = 0.0, th2 = 0.0, s3 = 0.0, s4 = 0.0, c3 = 1.0, c4 = 1.0;
    a[0] = xs[0];
    sin_cos_near(xs[0], a0[0], a0[1], a0[2], &a[1], &a[2]);
    a[3] = xs[1];
    sin_cos_near(xs[1], a0[3], a0[4], a0[5], &a[4], &a[5]);
    if (e[RIPPLE_HARMONIC] != 0.0) {
        th1 = e[RIPPLE_BASE] * (FL_AT(p, ETA, 0) * xs[2]);
        th2 = e[RIPPLE_BASE] * (FL_AT(p, ETA, 1) * xs[3]);
        sin_cos_near(th1, a0[6], a0[7], a0[8], &s3, &c3);
        sin_cos_near(th2, a0[9], a0[10], a0[11], &s4, &c4);
    }
    a[6] = th1, a[7] = s3, a[8] = c3;
    a[9] = th2, a[10] = s4, a[11] = c4;
}

/* x' (8) of the state x = (q, q') under the commanded torques u1, u2 and the chirp's sine,
 * the tcp force acting if force; trig = fl_angles of x. */
void fl_rhs(const double *x, const double *trig, double u1, double u2, double chirp, int force,
            const double *p, const double *e, double *xd)
{
    double qa1 = x[0], qa2 = x[1];
    double w1 = x[4], w2 = x[5], w3 = x[6], w4 = x[7];
    double s1 = trig[1], c1 = trig[2], s2 = trig[4], c2 = trig[5];
    double s12 = s1 * c2 + c1 * s2, c12 = c1 * c2 - s1 * s2;
    double a = FL_AT(p, ARM, 0), b = FL_AT(p, ARM, 1), c = FL_AT(p, ARM + 1, 0);
    double m11 = a - 2.0 * b * s2;
    double m12 = c - b * s2;
    double ts1 = fl_spring(qa1 - x[2], p, 0), ts2 = fl_spring(qa2 - x[3], p, 1);
    double dd1 = FL_AT(p, D, 0) * (w1 - w3), dd2 = FL_AT(p, D, 1) * (w2 - w4);
    double g2 = FL_AT(p, ARM + 1, 1);
    double r1 = b * (2.0 * w1 * w2 + w2 * w2) * c2 + FL_AT(p, ARM + 2, 0) * s1 + g2 * c12 - ts1 - dd1;
    double r2 = -b * w1 * w1 * c2 + g2 * c12 - ts2 - dd2;
    if (force) {
        double l1 = FL_AT(p, L, 0), l2 = FL_AT(p, L, 1), fx = e[FX], fz = e[FZ];
        /* Q_ext = J^T F */
        r1 += (l1 * c1 - l2 * s12) * fx + (-l1 * s1 - l2 * c12) * fz;
        r2 += -l2 * s12 * fx - l2 * c12 * fz;
    }
    double inv_det = 1.0 / (m11 * c - m12 * m12);
    double eta1 = FL_AT(p, ETA, 0), eta2 = FL_AT(p, ETA, 1);
    double um1 = fl_applied_parts(eta1 * x[2], trig[7], trig[8], u1, chirp, e[A_MD1], e, 0, 0);
    double um2 = fl_applied_parts(eta2 * x[3], trig[10], trig[11], u2, chirp, e[A_MD2], e, 0, 0);
    xd[0] = w1;
    xd[1] = w2;
    xd[2] = w3;
    xd[3] = w4;
    xd[4] = (c * r1 - m12 * r2) * inv_det;
    xd[5] = (m11 * r2 - m12 * r1) * inv_det;
    xd[6] = (ts1 + dd1 - fl_friction(eta1 * w3, p, 0) + eta1 * um1) * FL_AT(p, INV_INERTIA, 0);
    xd[7] = (ts2 + dd2 - fl_friction(eta2 * w4, p, 1) + eta2 * um2) * FL_AT(p, INV_INERTIA, 1);
}

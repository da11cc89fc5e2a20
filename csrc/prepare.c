/* The preparation's passes: the Taylor coefficients of the path's inverse kinematics, the arm
 * torque's derivatives, the motor reference and feed-forward torque, the path's time law and
 * line segments (flexarm.paths), and the Taylor-jet helpers of flexarm._jet. */
#include <math.h>
#include <stdlib.h>
#include "flexarm.h"
#include "model.h"

/* Python's max(a, b) and min(a, b): the first unless the second is larger (smaller) */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }

/* Taylor coefficients qa (n, 2, order + 1) of the arm angles from those of the tcp path P
 * (the same shape), flexarm._kernel.inverse_kinematics_taylor: order 0 is kinematics.inverse
 * (its operations in its order) after the annulus check, then order by order the k-th
 * coefficient of the forward kinematics solved for qa_k. unreachable, singular: the first
 * point refused (-1 for none); wraps: whether an angle steps by pi or more between samples. */
void fl_inverse_kinematics_taylor(const double *P, int64_t n, int64_t order, double l1, double l2, double sign,
                                  double min_manipulability, double *qa, int64_t *unreachable,
                                  int64_t *singular, int *wraps)
{
    int64_t K1 = order + 1;
    /* Taylor coefficients (order first) of q1 and q12, and of their sin, cos; 1 / k */
    double *work = calloc((size_t)(7 * K1), sizeof(double));
    double *u = work, *s = work + 2 * K1, *c = work + 4 * K1, *inv_k = work + 6 * K1;
#define U(k, j) u[2 * (k) + (j)]
#define S(k, j) s[2 * (k) + (j)]
#define C(k, j) c[2 * (k) + (j)]
#define PP(i, a, k) P[((i) * 2 + (a)) * K1 + (k)]
#define QA_(i, a, k) qa[((i) * 2 + (a)) * K1 + (k)]
    *unreachable = *singular = -1;
    *wraps = 0;
    for (int64_t k = 1; k <= order; k++)
        inv_k[k] = 1.0 / (double)k;
    double inner = fabs(l1 - l2), outer = l1 + l2;
    for (int64_t i = 0; i < n; i++) {
        double x = PP(i, 0, 0), z = PP(i, 1, 0);
        double lp2 = x * x + z * z;
        if (!(isfinite(lp2) && lp2 <= outer * outer && lp2 >= inner * inner && lp2 > 0)) {
            *unreachable = i;
            break;
        }
        double lp = sqrt(lp2);
        double s2 = py_min(py_max((l1 * l1 + l2 * l2 - lp2) / (2.0 * l1 * l2), -1.0), 1.0);
        double c2 = sign * sqrt(1.0 - s2 * s2);
        if (fabs(c2) < min_manipulability) {
            *singular = i;
            break;
        }
        double cg = py_min(py_max((l1 * l1 + lp2 - l2 * l2) / (2.0 * l1 * lp), -1.0), 1.0);
        double sg = sign * sqrt(1.0 - cg * cg);
        double q1 = M_PI / 2 - atan2(sg, cg) - atan2(z, x);
        double q2 = atan2(s2, c2);
        if (i > 0) {
            *wraps = *wraps || fabs(q1 - QA_(i - 1, 0, 0)) >= M_PI || fabs(q2 - QA_(i - 1, 1, 0)) >= M_PI;
            q1 = q1 + 0.0;
            q2 = q2 + 0.0;
        }
        QA_(i, 0, 0) = q1;
        QA_(i, 1, 0) = q2;
        S(0, 0) = (cg * x - sg * z) / lp;
        C(0, 0) = (sg * x + cg * z) / lp;
        S(0, 1) = S(0, 0) * c2 + C(0, 0) * s2;
        C(0, 1) = C(0, 0) * c2 - S(0, 0) * s2;
        double inv_det = 1.0 / (-l1 * l2 * c2);
        for (int64_t k = 1; k <= order; k++) {
            double ps0 = 0.0, ps1 = 0.0, pc0 = 0.0, pc1 = 0.0; /* the recurrences' terms of the lower orders */
            for (int64_t j = 1; j < k; j++) {
                double fj = (double)j;
                ps0 += fj * U(j, 0) * C(k - j, 0);
                ps1 += fj * U(j, 1) * C(k - j, 1);
                pc0 -= fj * U(j, 0) * S(k - j, 0);
                pc1 -= fj * U(j, 1) * S(k - j, 1);
            }
            ps0 = ps0 * inv_k[k];
            ps1 = ps1 * inv_k[k];
            pc0 = pc0 * inv_k[k];
            pc1 = pc1 * inv_k[k];
            double bx = PP(i, 0, k) - (l1 * ps0 + l2 * pc1);
            double bz = PP(i, 1, k) - (l1 * pc0 - l2 * ps1);
            double u1 = (-l2 * C(0, 1) * bx + l2 * S(0, 1) * bz) * inv_det;
            double u12 = (l1 * S(0, 0) * bx + l1 * C(0, 0) * bz) * inv_det;
            U(k, 0) = u1;
            U(k, 1) = u12;
            S(k, 0) = u1 * C(0, 0) + ps0;
            C(k, 0) = -u1 * S(0, 0) + pc0;
            S(k, 1) = u12 * C(0, 1) + ps1;
            C(k, 1) = -u12 * S(0, 1) + pc1;
            QA_(i, 0, k) = u1;
            QA_(i, 1, k) = u12 - u1;
        }
    }
#undef U
#undef S
#undef C
#undef PP
#undef QA_
    free(work);
}

/* Steps 3 and 4 of the feed-forward: qm_ref = eta (qa - dq), qm_ref' = eta (qa' - dq') and
 * tau_ffw = jm eta (qa'' - dq'') + tau_arm / eta + f_m(qm_ref') / eta per sample and joint, with
 * NumPy's operations in NumPy's order. qa (>= 3, n, 2), dq (3, n, 2), tau_arm (n, 2). */
void fl_motor_reference(const double *qa, const double *dq, const double *tau_arm, int64_t n, const double *p,
                        double *qm_ref, double *qm_ref_dot, double *tau_ffw)
{
    for (int i = 0; i < 2; i++) {
        double eta = FL_AT(p, ETA, i);
        double jm_eta = FL_AT(p, JM, i) * eta;
        for (int64_t k = 0; k < n; k++) {
            int64_t j = 2 * k + i;
            qm_ref[j] = eta * (qa[j] - dq[j]);
            double rate = eta * (qa[2 * n + j] - dq[2 * n + j]);
            qm_ref_dot[j] = rate;
            tau_ffw[j] = (jm_eta * (qa[4 * n + j] - dq[4 * n + j]) + tau_arm[j] / eta + fl_friction(rate, p, i) / eta);
        }
    }
}

/* second-order Taylor polynomials (c0, c1, c2): the arm torque's derivatives */
typedef struct {
    double c[3];
} poly2;

/* product of two second-order Taylor polynomials, truncated */
static inline poly2 mul2(poly2 x, poly2 y)
{
    poly2 r = {{x.c[0] * y.c[0], x.c[0] * y.c[1] + x.c[1] * y.c[0], x.c[0] * y.c[2] + x.c[1] * y.c[1] + x.c[2] * y.c[0]}};
    return r;
}

/* sin and cos of a second-order Taylor polynomial (the recurrences of Jet.sin_cos) */
static inline void sin_cos2(poly2 u, poly2 *s, poly2 *c)
{
    double s0 = sin(u.c[0]), c0 = cos(u.c[0]);
    double s1 = u.c[1] * c0, c1 = -u.c[1] * s0;
    double s2 = (u.c[1] * c1 + 2.0 * u.c[2] * c0) / 2.0;
    double c2 = -(u.c[1] * s1 + 2.0 * u.c[2] * s0) / 2.0;
    s->c[0] = s0, s->c[1] = s1, s->c[2] = s2;
    c->c[0] = c0, c->c[1] = c1, c->c[2] = c2;
}

static inline poly2 at_k(const double *qa, int64_t n, int d, int64_t k, int i)
{
    poly2 r = {{qa[(d * n + k) * 2 + i], qa[((d + 1) * n + k) * 2 + i], qa[((d + 2) * n + k) * 2 + i] / 2.0}};
    return r;
}

static inline poly2 lin2(double a, poly2 x, poly2 y)
{
    poly2 r = {{a * x.c[0] + y.c[0], a * x.c[1] + y.c[1], a * x.c[2] + y.c[2]}};
    return r;
}

/* The rigid-arm torque along a reference and its first two time derivatives into out (3, n, 2)
 * (dynamics.arm_torque on second-order Taylor polynomials of qa, qa', qa''); qa (>= 5, n, 2). */
void fl_arm_torque_derivatives(const double *qa, int64_t n, const double *p, double *out)
{
    double a = FL_AT(p, ARM, 0), b = FL_AT(p, ARM, 1), c = FL_AT(p, ARM + 1, 0);
    double g1c = FL_AT(p, ARM + 2, 0), g2c = FL_AT(p, ARM + 1, 1);
    for (int64_t k = 0; k < n; k++) {
        poly2 q1 = at_k(qa, n, 0, k, 0), q2 = at_k(qa, n, 0, k, 1);
        poly2 w1 = at_k(qa, n, 1, k, 0), w2 = at_k(qa, n, 1, k, 1);
        poly2 a1 = at_k(qa, n, 2, k, 0), a2 = at_k(qa, n, 2, k, 1);
        poly2 s1, c1, s2, c2, s12, c12;
        poly2 q12 = {{q1.c[0] + q2.c[0], q1.c[1] + q2.c[1], q1.c[2] + q2.c[2]}};
        sin_cos2(q1, &s1, &c1);
        sin_cos2(q2, &s2, &c2);
        sin_cos2(q12, &s12, &c12);
        poly2 ww = mul2(w1, w2), w22 = mul2(w2, w2), w11 = mul2(w1, w1);
        poly2 s2a = mul2(s2, lin2(2.0, a1, a2));
        poly2 c_1 = mul2(lin2(2.0, ww, w22), c2);
        poly2 c_2 = mul2(w11, c2);
        poly2 s2a1 = mul2(s2, a1);
        for (int j = 0; j < 3; j++) {
            double t1 = a * a1.c[j] + c * a2.c[j] - b * s2a.c[j] - b * c_1.c[j] - (g1c * s1.c[j] + g2c * c12.c[j]);
            double t2 = c * (a1.c[j] + a2.c[j]) - b * s2a1.c[j] + b * c_2.c[j] - g2c * c12.c[j];
            double scale = j == 2 ? 2.0 : 1.0; /* j! to derivatives */
            out[(j * n + k) * 2] = t1 * scale;
            out[(j * n + k) * 2 + 1] = t2 * scale;
        }
    }
}

/* d^k s / dt^k, k = 0..FL_LAW_ORDER, at the normalised time tau (clipped to [0, 1]) into s:
 * Horner in tau, the five derivatives side by side (independent chains); law (5, n_coef) the
 * k-th derivative's coefficients in row k (increasing powers), duration_powers duration ** k. */
static inline void law_at(double tau, const double *law, int64_t n_coef, const double *duration_powers, double *s)
{
    if (tau < 0.0)
        tau = 0.0;
    else if (tau > 1.0)
        tau = 1.0;
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0, s4 = 0.0;
    for (int64_t j = n_coef - 1; j >= 0; j--) {
        s0 = s0 * tau + law[j];
        s1 = s1 * tau + law[n_coef + j];
        s2 = s2 * tau + law[2 * n_coef + j];
        s3 = s3 * tau + law[3 * n_coef + j];
        s4 = s4 * tau + law[4 * n_coef + j];
    }
    s[0] = s0 / duration_powers[0];
    s[1] = s1 / duration_powers[1];
    s[2] = s2 / duration_powers[2];
    s[3] = s3 / duration_powers[3];
    s[4] = s4 / duration_powers[4];
}

/* paths.time_law into out (FL_LAW_ORDER + 1, n) */
void fl_time_law(const double *tau, int64_t n, const double *law, int64_t n_coef, const double *duration_powers,
                 double *out)
{
    double s[FL_LAW_ORDER + 1];
    for (int64_t i = 0; i < n; i++) {
        law_at(tau[i], law, n_coef, duration_powers, s);
        for (int k = 0; k <= FL_LAW_ORDER; k++)
            out[k * n + i] = s[k];
    }
}

/* paths._Line.jet's coefficients at the sample times t (n) of a segment from t0 [s] between
 * the points a, b [m] into out (n, 2, FL_LAW_ORDER + 1): the same operations in the same order */
void fl_line_coefficients(const double *t, int64_t n, double t0, double duration, const double *a, const double *b,
                          const double *law, int64_t n_coef, const double *duration_powers,
                          const double *inv_factorial, double *out)
{
    double s[FL_LAW_ORDER + 1];
    for (int64_t i = 0; i < n; i++) {
        law_at((t[i] - t0) / duration, law, n_coef, duration_powers, s);
        for (int k = 0; k <= FL_LAW_ORDER; k++) {
            for (int axis = 0; axis < 2; axis++) {
                double d = s[k] * (b[axis] - a[axis]);
                if (k == 0)
                    d += a[axis];
                out[(i * 2 + axis) * (FL_LAW_ORDER + 1) + k] = d * inv_factorial[k];
            }
        }
    }
}

/* out[k, e] = c[e, k] * k!: derivatives (n orders of m rows) from Taylor coefficients c (m, n) */
void fl_jet_derivatives(const double *c, int64_t m, int64_t n, const double *factorials, double *out)
{
    for (int64_t e = 0; e < m; e++)
        for (int64_t k = 0; k < n; k++)
            out[k * m + e] = c[e * n + k] * factorials[k];
}

/* Taylor coefficients of sin u and cos u from those of u (m, n), per row: s_0 = sin u_0,
 * c_0 = cos u_0, s_k = (1/k) sum_{j=1..k} j u_j c_{k-j}, c_k = -(1/k) sum_{j=1..k} j u_j s_{k-j},
 * the sums in increasing j (_jet._sin_cos). */
void fl_jet_sin_cos(const double *u, int64_t m, int64_t n, double *s, double *c)
{
    for (int64_t e = 0; e < m; e++) {
        const double *ue = u + e * n;
        double *se = s + e * n, *ce = c + e * n;
        se[0] = sin(ue[0]);
        ce[0] = cos(ue[0]);
        for (int64_t k = 1; k < n; k++) {
            double sum_s = 0.0, sum_c = 0.0;
            for (int64_t j = 1; j <= k; j++) {
                double ju = ue[j] * (double)j;
                sum_s += ju * ce[k - j];
                sum_c += ju * se[k - j];
            }
            se[k] = sum_s / (double)k;
            ce[k] = -sum_c / (double)k;
        }
    }
}

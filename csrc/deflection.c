/* The feed-forward's deflection ODE d dq' = -tau_arm - tau_s(dq) per damped joint
 * (flexarm.feedforward, flexarm._kernel.deflection_ode). */
#include <math.h>
#include "flexarm.h"
#include "model.h"

/* (-tau_arm - tau_s(x)) / d with f = -tau_arm / d and the spring's constants divided by d
 * (a = k_low / d, b = k3 / d, m0, k_high likewise): an RK4 step is one chain of four of these,
 * so the cubic is (b x) x^2 + a x, two multiplications deep, and 1/d is in the constants. */
static inline double deflection_rate(double x, double f, double a, double b, double psi, double m0, double k_high)
{
    double ax = fabs(x);
    if (ax <= psi)
        return f - ((b * x) * (x * x) + a * x);
    return f - copysign(m0 + k_high * (ax - psi), x);
}

/* one RK4 step of length h of dq' = f(t) - tau_s(dq) / d, f at its start, middle and end */
static inline double deflection_step(double y, double f0, double fm, double f1, double a, double b, double psi,
                                     double m0, double k_high, double h)
{
    double g1 = deflection_rate(y, f0, a, b, psi, m0, k_high);
    double g2 = deflection_rate(y + 0.5 * h * g1, fm, a, b, psi, m0, k_high);
    double g3 = deflection_rate(y + 0.5 * h * g2, fm, a, b, psi, m0, k_high);
    double partial = y + h / 6.0 * (g1 + 2.0 * g2 + 2.0 * g3);
    double g4 = deflection_rate(y + h * g3, f1, a, b, psi, m0, k_high);
    return partial + h / 6.0 * g4;
}

/* dq, dq' and dq'' into out (3, n, 2), zeroed by the caller (zero in the column of an undamped
 * joint), from tau_arm and its rate (n, 2): from the static deflection at the first sample,
 * n_sub RK4 steps per sample period of the ODE with tau_arm between samples the cubic Hermite
 * interpolant of its values and rates; work: FL_DEFLECTION_WORK(n_sub) doubles. */
void fl_deflection_ode(const double *tau, const double *tau_dot, int64_t n, const double *p, double ts,
                       int64_t n_sub, double *out, double *work)
{
    double *dq = out, *dq_dot = out + 2 * n, *dq_ddot = out + 4 * n;
    double h = ts / (double)n_sub;
    int64_t nj = 2 * n_sub + 1;
    double *basis = work, *f = work + 4 * nj; /* (nj, 4), (nj, 2) */
    /* Hermite basis at the stage times (fractions s/n, (s + 1/2)/n, (s + 1)/n of the period) */
    for (int64_t j = 0; j < nj; j++) {
        double u = (double)j / (2.0 * (double)n_sub);
        double u2 = u * u;
        double u3 = u2 * u;
        basis[4 * j] = 2.0 * u3 - 3.0 * u2 + 1.0;
        basis[4 * j + 1] = u3 - 2.0 * u2 + u;
        basis[4 * j + 2] = -2.0 * u3 + 3.0 * u2;
        basis[4 * j + 3] = u3 - u2;
    }
    /* the two joints side by side in scalars (independent chains the processor overlaps); an
     * undamped joint's constants are zero, so its rate is zero and it stays at 0 (not recorded) */
    double inv_d[2] = {0.0, 0.0}, sp[5][2] = {{0.0}}; /* k_low / d, k3 / d, psi, m0 / d, k_high / d */
    for (int i = 0; i < 2; i++) {
        double d = FL_AT(p, D, i);
        if (d > 0.0) { /* undamped: the algebraic inverse applies (feedforward.py) */
            inv_d[i] = 1.0 / d;
            sp[0][i] = FL_AT(p, K_LOW, i) / d;
            sp[1][i] = FL_AT(p, K3, i) / d;
            sp[2][i] = FL_AT(p, PSI, i);
            sp[3][i] = FL_AT(p, M0, i) / d;
            sp[4][i] = FL_AT(p, K_HIGH, i) / d;
            dq[i] = fl_spring_inverse(-tau[i], FL_AT(p, K_LOW, i), FL_AT(p, K3, i), FL_AT(p, PSI, i),
                                      FL_AT(p, M0, i), FL_AT(p, K_HIGH, i));
            dq_dot[i] = (-tau[i] - fl_spring(dq[i], p, i)) * inv_d[i];
        }
    }
    double r1 = inv_d[0], r2 = inv_d[1], y1 = dq[0], y2 = dq[1];
    for (int64_t k = 0; k + 1 < n; k++) {
        /* Hermite in the ends' values and rates (times ts) */
        double v01 = -tau[2 * k] * r1, v11 = -tau[2 * k + 2] * r1;
        double w01 = -tau_dot[2 * k] * (ts * r1), w11 = -tau_dot[2 * k + 2] * (ts * r1);
        double v02 = -tau[2 * k + 1] * r2, v12 = -tau[2 * k + 3] * r2;
        double w02 = -tau_dot[2 * k + 1] * (ts * r2), w12 = -tau_dot[2 * k + 3] * (ts * r2);
        for (int64_t j = 0; j < nj; j++) {
            const double *bj = basis + 4 * j;
            f[2 * j] = bj[0] * v01 + bj[1] * w01 + bj[2] * v11 + bj[3] * w11;
            f[2 * j + 1] = bj[0] * v02 + bj[1] * w02 + bj[2] * v12 + bj[3] * w12;
        }
        for (int64_t s = 0; s < n_sub; s++) {
            const double *fj = f + 4 * s;
            y1 = deflection_step(y1, fj[0], fj[2], fj[4], sp[0][0], sp[1][0], sp[2][0], sp[3][0], sp[4][0], h);
            y2 = deflection_step(y2, fj[1], fj[3], fj[5], sp[0][1], sp[1][1], sp[2][1], sp[3][1], sp[4][1], h);
        }
        for (int i = 0; i < 2; i++) {
            if (inv_d[i] != 0.0) {
                int64_t j = 2 * (k + 1) + i;
                dq[j] = i == 0 ? y1 : y2;
                dq_dot[j] = (-tau[j] - fl_spring(dq[j], p, i)) * inv_d[i];
            }
        }
    }
    for (int i = 0; i < 2; i++) {
        if (inv_d[i] != 0.0) {
            double d = FL_AT(p, D, i);
            for (int64_t k = 0; k < n; k++) {
                int64_t j = 2 * k + i;
                double slope = fl_spring_slope(dq[j], FL_AT(p, K_LOW, i), FL_AT(p, K3, i), FL_AT(p, PSI, i),
                                               FL_AT(p, K_HIGH, i));
                dq_ddot[j] = (-tau_dot[j] - slope * dq_dot[j]) / d;
            }
        }
    }
}

/* The estimators' passes (flexarm.estimators.kalman and learners drive them): the extended
 * Kalman filter with the score's covariance, and the Rauch-Tung-Striebel smoother with its
 * scaled Cholesky solve. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "flexarm.h"

/* out (n, r) = a (n, m) b (m, r), each with its row stride */
static void matmul(const double *a, int64_t sa, const double *b, int64_t sb, int64_t n, int64_t m, int64_t r,
                   double *out, int64_t so)
{
    for (int64_t i = 0; i < n; i++)
        for (int64_t j = 0; j < r; j++) {
            double s = 0.0;
            for (int64_t k = 0; k < m; k++)
                s += a[i * sa + k] * b[k * sb + j];
            out[i * so + j] = s;
        }
}

/* out (n, n) = R(a h)^n_sub, h = ts / n_sub, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24: the
 * transition matrix of n_sub classical RK4 steps of x' = a x; repeated squaring when n_sub is a
 * power of 2. t1, t2: work (n, n). */
static void rk4_transition(const double *a, int64_t n, double ts, int64_t n_sub, double *out, double *t1, double *t2)
{
    double h = ts / (double)n_sub;
    for (int64_t i = 0; i < n; i++)
        for (int64_t j = 0; j < n; j++)
            out[i * n + j] = (i == j ? 1.0 : 0.0) + a[i * n + j] * h / 4.0;
    for (int k = 3; k > 0; k--) {
        matmul(a, n, out, n, n, n, n, t1, n);
        for (int64_t i = 0; i < n; i++)
            for (int64_t j = 0; j < n; j++)
                out[i * n + j] = (i == j ? 1.0 : 0.0) + t1[i * n + j] * h / (double)k;
    }
    int64_t m = n_sub;
    size_t bytes = (size_t)(n * n) * sizeof(double);
    if ((m & (m - 1)) == 0) {
        while (m > 1) {
            matmul(out, n, out, n, n, n, n, t1, n);
            memcpy(out, t1, bytes);
            m /= 2;
        }
    } else {
        memcpy(t2, out, bytes);
        for (int64_t s = 0; s < m - 1; s++) {
            matmul(t2, n, out, n, n, n, n, t1, n);
            memcpy(out, t1, bytes);
        }
    }
}

/* Rates xd (nd) of the dynamic states: the robot (8) under tau_m plus the motor-torque
 * disturbance x[idm:idm+2] (if idm >= 0; a random walk, so its own rates are zero); no tcp
 * force in the filter's effects. */
void fl_filter_dynamics(const double *x, const double *tau_m, int64_t nd, int64_t idm, const double *p,
                        const double *e, double *xd)
{
    double u1 = tau_m[0], u2 = tau_m[1], trig[N_ANGLES];
    if (idm >= 0) {
        u1 += x[idm];
        u2 += x[idm + 1];
    }
    fl_angles(x, p, e, trig);
    fl_rhs(x, trig, u1, u2, fl_chirp_sine(0.0, e), fl_force_active(0.0, e), p, e, xd);
    for (int64_t j = 8; j < nd; j++)
        xd[j] = 0.0;
}

/* The accelerometer reading (docs/model.md section 4) at the arm angles, rates and
 * accelerations kin = (qa1, qa2, qa1', qa2', qa1'', qa2''), into out (2): with the mounting
 * states x[im:im+3] = (dphi, rx, rz) (if im >= 0, written into the packed sensor) and the offset
 * x[ib:ib+2] (if ib >= 0); otherwise the sensor's own mounting. */
void fl_filter_sensor(const double *kin, const double *x, int64_t ib, int64_t im, const double *p, double *sensor,
                      double *out)
{
    double xk[8] = {kin[0], kin[1], 0.0, 0.0, kin[2], kin[3], 0.0, 0.0};
    if (im >= 0) {
        sensor[S_DPHI] = x[im];
        sensor[S_RX] = x[im + 1];
        sensor[S_RZ] = x[im + 2];
    }
    fl_specific_force(xk, kin[4], kin[5], p, sensor, &out[0], &out[1]);
    if (ib >= 0) {
        out[0] += x[ib];
        out[1] += x[ib + 1];
    }
}

/* measured motor angle of joint i: eta x[2+i] plus the resolver harmonics x[ir+4i : ir+4i+4] */
double fl_filter_resolver(const double *x, int64_t ir, const double *p, int i)
{
    double qm = FL_AT(p, ETA, i) * x[2 + i];
    if (ir < 0)
        return qm;
    int64_t j = ir + 4 * i;
    return qm + (x[j] * sin(qm) + x[j + 1] * cos(qm) + x[j + 2] * sin(2.0 * qm) + x[j + 3] * cos(2.0 * qm));
}

/* One scalar update of the joint covariance C (na x na) of the filter's error (the first nx)
 * and the score (the rest), for the measurement row h (nx), ph = P h and innovation variance sv
 * of the filter, noise variance r and the score's sensitivities jrow (na - nx) to this whitened
 * innovation: y <- y + u (dz - h^T e) with u = (ph / sv, jrow / sqrt(sv)). u, a: work (na). */
static void score_update(double *C, int64_t na, const double *h, const double *ph, double sv, double r,
                         const double *jrow, int64_t nx, double *u, double *a)
{
    double w = 1.0 / sqrt(sv);
    for (int64_t i = 0; i < nx; i++)
        u[i] = ph[i] / sv;
    for (int64_t i = nx; i < na; i++)
        u[i] = jrow[i - nx] * w;
    for (int64_t i = 0; i < na; i++) {
        double s = 0.0;
        for (int64_t j = 0; j < nx; j++)
            s += C[i * na + j] * h[j];
        a[i] = s;
    }
    double c = r;
    for (int64_t j = 0; j < nx; j++)
        c += h[j] * a[j];
    for (int64_t i = 0; i < na; i++)
        for (int64_t j = 0; j <= i; j++) {
            double v = C[i * na + j] - u[i] * a[j] - a[i] * u[j] + c * u[i] * u[j];
            C[i * na + j] = v;
            C[j * na + i] = v;
        }
}

/* The extended Kalman filter over all samples (flexarm._kernel.filter_pass documents it); the
 * outputs zeroed by the caller. */
int fl_filter_pass(const fl_filter_args *q, double *logdet_out, int64_t *k_fail)
{
    const double *p = q->p, *e = q->e, *st = q->settings;
    double r_qm = st[EKF_R_QM], r_acc = st[EKF_R_ACC];
    double q_tc = st[EKF_Q_TORQUE], q_tr = st[EKF_Q_TORQUE_REL], q_arm = st[EKF_Q_ARM], g = st[EKF_G];
    double q_b = st[EKF_Q_OFFSET], q_d = st[EKF_Q_DISTURBANCE], ts = q->ts;
    int64_t idm = q->idm, ib = q->ib, im = q->im, ir = q->ir, n = q->n, nx = q->nx, npar = q->npar;
    int64_t nd = idm >= 0 ? 10 : 8, na = nx + npar;
    int store = q->store;
    double logdet = 0.0;
    size_t total = (size_t)(nx + nx * nx + 3 * nd + nx + 6 * nd * nd + nd * nx + 4 * nx + 2 * nx + na * na
                            + nd * na + 2 * na);
    double *mem = calloc(total, sizeof(double));
    if (!mem)
        return -1;
    double *x = mem, *P = x + nx, *fa = P + nx * nx, *fb = fa + nd, *steps = fb + nd, *xq = steps + nd;
    double *A = xq + nx, *Phi = A + nd * nd, *T1 = Phi + nd * nd, *T2 = T1 + nd * nd, *T3 = T2 + nd * nd;
    double *Qc = T3 + nd * nd, *PC = Qc + nd * nd, *H = PC + nd * nx, *ph = H + 4 * nx, *dx = ph + nx;
    double *C = dx + nx, *CT = C + na * na, *ua = CT + nd * na, *aa = ua + na;
    double sensor[N_SENSOR] = {0.0, 0.0, 0.0, 0.0}, tau[2], u[2], hx[4], sa[2], sb[2], dk[2][6], kin[6], kv[6], z[4];
    const double kin_steps[6] = {FD_ANGLE, FD_ANGLE, FD_RATE, FD_RATE, FD_ACCEL, FD_ACCEL};
    const double mount_steps[3] = {FD_ANGLE, FD_MOUNT, FD_MOUNT};
    const double rr[4] = {r_qm, r_qm, r_acc, r_acc};
    double a_arm = FL_AT(p, ARM, 0), b_arm = FL_AT(p, ARM, 1), c_arm = FL_AT(p, ARM + 1, 0);
    double jm_eta[2] = {st[EKF_JM_ETA1], st[EKF_JM_ETA2]};
    int64_t k;
    sensor[S_G] = g;
    memcpy(x, q->x0, (size_t)nx * sizeof(double));
    for (int64_t i = 0; i < nx; i++)
        P[i * nx + i] = q->p0[i];
    memcpy(q->xps, x, (size_t)nx * sizeof(double));
    if (store)
        memcpy(q->Pps, P, (size_t)(nx * nx) * sizeof(double));
    for (int64_t j = 0; j < nd; j++)
        steps[j] = j < 4 ? FD_ANGLE : (j < 8 ? FD_RATE : FD_TORQUE);
    for (k = 0; k < n; k++) {
        tau[0] = q->tau_m[2 * k];
        tau[1] = q->tau_m[2 * k + 1];
        /* -- Jacobian of the dynamics at the prior -- */
        fl_filter_dynamics(x, tau, nd, idm, p, e, fa);
        for (int64_t j = 0; j < nd; j++) {
            memcpy(xq, x, (size_t)nx * sizeof(double));
            xq[j] += steps[j];
            fl_filter_dynamics(xq, tau, nd, idm, p, e, fb);
            for (int64_t i = 0; i < nd; i++)
                A[i * nd + j] = (fb[i] - fa[i]) / steps[j];
        }
        /* -- predicted measurements and their Jacobian -- */
        kin[0] = x[0], kin[1] = x[1], kin[2] = x[4], kin[3] = x[5], kin[4] = fa[4], kin[5] = fa[5];
        fl_filter_sensor(kin, x, ib, im, p, sensor, sa);
        for (int j = 0; j < 6; j++) {
            memcpy(kv, kin, sizeof kv);
            kv[j] += kin_steps[j];
            fl_filter_sensor(kv, x, ib, im, p, sensor, sb);
            dk[0][j] = (sb[0] - sa[0]) / kin_steps[j];
            dk[1][j] = (sb[1] - sa[1]) / kin_steps[j];
        }
        memset(H, 0, (size_t)(4 * nx) * sizeof(double));
        for (int r = 0; r < 2; r++) { /* acc rows: kinematic part, plus qa'' through the dynamics */
            double *hr = H + (2 + r) * nx;
            hr[0] = dk[r][0];
            hr[1] = dk[r][1];
            hr[4] = dk[r][2];
            hr[5] = dk[r][3];
            for (int64_t j = 0; j < nd; j++)
                hr[j] += dk[r][4] * A[4 * nd + j] + dk[r][5] * A[5 * nd + j];
        }
        if (ib >= 0) {
            H[2 * nx + ib] = 1.0;
            H[3 * nx + ib + 1] = 1.0;
        }
        if (im >= 0) { /* the mounting, by differences too (the reading is linear in r) */
            for (int j = 0; j < 3; j++) {
                memcpy(xq, x, (size_t)nx * sizeof(double));
                xq[im + j] += mount_steps[j];
                fl_filter_sensor(kin, xq, ib, im, p, sensor, sb);
                H[2 * nx + im + j] = (sb[0] - sa[0]) / mount_steps[j];
                H[3 * nx + im + j] = (sb[1] - sa[1]) / mount_steps[j];
            }
        }
        for (int i = 0; i < 2; i++) { /* motor-angle rows */
            hx[i] = fl_filter_resolver(x, ir, p, i);
            double qm = FL_AT(p, ETA, i) * x[2 + i], slope = 1.0;
            if (ir >= 0) {
                int64_t j = ir + 4 * i;
                double s1 = sin(qm), c1 = cos(qm), s2 = sin(2.0 * qm), c2 = cos(2.0 * qm);
                slope += x[j] * c1 - x[j + 1] * s1 + 2.0 * (x[j + 2] * c2 - x[j + 3] * s2);
                H[i * nx + j] = s1;
                H[i * nx + j + 1] = c1;
                H[i * nx + j + 2] = s2;
                H[i * nx + j + 3] = c2;
            }
            H[i * nx + 2 + i] = FL_AT(p, ETA, i) * slope;
        }
        hx[2] = sa[0];
        hx[3] = sa[1];
        z[0] = q->qm_meas[2 * k], z[1] = q->qm_meas[2 * k + 1];
        z[2] = q->acc_meas[2 * k], z[3] = q->acc_meas[2 * k + 1];
        /* -- sequential scalar updates (R diagonal), linearised at the prior -- */
        memset(dx, 0, (size_t)nx * sizeof(double));
        for (int m = 0; m < 4; m++) {
            const double *hm = H + m * nx;
            double nu = z[m] - hx[m];
            for (int64_t j = 0; j < nx; j++)
                nu -= hm[j] * dx[j];
            for (int64_t i = 0; i < nx; i++) {
                double s_ = 0.0;
                for (int64_t j = 0; j < nx; j++)
                    s_ += P[i * nx + j] * hm[j];
                ph[i] = s_;
            }
            double sv = rr[m];
            for (int64_t j = 0; j < nx; j++)
                sv += hm[j] * ph[j];
            if (!(sv > 0.0))
                goto failed;
            q->white[4 * k + m] = nu / sqrt(sv);
            logdet += log(sv);
            if (npar > 0)
                score_update(C, na, hm, ph, sv, rr[m], q->jw + (k * 4 + m) * npar, nx, ua, aa);
            for (int64_t i = 0; i < nx; i++) {
                double ki = ph[i] / sv;
                dx[i] += ki * nu;
                for (int64_t j = 0; j <= i; j++) {
                    P[i * nx + j] -= ki * ph[j];
                    P[j * nx + i] = P[i * nx + j];
                }
            }
        }
        for (int64_t i = 0; i < nx; i++) {
            x[i] += dx[i];
            if (!(isfinite(x[i]) && P[i * nx + i] > 0.0))
                goto failed;
        }
        memcpy(q->xs + k * nx, x, (size_t)nx * sizeof(double));
        if (store)
            memcpy(q->Ps + k * nx * nx, P, (size_t)(nx * nx) * sizeof(double));
        if (k + 1 == n)
            break;
        /* -- prediction to t_{k+1} -- */
        rk4_transition(A, nd, ts, EKF_PHI_STEPS, Phi, T1, T3);
        memset(Qc, 0, (size_t)(nd * nd) * sizeof(double));
        double s2 = sin(x[1]);
        double m11 = a_arm - 2.0 * b_arm * s2, m12 = c_arm - b_arm * s2, m22 = c_arm;
        double det = m11 * m22 - m12 * m12;
        double i11 = m22 / det, i12 = -m12 / det, i22 = m11 / det;
        /* held torque errors as white noise of density var * ts on the accelerations */
        Qc[4 * nd + 4] = q_arm * (i11 * i11 + i12 * i12) * ts;
        Qc[4 * nd + 5] = Qc[5 * nd + 4] = q_arm * (i11 * i12 + i12 * i22) * ts;
        Qc[5 * nd + 5] = q_arm * (i12 * i12 + i22 * i22) * ts;
        for (int i = 0; i < 2; i++) {
            double var = q_tc + q_tr * tau[i] * tau[i];
            Qc[(6 + i) * nd + 6 + i] = var / (jm_eta[i] * jm_eta[i]) * ts;
        }
        if (idm >= 0)
            Qc[idm * nd + idm] = Qc[(idm + 1) * nd + idm + 1] = q_d;
        /* P_dd = Phi P_dd Phi^T + (Phi Qc Phi^T + Qc) ts / 2; P_dc = Phi P_dc; P_cc unchanged */
        for (int64_t i = 0; i < nd; i++)
            for (int64_t j = 0; j < nd; j++)
                T2[i * nd + j] = P[i * nx + j] + 0.5 * ts * Qc[i * nd + j];
        matmul(Phi, nd, T2, nd, nd, nd, nd, T1, nd);
        for (int64_t i = 0; i < nd; i++)
            for (int64_t j = 0; j <= i; j++) {
                double s_ = 0.5 * ts * Qc[i * nd + j];
                for (int64_t m = 0; m < nd; m++)
                    s_ += T1[i * nd + m] * Phi[j * nd + m];
                P[i * nx + j] = s_;
                P[j * nx + i] = s_;
            }
        for (int64_t i = 0; i < nd; i++)
            for (int64_t j = nd; j < nx; j++) {
                double s_ = 0.0;
                for (int64_t m = 0; m < nd; m++)
                    s_ += Phi[i * nd + m] * P[m * nx + j];
                PC[i * nx + j] = s_;
            }
        for (int64_t i = 0; i < nd; i++)
            for (int64_t j = nd; j < nx; j++) {
                P[i * nx + j] = PC[i * nx + j];
                P[j * nx + i] = PC[i * nx + j];
            }
        if (ib >= 0) { /* random walk of the offset */
            P[ib * nx + ib] += q_b * ts;
            P[(ib + 1) * nx + ib + 1] += q_b * ts;
        }
        u[0] = tau[0];
        u[1] = tau[1];
        if (idm >= 0) {
            u[0] += x[idm];
            u[1] += x[idm + 1];
        }
        fl_rk4_interval(x, u, 0.0, ts, q->n_sub, p, e);
        if (npar > 0) { /* the error's transition e <- Phi e on the dynamic block: C <- T C T^T */
            matmul(Phi, nd, C, na, nd, nd, na, CT, na); /* rows */
            for (int64_t i = 0; i < nd; i++) /* columns of the dynamic block: CT[:, :nd] Phi^T */
                for (int64_t j = 0; j < nd; j++) {
                    double s_ = 0.0;
                    for (int64_t m = 0; m < nd; m++)
                        s_ += CT[i * na + m] * Phi[j * nd + m];
                    C[i * na + j] = s_;
                }
            for (int64_t i = 0; i < nd; i++)
                for (int64_t j = nd; j < na; j++) {
                    C[i * na + j] = CT[i * na + j];
                    C[j * na + i] = CT[i * na + j]; /* the rest by symmetry */
                }
        }
        memcpy(q->xps + (k + 1) * nx, x, (size_t)nx * sizeof(double));
        if (store) {
            memcpy(q->Phis + k * nd * nd, Phi, (size_t)(nd * nd) * sizeof(double));
            memcpy(q->Pps + (k + 1) * nx * nx, P, (size_t)(nx * nx) * sizeof(double));
        }
    }
    for (int64_t i = 0; i < npar; i++)
        for (int64_t j = 0; j < npar; j++)
            q->score_cov[i * npar + j] = C[(nx + i) * na + nx + j];
    *logdet_out = logdet;
    *k_fail = n;
    free(mem);
    return 0;
failed:
    *logdet_out = logdet;
    *k_fail = k;
    free(mem);
    return 0;
}

/* X (r x m) = B S^-1 for a symmetric positive definite S (m x m), B (r x m); S is overwritten.
 * S is scaled to unit diagonal before the Cholesky factorisation (the states' variances span
 * many decades). 0 if S is not positive definite. */
static int scaled_cholesky_solve(double *S, int64_t m, const double *B, int64_t r, double *X, double *d)
{
    for (int64_t i = 0; i < m; i++) {
        if (!(S[i * m + i] > 0.0))
            return 0;
        d[i] = sqrt(S[i * m + i]);
    }
    for (int64_t i = 0; i < m; i++)
        for (int64_t j = 0; j < m; j++)
            S[i * m + j] /= d[i] * d[j];
    for (int64_t j = 0; j < m; j++) {
        double v = S[j * m + j];
        for (int64_t k = 0; k < j; k++)
            v -= S[j * m + k] * S[j * m + k];
        if (!(v > 0.0))
            return 0;
        v = sqrt(v);
        S[j * m + j] = v;
        for (int64_t i = j + 1; i < m; i++) {
            double w = S[i * m + j];
            for (int64_t k = 0; k < j; k++)
                w -= S[i * m + k] * S[j * m + k];
            S[i * m + j] = w / v;
        }
    }
    for (int64_t row = 0; row < r; row++) { /* x (D L L^T D) = b, row by row */
        double *xr = X + row * m;
        for (int64_t i = 0; i < m; i++) {
            double w = B[row * m + i] / d[i];
            for (int64_t k = 0; k < i; k++)
                w -= S[i * m + k] * xr[k];
            xr[i] = w / S[i * m + i];
        }
        for (int64_t i = m - 1; i >= 0; i--) {
            double w = xr[i];
            for (int64_t k = i + 1; k < m; k++)
                w -= S[k * m + i] * xr[k];
            xr[i] = w / S[i * m + i];
        }
        for (int64_t i = 0; i < m; i++)
            xr[i] /= d[i];
    }
    return 1;
}

/* The Rauch-Tung-Striebel backward pass over the stored output of fl_filter_pass
 * (flexarm._kernel.rts_pass documents it); xm, Pm hold copies of xs, Ps. */
int64_t fl_rts_pass(const double *xs, const double *xps, const double *Ps, const double *Pps, const double *Phis,
                    int64_t n, int64_t nx, int64_t nd, double *xm, double *Pm)
{
    int64_t nn = nx * nx;
    double *mem = malloc((size_t)(5 * nn + 2 * nx) * sizeof(double));
    if (!mem)
        return -1;
    double *B = mem, *C = B + nn, *S = C + nn, *T = S + nn, *U = T + nn, *d = U + nn, *dxs = d + nx;
    for (int64_t k = n - 2; k >= 0; k--) {
        const double *P = Ps + k * nn, *Phi = Phis + k * nd * nd;
        for (int64_t i = 0; i < nx; i++) /* B = P Phi^T */
            for (int64_t j = 0; j < nx; j++) {
                if (j < nd) {
                    double s_ = 0.0;
                    for (int64_t m = 0; m < nd; m++)
                        s_ += P[i * nx + m] * Phi[j * nd + m];
                    B[i * nx + j] = s_;
                } else {
                    B[i * nx + j] = P[i * nx + j];
                }
            }
        memcpy(S, Pps + (k + 1) * nn, (size_t)nn * sizeof(double));
        if (!scaled_cholesky_solve(S, nx, B, nx, C, d)) {
            free(mem);
            return k;
        }
        for (int64_t i = 0; i < nx; i++)
            dxs[i] = xm[(k + 1) * nx + i] - xps[(k + 1) * nx + i];
        for (int64_t i = 0; i < nx; i++) {
            double s_ = 0.0;
            for (int64_t j = 0; j < nx; j++)
                s_ += C[i * nx + j] * dxs[j];
            xm[k * nx + i] = xs[k * nx + i] + s_;
        }
        for (int64_t i = 0; i < nn; i++)
            T[i] = Pm[(k + 1) * nn + i] - Pps[(k + 1) * nn + i];
        matmul(C, nx, T, nx, nx, nx, nx, U, nx);
        for (int64_t i = 0; i < nx; i++)
            for (int64_t j = 0; j <= i; j++) {
                double s_ = P[i * nx + j];
                for (int64_t m = 0; m < nx; m++)
                    s_ += U[i * nx + m] * C[j * nx + m];
                Pm[k * nn + i * nx + j] = s_;
                Pm[k * nn + j * nx + i] = s_;
            }
    }
    free(mem);
    return n;
}
